"""`smartflash doctor`: check the rig piece by piece and say how to fix what is wrong.

Each check returns a `Finding` (ok, what was found, the fix). Checks read the system through a
`DoctorEnv`, so tests point them at a fake root and fake tools. Run them with the service
stopped: a running service holds the camera and the LED pins, and the checks say so.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from smartflash.core.config import Config
from smartflash.deploy import layout
from smartflash.deploy.firmware import config_fragment, find_block, strip_serial_console
from smartflash.deploy.layout import under
from smartflash.deploy.pins import (
    PinError,
    Runner,
    Which,
    header_chip,
    is_on,
    line_users,
    read_pins,
)

EXPOSURE_OK = (0.3, 0.95)     # a white card's level of full scale that photometry can use
MIN_FREE_BYTES = 1 << 30       # a RAW session of 8 frames plus results is about 300 MB
INSTALL_CMD = "sudo ./firmware/install.sh"
INSTALL_FIX = f"on the Pi, from the project checkout: {INSTALL_CMD}"
STOP_SERVICE = "if the smartflash service is running, stop it first: sudo systemctl stop smartflash"
# /proc/<pid>/comm (15 characters at most) of programs that claim a camera's USB device.
CAMERA_CLAIMERS = ("gvfs-gphoto2-vo", "gvfsd-gphoto2", "gphoto2", "smartflash", "shotwell",
                   "darktable", "digikam", "entangle")


@dataclass(frozen=True)
class Finding:
    name: str
    ok: bool
    detail: str
    fix: str = ""

    def line(self) -> str:
        text = f"{'OK  ' if self.ok else 'FAIL'}  {self.name}: {self.detail}"
        return text if self.ok else f"{text}. Fix: {self.fix}"


def _gphoto2_cameras() -> list[tuple[str, str]]:
    import gphoto2 as gp  # late: optional on a desktop, and VCAMERADIR must come first

    found = gp.Camera.autodetect()
    return [(found.get_name(i), found.get_value(i)) for i in range(found.count())]


def _open_camera(port: str) -> None:
    from smartflash.rig.camera import GPhotoCamera

    with GPhotoCamera(port=port):
        pass


def _camera_widgets(port: str, names: tuple[str, ...]) -> dict[str, str]:
    from smartflash.rig.camera import GPhotoCamera

    with GPhotoCamera(port=port) as camera:
        return camera.read_widgets(names)


def _processes(root: Path) -> list[str]:
    names = []
    for comm in Path(root, "proc").glob("[0-9]*/comm"):
        try:
            names.append(comm.read_text("utf-8").strip())
        except OSError:
            continue
    return names


@dataclass
class DoctorEnv:
    """What the checks look at: "/" and the real tools on the Pi, fakes in tests."""

    root: Path = Path("/")
    which: Which = shutil.which
    run: Runner = subprocess.run
    detect_cameras: Callable[[], list[tuple[str, str]]] = _gphoto2_cameras
    open_camera: Callable[[str], None] = _open_camera
    camera_widgets: Callable[[str, tuple[str, ...]], dict[str, str]] = _camera_widgets
    processes: Callable[[], list[str]] | None = None
    i2c_probe: Callable[[Path, int], None] | None = None
    battery_bus: Callable[[int], Any] | None = None     # an SMBus for port N (tests: the twin's)

    def running(self) -> list[str]:
        return self.processes() if self.processes else _processes(self.root)


def check_install(config: Config, env: DoctorEnv) -> Finding:
    missing = [str(p) for p in (*(layout.UNIT_DIR / u for u in layout.UNITS),
                                layout.LEDS_OFF_SCRIPT, layout.UDEV_RULE, layout.POLKIT_RULE)
               if not under(env.root, p).is_file()]
    if missing:
        return Finding("install", False, f"not found: {', '.join(missing)}", INSTALL_FIX)
    return Finding("install", True, "units, udev and polkit rules and LED-off script in place")


def check_camera(config: Config, env: DoctorEnv) -> Finding:
    from smartflash.rig.camera_api import CameraClaimedError, CameraError

    try:
        cameras = env.detect_cameras()
    except ImportError:
        return Finding("camera", False, "not found: python-gphoto2 is not installed",
                       "install Smart Flash with its dependencies (" + INSTALL_FIX + ")")
    if not cameras:
        return Finding("camera", False, "not found: gphoto2 sees no camera on USB",
                       "connect the camera's USB cable, switch it on (mode M, auto power off "
                       "disabled) and check that `lsusb` lists it")
    model, port = cameras[0]
    try:
        env.open_camera(port)
    except CameraClaimedError:
        holders = sorted({p for p in env.running() if p in CAMERA_CLAIMERS})
        held_by = f" (running: {', '.join(holders)})" if holders else ""
        return Finding("camera", False, f"{model} on {port} is claimed by another "
                       f"program{held_by}",
                       "mask the desktop's importer instead of killing it: sudo systemctl "
                       f"--global mask {layout.GVFS_MONITOR}, log out and in; {STOP_SERVICE}; "
                       "then switch the camera off and on")
    except CameraError as err:
        return Finding("camera", False, f"{model} on {port} does not open: {err}",
                       "switch the camera off and on, check the cable, leave its menus")
    return Finding("camera", True, f"{model} on {port}")


# Camera settings that bend the JPEG tone curve or the light falloff (README "Camera settings
# for photometry"): label, gphoto2 widget names (first found wins; "label:TEXT" matches a
# widget's label, for settings libgphoto2 lists unnamed under /main/other), the values that
# are fine, and how to set them. A fine value matches as a word ("1" is not "17"). Canon's
# Auto Lighting Optimizer, Nikon's Active D-Lighting and Sony's Dynamic Range Optimizer all
# lift the shadows per frame by what the frame shows: the same surface gets other codes
# under each LED. Sony's DRO property (0xD201) reads 1 when off (0x1F auto, 0x11-0x15 levels).
TONE_SETTINGS = (
    ("Auto Lighting Optimizer", ("alomode", "autolightingoptimizer"),
     ("off", "disable"), "camera menu: Auto Lighting Optimizer -> Disable"),
    ("Active D-Lighting", ("dlighting", "activedlighting", "label:d-lighting"),
     ("off",), "camera menu (photo shooting): Active D-Lighting -> Off"),
    ("Dynamic Range Optimizer", ("dro", "dynamicrangeoptimizer", "label:range optimi"),
     ("off", "1"), "camera menu: DRO/Auto HDR -> Off"),
    ("Highlight Tone Priority", ("highlighttonepriority", "htp"),
     ("off", "disable", "0"), "camera menu (Custom Functions): Highlight tone priority -> Off"),
    ("peripheral illumination correction", ("peripheralilluminationcorrection",
                                            "peripheralillumcorr", "vignettingcorrection"),
     ("off", "disable"), "camera menu: Lens aberration correction -> Peripheral illumin. -> "
                         "Disable"),
    ("picture style", ("picturestyle",), ("neutral", "faithful"),
     "camera menu: Picture Style -> Neutral (or shoot RAW+JPEG, or fit the response curve: "
     "smartflash calibrate response)"),
)


def _fine(value: str, words: tuple[str, ...]) -> bool:
    text = value.lower()
    return any(re.search(rf"(?<!\w){re.escape(word)}(?!\d)", text) for word in words)


def _widget_values(env: DoctorEnv, check: str, names: tuple[str, ...]
                   ) -> tuple[dict[str, str] | None, Finding | None]:
    """The camera's values of `names`, or the finding that it could not be asked."""
    try:
        cameras = env.detect_cameras()
    except ImportError:
        return None, Finding(check, False, "not checked: python-gphoto2 is not installed",
                             INSTALL_FIX)
    if not cameras:
        return None, Finding(check, False, "not checked: no camera on USB",
                             "connect and switch on the camera, then run doctor again")
    return env.camera_widgets(cameras[0][1], names), None


def check_camera_tone(config: Config, env: DoctorEnv) -> Finding:
    """Auto Lighting Optimizer (Canon), Active D-Lighting (Nikon), the Dynamic Range
    Optimizer (Sony), Highlight Tone Priority, peripheral-illumination correction and the
    picture style, where the camera's gphoto2 config exposes them."""
    names = tuple(n for _, widgets, _, _ in TONE_SETTINGS for n in widgets)
    values, failed = _widget_values(env, "camera tone", names)
    if values is None:
        assert failed is not None
        return failed
    bad, unseen, seen = [], [], []
    for label, widgets, fine, fix in TONE_SETTINGS:
        value = next((values[n] for n in widgets if n in values), None)
        if value is None:
            unseen.append(label)
        elif _fine(value, fine):
            seen.append(f"{label} {value!r}")
        else:
            bad.append((f"{label} is {value!r}", fix))
    hidden = f"; not exposed over USB, set by hand (README): {', '.join(unseen)}" \
        if unseen else ""
    if bad:
        return Finding("camera tone", False, "; ".join(b for b, _ in bad) + hidden,
                       "; ".join(f for _, f in bad))
    return Finding("camera tone", True, (", ".join(seen) or "nothing exposed") + hidden)


def check_camera_focus(config: Config, env: DoctorEnv) -> Finding:
    """Manual focus: autofocus refocuses between frames and breaks the pixel registration
    the solver relies on. Read where the camera reports it (focusmode, focusmode2)."""
    from smartflash.rig.camera_choices import PTP_FOCUS_WIDGET, focus_kind, ptp_focus_kind
    from smartflash.rig.camera_widgets import FOCUS_WIDGETS, MF_HOW

    names = (*FOCUS_WIDGETS, PTP_FOCUS_WIDGET)
    values, failed = _widget_values(env, "camera focus", names)
    if values is None:
        assert failed is not None
        return failed
    read = [(name, values[name], (ptp_focus_kind if name == PTP_FOCUS_WIDGET else focus_kind)(
        values[name])) for name in names if name in values]
    manual = next(((n, v) for n, v, kind in read if kind == "manual"), None)
    if manual is not None:
        return Finding("camera focus", True, f"{manual[0]} {manual[1]!r}")
    auto = next(((n, v) for n, v, kind in read if kind == "auto"), None)
    if auto is not None:
        return Finding("camera focus", False, f"{auto[0]} is {auto[1]!r}: autofocus "
                       "refocuses between frames", MF_HOW[0].upper() + MF_HOW[1:])
    shown = ", ".join(f"{n} {v!r}" for n, v, _ in read) or "no focus mode over USB"
    return Finding("camera focus", True, f"not reported ({shown}): {MF_HOW} by hand")


def check_camera_white_balance(config: Config, env: DoctorEnv) -> Finding:
    """A fixed white balance: auto white balance changes the colour gains from frame to
    frame. The appliance sets Daylight over USB where the camera lets it (camera_widgets)."""
    from smartflash.rig.camera_choices import (
        PTP_WHITE_BALANCE_WIDGET,
        is_auto_white_balance,
        ptp_white_balance_auto,
    )
    from smartflash.rig.camera_widgets import WHITE_BALANCE_WIDGETS

    names = (*WHITE_BALANCE_WIDGETS, PTP_WHITE_BALANCE_WIDGET)
    values, failed = _widget_values(env, "camera white balance", names)
    if values is None:
        assert failed is not None
        return failed
    name = next((n for n in names if n in values), None)
    fix = "camera menu: White balance -> Daylight (the appliance also tries over USB)"
    if name is None:
        return Finding("camera white balance", True,
                       f"not reported over USB: set it by hand ({fix})")
    value = values[name]
    if (ptp_white_balance_auto if name == PTP_WHITE_BALANCE_WIDGET else
            is_auto_white_balance)(value):
        return Finding("camera white balance", False, f"{value!r}: auto white balance "
                       "changes the colour gains from frame to frame", fix)
    return Finding("camera white balance", True, f"{value!r} (fixed)")


def _probe_i2c(device: Path, address: int) -> None:
    from smbus2 import SMBus

    with SMBus(str(device)) as bus:
        bus.write_quick(address)   # what i2cdetect sends to 0x3C: address, no data


def check_oled(config: Config, env: DoctorEnv) -> Finding:
    port, address = config.oled.i2c_port, config.oled.i2c_address
    device = under(env.root, layout.PurePosixPath(f"/dev/i2c-{port}"))
    shown = f"/dev/i2c-{port}"
    if not device.exists():
        return Finding("oled", False, f"not found: {shown} does not exist (I2C is off)",
                       "enable I2C: dtparam=i2c_arm=on in config.txt and i2c-dev in "
                       f"/etc/modules-load.d ({INSTALL_CMD} does both), then reboot")
    try:
        (env.i2c_probe or _probe_i2c)(device, address)
    except PermissionError:
        return Finding("oled", False, f"no permission to open {shown}",
                       "add your user to group i2c: sudo usermod -aG i2c $USER, log in again")
    except OSError as err:
        return Finding("oled", False, f"no answer at 0x{address:02X} on {shown} ({err})",
                       "check the wiring: VCC to header pin 1 (3.3 V), GND pin 6, SDA pin 3 "
                       f"(BCM 2), SCL pin 5 (BCM 3); `i2cdetect -y {port}` shows the address; "
                       "set oled.i2c_address if it is 0x3D")
    return Finding("oled", True, f"{config.oled.driver} answers at 0x{address:02X} on {shown}")


def check_led_pins(config: Config, env: DoctorEnv) -> Finding:
    pins = config.leds.pins
    if env.which("pinctrl") is None:
        return Finding("led pins", False, "not found: no pinctrl to read the pins (not "
                       "Raspberry Pi OS?)", "on Raspberry Pi OS Bookworm or later: sudo apt "
                       "install raspi-utils")
    try:
        states = read_pins(pins, which=env.which, run=env.run)
    except PinError as err:
        return Finding("led pins", False, str(err), "run doctor as root or as a member of "
                       "group gpio: sudo smartflash doctor")
    problems = []
    for index, pin in enumerate(pins):
        state = states[pin]
        if state.alternate:
            problems.append(f"LED {index} BCM {pin} is taken by {state.name or state.function}")
        elif is_on(state, config.leds.active_high):
            problems.append(f"LED {index} BCM {pin} is {state.level}: its LED is on")
    chip = header_chip(under(env.root, layout.PurePosixPath("/dev")))
    if chip is not None:
        for pin, user in line_users(chip, pins).items():
            problems.append(f"BCM {pin} is held by '{user}'")
    if problems:
        return Finding("led pins", False, "; ".join(problems),
                       "add the firmware fragment (" + INSTALL_FIX + "), enable_uart=0, and "
                       f"run smartflash-leds-off; {STOP_SERVICE}; a pin that stays high after "
                       "that lacks its base pull-down (hardware/wiring.md)")
    return Finding("led pins", True, f"BCM {','.join(map(str, pins))} free and off")


def _settings(text: str) -> list[str]:
    return [line.strip() for line in text.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def check_firmware(config: Config, env: DoctorEnv) -> Finding:
    boot = layout.boot_dir(env.root)
    if boot is None:
        tried = " or ".join(str(d / "config.txt") for d in layout.BOOT_DIRS)
        return Finding("firmware", False, f"not found: no {tried} (not a Raspberry Pi)",
                       INSTALL_FIX + " (writes the fragment; see firmware/README.md)")
    config_txt = boot / "config.txt"
    shown = "/" + str(config_txt.relative_to(env.root))
    block = find_block(config_txt.read_text("utf-8"))
    if block is None:
        return Finding("firmware", False, f"no smartflash fragment in {shown}",
                       INSTALL_FIX + ", or append the output of `smartflash firmware`; reboot")
    if _settings(block) != _settings(config_fragment(config)):
        return Finding("firmware", False, f"the fragment in {shown} does not match the config "
                       "(pins changed?)", INSTALL_FIX + ", then reboot")
    cmdline = boot / "cmdline.txt"
    if cmdline.is_file():
        removed = strip_serial_console(cmdline.read_text("utf-8"))[1]
        if removed:
            return Finding("firmware", False, f"serial console on in cmdline.txt "
                           f"({' '.join(removed)}): BCM 14/15 toggle at boot",
                           f"remove {' '.join(removed)} from cmdline.txt ({INSTALL_CMD} does), "
                           "reboot")
    return Finding("firmware", True, f"fragment in {shown} matches the config")


def check_gvfs(config: Config, env: DoctorEnv) -> Finding:
    installed = any(under(env.root, d / layout.GVFS_MONITOR).exists()
                    for d in layout.GVFS_UNIT_DIRS)
    mask = under(env.root, layout.GVFS_MASK)
    if not installed:
        return Finding("gvfs", True, "no desktop camera importer installed")
    if mask.is_symlink() and str(mask.readlink()) == "/dev/null":
        return Finding("gvfs", True, f"{layout.GVFS_MONITOR} masked for all users")
    return Finding("gvfs", False, f"{layout.GVFS_MONITOR} is not masked: it claims the camera",
                   f"sudo systemctl --global mask {layout.GVFS_MONITOR}, then log out and in")


def check_free_space(config: Config, env: DoctorEnv) -> Finding:
    root = config.storage.root
    existing = next(p for p in (root, *root.parents) if p.exists())
    free = shutil.disk_usage(existing).free
    detail = f"{free / (1 << 30):.1f} GiB free at {existing} (data root {root})"
    if free < MIN_FREE_BYTES:
        return Finding("free space", False, detail + f", below {MIN_FREE_BYTES >> 30} GiB",
                       "export sessions to a USB stick and delete them, or point "
                       "storage.data_root at a larger disk")
    return Finding("free space", True, detail)


def check_calibration(config: Config, env: DoctorEnv) -> Finding:
    folder = config.storage.root / "calibration"
    files = sorted(folder.glob("*.json"), key=lambda p: p.stat().st_mtime) \
        if folder.is_dir() else []
    if not files:
        return Finding("calibration", False, f"not found: no *.json in {folder}",
                       "calibrate the LED positions with the mirror and ChArUco board "
                       "(`smartflash calibrate --help`); until then the nominal ring geometry "
                       "is used")
    return Finding("calibration", True, f"{len(files)} file(s), newest {files[-1].name}")


def check_exposure(config: Config, env: DoctorEnv) -> Finding:
    """The light budget line of `smartflash exposure` for the config (a white card at the
    working distance); fails when the LEDs cannot cover the exposure or the card would be
    nearly black or saturated."""
    from smartflash.rig.exposure_check import ExposureError, check_exposure, config_budget

    fix = "run `smartflash exposure` and set camera.shutter_speed, iso and aperture to suit"
    try:
        budget = config_budget(config)
        check_exposure(config)
    except ExposureError as err:
        return Finding("exposure", False, str(err), err.fix)
    if budget.fraction is not None and not EXPOSURE_OK[0] <= budget.fraction <= EXPOSURE_OK[1]:
        return Finding("exposure", False, budget.line(), fix)
    return Finding("exposure", True, budget.line())


def check_xsync(config: Config, env: DoctorEnv) -> Finding:
    """The hot shoe's X-sync input for bursts: timings that work with the LED watchdog, and an
    idle line that reads high (the optocoupler's 10 kohm pull-up, hardware/wiring.md); an
    unwired pin reads low by the Pi's default pull-down (BCM 9-27)."""
    from smartflash.rig.assembly import burst_timing
    from smartflash.rig.burst import BurstError

    capture = config.capture
    if capture.trigger == "single":
        return Finding("x-sync", True, 'capture.trigger = "single": bursts off')
    single = 'or set capture.trigger = "single"'
    try:
        problems = burst_timing(config).problems(config.leds.max_on_s)
    except BurstError as err:
        return Finding("x-sync", False, str(err), f"set camera.shutter_speed, {single}")
    if problems:
        return Finding("x-sync", False, "; ".join(problems), f"see the message, {single}")
    if env.which("pinctrl") is None:
        return Finding("x-sync", False, "not found: no pinctrl to read the X-sync pin",
                       "on Raspberry Pi OS Bookworm or later: sudo apt install raspi-utils")
    pin = capture.xsync_pin
    try:
        state = read_pins([pin], which=env.which, run=env.run)[pin]
    except PinError as err:
        return Finding("x-sync", False, str(err), "run doctor as root: sudo smartflash doctor")
    if state.alternate:
        return Finding("x-sync", False, f"BCM {pin} is taken by {state.name or state.function}",
                       f"free BCM {pin} or move capture.xsync_pin")
    if state.level != "hi":
        return Finding("x-sync", False, f"BCM {pin} reads low with the shutter closed: the "
                       "X-sync optocoupler is not wired (its pull-up keeps an idle line high) "
                       "or the hot-shoe contact is stuck closed",
                       f"wire the X-sync input (hardware/wiring.md, \"X-sync input\") {single}")
    return Finding("x-sync", True, f"BCM {pin} idle high; bursts at "
                   f"{capture.burst_frame_rate:g} frames/s")


def check_battery(config: Config, env: DoctorEnv) -> Finding:
    """The fuel gauge answers and what it reads (rig.battery)."""
    from smartflash.rig.battery import BatteryError, build_gauge

    battery = config.battery
    if battery.chip == "none":
        return Finding("battery", True, 'no fuel gauge configured (battery.chip = "none"): '
                       "the charge is not watched")
    where = f"{battery.chip} at 0x{battery.i2c_address:02X} on /dev/i2c-{battery.i2c_port}"
    try:
        bus = env.battery_bus(battery.i2c_port) if env.battery_bus else None
        gauge = build_gauge(battery, bus)
        if gauge is None:
            raise BatteryError("no gauge built")
        reading = gauge.read()
    except (BatteryError, OSError) as err:
        return Finding("battery", False, f"{where} does not answer ({err})",
                       "check the UPS board's SDA/SCL to header pins 3/5 and its 5 V/GND; "
                       f"`i2cdetect -y {battery.i2c_port}` shows its address; set "
                       "battery.chip and battery.i2c_address (hardware/wiring.md)")
    if reading.percent < battery.low_percent:
        return Finding("battery", False, f"{where}: {reading.percent:.0f}% "
                       f"({reading.voltage_v:.2f} V), below battery.low_percent",
                       "charge the battery: captures and exports are refused below "
                       f"{battery.low_percent:g}%")
    return Finding("battery", True, f"{where}: {reading.percent:.0f}% "
                   f"({reading.voltage_v:.2f} V)")


CHECKS = (check_install, check_camera, check_camera_tone, check_camera_focus,
          check_camera_white_balance, check_oled, check_led_pins,
          check_firmware, check_gvfs, check_free_space, check_calibration, check_exposure,
          check_xsync,
          check_battery)


def run_checks(config: Config, env: DoctorEnv | None = None) -> list[Finding]:
    """Every check, in order; a check that crashes is reported as a failure, not raised."""
    env = env or DoctorEnv()
    findings = []
    for check in CHECKS:
        name = check.__name__.removeprefix("check_").replace("_", " ")
        try:
            findings.append(check(config, env))
        except Exception as err:  # noqa: BLE001 - a doctor reports, it does not crash
            findings.append(Finding(name, False, f"check crashed: {type(err).__name__}: {err}",
                                    "report this with the output of `smartflash -v doctor`"))
    return findings
