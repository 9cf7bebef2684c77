"""Firmware fragment, LED-off script and pinctrl parsing, generated from the config."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from smartflash.core import config as config_module
from smartflash.core.config import load_config
from smartflash.deploy import firmware
from smartflash.deploy.firmware import (
    FirmwareError,
    config_fragment,
    find_block,
    insert_block,
    leds_off_script,
    remove_block,
    strip_serial_console,
)
from smartflash.deploy.pins import drive_leds_off, is_on, parse_pinctrl_get

REPO = Path(__file__).resolve().parents[1]
PI_CONFIG_TXT = """\
# For more options and information see the Raspberry Pi documentation
dtparam=audio=on
camera_auto_detect=1
auto_initramfs=1
arm_64bit=1

[cm4]
otg_mode=1

[pi4]
arm_boost=1
"""
PI_CMDLINE = ("console=serial0,115200 console=tty1 root=PARTUUID=4e639091-02 rootfstype=ext4 "
              "fsck.repair=yes rootwait quiet splash\n")


@pytest.fixture
def defaults(monkeypatch):
    """The shipped defaults, whatever is installed on the machine running the tests."""
    monkeypatch.delenv(config_module.ENV_VAR, raising=False)
    monkeypatch.setattr(config_module, "SYSTEM_CONFIG", Path("/nonexistent/config.toml"))
    return load_config()


def write_config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "config.toml"
    path.write_text(text)
    return path


def settings(text: str) -> list[str]:
    return [line for line in text.splitlines() if line and not line.startswith("#")]


def test_committed_fragment_equals_generated_for_default_config(defaults):
    committed = (REPO / "firmware" / "config-fragment.txt").read_text()
    assert committed == config_fragment(defaults)


def test_committed_leds_off_script_equals_generated_and_is_executable(defaults):
    path = REPO / "firmware" / "smartflash-leds-off"
    assert path.read_text() == leds_off_script(defaults)
    assert os.access(path, os.X_OK)


def test_fragment_drives_every_led_pin_low_and_sets_i2c_and_uart(defaults):
    lines = settings(config_fragment(defaults))
    assert lines[0] == "[all]"
    pins = ",".join(str(p) for p in sorted(defaults.leds.pins))
    assert f"gpio={pins}=op,dl" in lines
    buttons = sorted((defaults.buttons.shutter_pin, defaults.buttons.mode_pin))
    assert f"gpio={buttons[0]},{buttons[1]}=ip,pu" in lines
    assert {"dtparam=i2c_arm=on", "dtparam=i2c_arm_baudrate=400000", "enable_uart=0"} <= set(lines)
    # every setting is explained by a comment right above it
    text = config_fragment(defaults).splitlines()
    for index, line in enumerate(text[1:], start=1):
        if not line.startswith("#"):
            assert text[index - 1].startswith("#"), line


def test_fragment_follows_the_configured_pins_and_polarity(tmp_path):
    config = load_config(write_config(tmp_path, "[leds]\npins = [26, 16, 24]\n"
                                                "active_high = false\n"))
    lines = settings(config_fragment(config))
    assert "gpio=16,24,26=op,dh" in lines
    assert not [line for line in lines if line.startswith("gpio=4,")]
    script = leds_off_script(config)
    assert 'PINS="26 16 24"' in script and 'LEVEL="dh"' in script


def test_shutdown_overlay_on_a_free_pin_only(defaults):
    lines = settings(config_fragment(defaults, shutdown_pin=21))
    assert "dtoverlay=gpio-shutdown,gpio_pin=21,active_low=1,gpio_pull=up" in lines
    for taken in (3, defaults.leds.pins[0], defaults.buttons.mode_pin):
        with pytest.raises(FirmwareError, match=f"BCM {taken} is not free"):
            config_fragment(defaults, shutdown_pin=taken)


def test_boot_warnings_name_pulled_up_and_uart_pins(defaults, tmp_path):
    warnings = firmware.boot_warnings(defaults)
    assert any("BCM 4" in w and "pulled up" in w for w in warnings)
    assert sum("UART" in w for w in warnings) == 2
    new_build = load_config(REPO / "hardware" / "new-build.toml")
    assert firmware.boot_warnings(new_build) == []


def test_block_appended_after_conditional_sections_is_idempotent_and_removable(defaults):
    fragment = config_fragment(defaults)
    once = insert_block(PI_CONFIG_TXT, fragment)
    assert once.startswith(PI_CONFIG_TXT)
    # the block opens with [all], so it is not swallowed by the [pi4] section above it
    block = find_block(once)
    assert block is not None and block.splitlines()[1] == "[all]"
    assert insert_block(once, fragment) == once
    assert remove_block(once) == PI_CONFIG_TXT
    assert remove_block(PI_CONFIG_TXT) == PI_CONFIG_TXT


def test_block_is_replaced_in_place_when_the_pins_change(defaults, tmp_path):
    old = insert_block(PI_CONFIG_TXT, config_fragment(defaults)) + "dtoverlay=disable-bt\n"
    other = load_config(write_config(tmp_path, "[leds]\npins = [26, 16]\n"))
    new = insert_block(old, config_fragment(other))
    assert new.endswith("dtoverlay=disable-bt\n")
    assert "gpio=16,26=op,dl" in new and "gpio=4,14" not in new
    assert new.count(firmware.BEGIN) == 1


def test_damaged_markers_are_refused_with_the_file_name(defaults):
    damaged = PI_CONFIG_TXT + firmware.BEGIN + "\ngpio=4=op,dl\n"
    with pytest.raises(FirmwareError, match=r"/boot/firmware/config.txt: .*markers"):
        insert_block(damaged, config_fragment(defaults), "/boot/firmware/config.txt")


def test_serial_console_is_removed_from_cmdline_and_the_rest_kept():
    new, removed = strip_serial_console(PI_CMDLINE)
    assert removed == ["console=serial0,115200"]
    assert new == PI_CMDLINE.replace("console=serial0,115200 ", "")
    assert strip_serial_console(new) == (new, [])
    _, removed = strip_serial_console("console=ttyAMA0,115200 console=ttyS0 root=/dev/sda2\n")
    assert removed == ["console=ttyAMA0,115200", "console=ttyS0"]


PINCTRL_PI4 = """\
 4: ip    pu | hi // GPIO4 = input
14: a0    pn | hi // GPIO14 = TXD0
15: a0    pu | hi // GPIO15 = RXD0
17: op dl pd | lo // GPIO17 = output
18: op -- pd | hi // GPIO18 = output
"""
PINCTRL_PI5 = " 4: no    pu | -- // GPIO4 = none\n14: a4    pn | hi // GPIO14 = TXD0\n"


def test_pinctrl_get_is_parsed_for_pi4_and_pi5():
    states = parse_pinctrl_get(PINCTRL_PI4)
    assert sorted(states) == [4, 14, 15, 17, 18]
    assert (states[4].function, states[4].pull, states[4].level) == ("ip", "pu", "hi")
    assert states[14].alternate and states[14].name == "TXD0"
    assert not states[17].alternate and states[17].level == "lo"
    assert is_on(states[18], active_high=True) and not is_on(states[17], active_high=True)
    assert is_on(states[17], active_high=False)
    pi5 = parse_pinctrl_get(PINCTRL_PI5)
    assert pi5[4].function == "no" and pi5[4].level == "--" and pi5[14].alternate


def fake_tool(folder: Path, name: str, log: Path, exit_code: int = 0) -> None:
    folder.mkdir(exist_ok=True)
    tool = folder / name
    tool.write_text(f'#!/bin/sh\necho "$*" >> "{log}"\nexit {exit_code}\n')
    tool.chmod(0o755)


def run_script(script: Path, path_dirs: list[Path]) -> subprocess.CompletedProcess[str]:
    env = {"PATH": os.pathsep.join(str(d) for d in path_dirs)}
    return subprocess.run(["/bin/sh", str(script)], env=env, capture_output=True, text=True,
                          timeout=10)


def test_leds_off_script_sets_every_pin_with_pinctrl(defaults, tmp_path):
    log = tmp_path / "calls.log"
    fake_tool(tmp_path / "bin", "pinctrl", log)
    result = run_script(REPO / "firmware" / "smartflash-leds-off", [tmp_path / "bin"])
    assert result.returncode == 0, result.stderr
    assert log.read_text().splitlines() == [f"set {p} op dl" for p in defaults.leds.pins]


def test_leds_off_script_falls_back_to_raspi_gpio_and_reports_failures(defaults, tmp_path):
    log = tmp_path / "calls.log"
    fake_tool(tmp_path / "bin", "raspi-gpio", log, exit_code=1)
    result = run_script(REPO / "firmware" / "smartflash-leds-off", [tmp_path / "bin"])
    assert result.returncode == 1
    assert len(log.read_text().splitlines()) == len(defaults.leds.pins)   # tried every pin


def test_leds_off_script_without_any_tool_fails_with_the_fix(tmp_path):
    (tmp_path / "empty").mkdir()
    result = run_script(REPO / "firmware" / "smartflash-leds-off", [tmp_path / "empty"])
    assert result.returncode == 1 and "apt install raspi-utils" in result.stderr


def test_drive_leds_off_uses_pinctrl_when_present(defaults):
    calls = []

    def run(argv, **_kw):
        calls.append(argv)
        return subprocess.CompletedProcess(argv, 0, "", "")

    method, held = drive_leds_off(defaults, which=lambda n: f"/usr/bin/{n}", run=run)
    assert (method, held) == ("pinctrl", [])
    assert calls == [["/usr/bin/pinctrl", "set", str(p), "op", "dl"] for p in defaults.leds.pins]


def test_drive_leds_off_falls_back_to_gpiozero(defaults, mock_factory):
    for pin in defaults.leds.pins:        # left on by a crashed program
        mock_factory.pin(pin).function = "output"
        mock_factory.pin(pin).state = True
    method, held = drive_leds_off(defaults, which=lambda n: None, pin_factory=mock_factory)
    assert method == "gpiozero" and len(held) == len(defaults.leds.pins)
    for pin in defaults.leds.pins:
        assert mock_factory.pin(pin).function == "output"
        assert mock_factory.pin(pin).state == 0
    for device in held:
        device.close()


def test_cli_writes_fragment_and_script(defaults, tmp_path, capsys):
    from smartflash.cli import main

    fragment, script = tmp_path / "fragment.txt", tmp_path / "leds-off"
    assert main(["firmware", "--out", str(fragment), "--leds-off-script", str(script)]) == 0
    assert fragment.read_text() == config_fragment(defaults)
    assert script.read_text() == leds_off_script(defaults) and os.access(script, os.X_OK)
    assert "BCM 4: pulled up" in capsys.readouterr().err
    assert main(["firmware", "--shutdown-pin", "3"]) == 2
    assert "BCM 3 is not free" in capsys.readouterr().err


def test_cli_leds_off_and_audit_use_pinctrl(defaults, tmp_path, monkeypatch, capsys):
    from smartflash.cli import main

    log = tmp_path / "calls.log"
    bin_dir = tmp_path / "bin"
    fake_tool(bin_dir, "pinctrl", log)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}/usr/bin{os.pathsep}/bin")
    assert main(["leds-off"]) == 0
    assert log.read_text().splitlines() == [f"set {p} op dl" for p in defaults.leds.pins]
    assert "(pinctrl)" in capsys.readouterr().out

    pins = [*defaults.leds.pins, defaults.buttons.shutter_pin, defaults.buttons.mode_pin]
    states = "\n".join(f"{p}: op dl pd | lo // GPIO{p} = output" for p in pins)
    (bin_dir / "pinctrl").write_text(f"#!/bin/sh\ncat <<'END'\n{states}\nEND\n")
    assert main(["firmware", "--audit"]) == 0
    out = capsys.readouterr().out
    assert len(out.splitlines()) == len(pins) and "LED ON" not in out
    (bin_dir / "pinctrl").write_text(f"#!/bin/sh\ncat <<'END'\n{states.replace('| lo', '| hi')}"
                                     "\nEND\n")
    assert main(["firmware", "--audit"]) == 1
    assert capsys.readouterr().out.count("<- LED ON") == len(defaults.leds.pins)
