"""`smartflash doctor`: every check says what it found and the fix; fakes stand in for the Pi."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from smartflash.core.config import load_config
from smartflash.deploy import doctor
from smartflash.deploy.doctor import DoctorEnv, Finding, run_checks
from smartflash.deploy.installer import Installer
from smartflash.rig.camera_api import CameraClaimedError

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def config(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text(f'[storage]\ndata_root = "{tmp_path / "data"}"\n')
    return load_config(path)


def bare_env(root: Path, **overrides) -> DoctorEnv:
    """A machine with nothing of the rig: no camera, no pinctrl, nothing under root."""
    values = dict(root=root, which=lambda _n: None, detect_cameras=list,
                  processes=lambda: [])
    values.update(overrides)
    return DoctorEnv(**values)


def by_name(findings: list[Finding]) -> dict[str, Finding]:
    return {f.name: f for f in findings}


def test_bare_machine_fails_each_pi_check_with_not_found_and_a_fix(config, tmp_path):
    findings = by_name(run_checks(config, bare_env(tmp_path)))
    for name in ("install", "camera", "oled", "led pins", "firmware", "calibration"):
        finding = findings[name]
        assert not finding.ok and finding.detail.startswith("not found"), finding
        assert finding.fix and f"Fix: {finding.fix}" in finding.line()
    assert findings["gvfs"].ok and findings["free space"].ok


def test_cli_on_this_machine_exits_nonzero_and_every_fail_names_a_fix(tmp_path):
    config = tmp_path / "config.toml"
    config.write_text(f'[storage]\ndata_root = "{tmp_path / "data"}"\n')
    result = subprocess.run([sys.executable, "-m", "smartflash", "doctor", "--config",
                             str(config)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 1, result.stdout + result.stderr
    lines = [line for line in result.stdout.splitlines() if line.startswith(("OK", "FAIL"))]
    assert len(lines) == len(doctor.CHECKS) + 1
    fails = [line for line in lines if line.startswith("FAIL")]
    assert fails and all(". Fix: " in line for line in fails)
    assert any(line.startswith("FAIL  calibration: not found") for line in fails)


def test_bad_config_is_one_failure_with_the_fix(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[leds]\npins = [3]\n")
    result = subprocess.run([sys.executable, "-m", "smartflash", "doctor", "--config",
                             str(bad)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    assert result.stdout.startswith("FAIL  config:") and "Fix:" in result.stdout


def test_installed_fake_pi_passes_install_firmware_and_gvfs(config, tmp_path):
    root = tmp_path / "root"
    boot = root / "boot/firmware"
    boot.mkdir(parents=True)
    (boot / "config.txt").write_text("arm_64bit=1\n")
    (boot / "cmdline.txt").write_text("console=serial0,115200 console=tty1 rootwait\n")
    (root / "usr/lib/systemd/user").mkdir(parents=True)
    (root / "usr/lib/systemd/user/gvfs-gphoto2-volume-monitor.service").write_text("")
    env = bare_env(root)
    before = by_name(run_checks(config, env))
    assert not before["gvfs"].ok and "mask" in before["gvfs"].fix
    assert not before["firmware"].ok and "no smartflash fragment" in before["firmware"].detail

    Installer(root=root, source=REPO, run=lambda _argv: None, say=lambda _m: None).install()
    # the installed /etc/smartflash/config.toml is empty: the defaults, like `config`
    after = by_name(run_checks(config, env))
    assert after["install"].ok and after["firmware"].ok and after["gvfs"].ok


def test_firmware_check_spots_changed_pins_and_serial_console(config, tmp_path):
    root = tmp_path / "root"
    boot = root / "boot/firmware"
    boot.mkdir(parents=True)
    (boot / "config.txt").write_text("")
    Installer(root=root, source=REPO, run=lambda _argv: None, say=lambda _m: None).install()
    env = bare_env(root)
    other = tmp_path / "other.toml"
    other.write_text("[leds]\npins = [26, 16]\n")
    stale = doctor.check_firmware(load_config(other), env)
    assert not stale.ok and "does not match" in stale.detail
    (boot / "cmdline.txt").write_text("console=serial0,115200 rootwait\n")
    serial = doctor.check_firmware(config, env)
    assert not serial.ok and "console=serial0,115200" in serial.fix


def test_claimed_camera_names_gvfs_and_masking(config, tmp_path):
    def claimed(_port):
        raise CameraClaimedError("could not claim the USB device")

    env = bare_env(tmp_path, detect_cameras=lambda: [("Canon EOS 1200D", "usb:001,004")],
                   open_camera=claimed, processes=lambda: ["bash", "gvfs-gphoto2-vo"])
    finding = doctor.check_camera(config, env)
    assert not finding.ok
    assert "Canon EOS 1200D on usb:001,004" in finding.detail
    assert "gvfs-gphoto2-vo" in finding.detail
    assert "systemctl --global mask gvfs-gphoto2-volume-monitor.service" in finding.fix
    ok = doctor.check_camera(config, bare_env(tmp_path, detect_cameras=lambda: [("X", "usb:")],
                                              open_camera=lambda _p: None))
    assert ok.ok and ok.detail == "X on usb:"


def fake_pinctrl(output: str):
    def run(argv, **_kw):
        assert argv[1] == "get"
        return subprocess.CompletedProcess(argv, 0, output, "")
    return run


def test_led_pins_on_or_taken_by_the_uart_fail(config, tmp_path):
    pins = config.leds.pins
    lines = [f"{p}: op dl pd | lo // GPIO{p} = output" for p in pins]
    env = bare_env(tmp_path, which=lambda n: f"/usr/bin/{n}", run=fake_pinctrl("\n".join(lines)))
    assert doctor.check_led_pins(config, env).ok
    lines[pins.index(4)] = " 4: ip    pu | hi // GPIO4 = input"
    lines[pins.index(14)] = "14: a0    pn | hi // GPIO14 = TXD0"
    env = bare_env(tmp_path, which=lambda n: f"/usr/bin/{n}", run=fake_pinctrl("\n".join(lines)))
    finding = doctor.check_led_pins(config, env)
    assert not finding.ok
    assert "BCM 4 is hi: its LED is on" in finding.detail
    assert "BCM 14 is taken by TXD0" in finding.detail
    assert "pull-down" in finding.fix


def test_oled_probe_answers_or_not(config, tmp_path):
    (tmp_path / "dev").mkdir()
    (tmp_path / "dev/i2c-1").write_text("")
    probed = []
    env = bare_env(tmp_path, i2c_probe=lambda dev, addr: probed.append((dev.name, addr)))
    assert doctor.check_oled(config, env).ok and probed == [("i2c-1", 0x3C)]

    def no_answer(_dev, _addr):
        raise OSError(121, "Remote I/O error")

    finding = doctor.check_oled(config, bare_env(tmp_path, i2c_probe=no_answer))
    assert not finding.ok and "0x3C" in finding.detail and "i2cdetect -y 1" in finding.fix


def test_free_space_and_calibration(config, tmp_path):
    env = bare_env(tmp_path)
    assert doctor.check_free_space(config, env).ok
    calibration = config.storage.root / "calibration"
    calibration.mkdir(parents=True)
    (calibration / "2026-12-01.json").write_text("{}")
    finding = doctor.check_calibration(config, env)
    assert finding.ok and "2026-12-01.json" in finding.detail


def test_exposure_line_for_the_config(config, tmp_path):
    finding = doctor.check_exposure(config, bare_env(tmp_path))
    assert finding.ok and "0.67 of full scale" in finding.detail and "150 cd" in finding.detail
    old = tmp_path / "old.toml"
    old.write_text((REPO / "hardware" / "prototype-leds.toml").read_text())
    dark = doctor.check_exposure(load_config(old), bare_env(tmp_path))
    assert not dark.ok and "0.004 of full scale" in dark.detail
    assert "smartflash exposure" in dark.line()
    long = tmp_path / "long.toml"
    long.write_text('[camera]\nshutter_speed = "4"\n')
    refused = doctor.check_exposure(load_config(long), bare_env(tmp_path))
    assert not refused.ok and "more than leds.max_on_s = 2 s" in refused.detail
    assert "raise leds.max_on_s" in refused.fix


def test_a_crashing_check_is_reported_not_raised(config, tmp_path, monkeypatch):
    def broken(_config, _env):
        raise RuntimeError("boom")

    monkeypatch.setattr(doctor, "CHECKS", (broken,))
    (finding,) = run_checks(config, bare_env(tmp_path))
    assert not finding.ok and "boom" in finding.detail and finding.fix


def test_xsync_idle_high_passes_an_unwired_low_pin_fails(config, tmp_path):
    pinned = {"which": lambda n: f"/usr/bin/{n}"}
    env = bare_env(tmp_path, **pinned, run=fake_pinctrl("20: ip    pu | hi // GPIO20 = input"))
    finding = doctor.check_xsync(config, env)
    assert finding.ok and finding.detail == "BCM 20 idle high; bursts at 3 frames/s"
    env = bare_env(tmp_path, **pinned, run=fake_pinctrl("20: ip    pd | lo // GPIO20 = input"))
    finding = doctor.check_xsync(config, env)
    assert not finding.ok and "not wired" in finding.detail
    assert 'capture.trigger = "single"' in finding.fix
    assert not doctor.check_xsync(config, bare_env(tmp_path)).ok     # no pinctrl


def test_xsync_checks_the_burst_timing_and_is_quiet_for_single_triggers(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text('[camera]\nshutter_speed = "1/4"\n')
    finding = doctor.check_xsync(load_config(path), bare_env(tmp_path))
    assert not finding.ok and "leaves no time to switch" in finding.detail
    path.write_text('[capture]\ntrigger = "single"\n')
    assert doctor.check_xsync(load_config(path), bare_env(tmp_path)).ok


@pytest.mark.parametrize(("charge", "ok", "text"), [(70, True, "ina219 at 0x42 on /dev/i2c-1: "),
                                                   (12, False, "below battery.low_percent")])
def test_battery_check_reads_the_gauge(tmp_path, charge, ok, text):
    from smartflash.sim.battery import Pack, SimI2CBus

    path = tmp_path / "config.toml"
    path.write_text('[battery]\nchip = "ina219"\ni2c_address = 0x42\ncells = 2\n')
    pack = Pack(cells=2)
    pack.set_percent(charge)
    env = bare_env(tmp_path, battery_bus=lambda port: SimI2CBus(pack, "ina219", 0x42))
    finding = doctor.check_battery(load_config(path), env)
    assert finding.ok is ok and text in finding.detail, finding
    silent = bare_env(tmp_path, battery_bus=lambda port: SimI2CBus(pack, "ina219", 0x40))
    finding = doctor.check_battery(load_config(path), silent)
    assert not finding.ok and "does not answer" in finding.detail and "i2cdetect" in finding.fix
    assert doctor.check_battery(load_config(), env).ok          # no gauge: nothing to check


def dump_env(root: Path, name: str, **changes: str) -> DoctorEnv:
    """The camera checks over a real camera's dump (tests/data/camera_dumps), read through
    the adapter's own read_widgets; `changes` set widget values first."""
    from gphoto_double import GPhotoDouble

    from smartflash.rig.camera import GPhotoCamera

    gp = GPhotoDouble(name)
    for widget, value in changes.items():
        gp.camera.dump.tree.get_child_by_name(widget).value = value

    def widgets(port: str, names: tuple[str, ...]) -> dict[str, str]:
        with GPhotoCamera(port=None, gphoto=gp) as camera:
            return camera.read_widgets(names)

    return bare_env(root, detect_cameras=lambda: [(name, "usb:001,002")],
                    camera_widgets=widgets)


def test_focus_af_fails_with_how_to_switch_the_lens_to_mf(config, tmp_path):
    finding = doctor.check_camera_focus(config, dump_env(tmp_path, "sony_es_tahoma2d_1692.txt"))
    assert not finding.ok and finding.detail.startswith("focusmode is 'AF-A'")
    assert finding.fix.startswith("Switch the lens to MF (the AF/MF switch on the lens barrel")
    manual = doctor.check_camera_focus(config, dump_env(tmp_path, "nikon_d3200.txt"))
    assert manual.ok and manual.detail == "focusmode 'Manual'"
    ptp = doctor.check_camera_focus(config, dump_env(tmp_path, "sony_libgphoto2_685.txt"))
    assert not ptp.ok and ptp.detail.startswith("500a is '2'")     # PTP FocusMode: Automatic
    unknown = doctor.check_camera_focus(config, dump_env(tmp_path, "canon_eos_600d.txt"))
    assert unknown.ok and "not reported" in unknown.detail and "switch the lens to MF" in \
        unknown.detail


def test_white_balance_auto_fails_and_a_preset_passes(config, tmp_path):
    auto = doctor.check_camera_white_balance(config, dump_env(tmp_path, "canon_eos_r5m2.txt"))
    assert not auto.ok and auto.detail.startswith("'Auto': auto white balance")
    assert "White balance -> Daylight" in auto.fix
    fixed = doctor.check_camera_white_balance(
        config, dump_env(tmp_path, "canon_eos_r5m2.txt", whitebalance="Daylight"))
    assert fixed.ok and fixed.detail == "'Daylight' (fixed)"
    ptp = doctor.check_camera_white_balance(
        config, dump_env(tmp_path, "sony_libgphoto2_685.txt", **{"5005": "2"}))
    assert not ptp.ok and ptp.detail.startswith("'2': auto white balance")


def test_tone_checks_name_canon_alo_nikon_adl_and_sony_dro(config, tmp_path):
    def env(values: dict[str, str]) -> DoctorEnv:
        return bare_env(tmp_path, detect_cameras=lambda: [("cam", "usb:1")],
                        camera_widgets=lambda port, names: {n: v for n, v in values.items()
                                                           if n in names})

    nikon = doctor.check_camera_tone(config, env({"dlighting": "Normal"}))
    assert not nikon.ok and "Active D-Lighting is 'Normal'" in nikon.detail
    assert "Active D-Lighting -> Off" in nikon.fix
    sony = doctor.check_camera_tone(config, env({"label:range optimi": "31"}))   # 0x1F: auto
    assert not sony.ok and "Dynamic Range Optimizer is '31'" in sony.detail
    assert doctor.check_camera_tone(config, env({"label:range optimi": "1"})).ok
    assert not doctor.check_camera_tone(config, env({"label:range optimi": "17"})).ok
    canon = doctor.check_camera_tone(config, env({"alomode": "Standard",
                                                  "picturestyle": "Neutral"}))
    assert not canon.ok and canon.fix.startswith("camera menu: Auto Lighting Optimizer")


def test_read_widgets_finds_an_unnamed_setting_by_its_label(tmp_path):
    from gphoto_double import GPhotoDouble

    from smartflash.rig.camera import GPhotoCamera

    with GPhotoCamera(gphoto=GPhotoDouble("sony_libgphoto2_685.txt")) as camera:
        assert camera.read_widgets(("label:white balance", "label:focus mode", "nosuch")) == {
            "label:white balance": "32769", "label:focus mode": "2"}
