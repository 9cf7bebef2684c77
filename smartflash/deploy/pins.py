"""Live GPIO state on the Pi: `pinctrl get` parsing, who holds a line, forcing LEDs off.

pinctrl (Raspberry Pi OS Bookworm, package raspi-utils) reads and writes the GPIO registers
directly, so it works while another process holds the line and after that process crashed.
Line ownership comes from the kernel's GPIO character device (linux/gpio.h, uAPI v2):
GPIO_GET_CHIPINFO_IOCTL and GPIO_V2_GET_LINEINFO_IOCTL, flag GPIO_V2_LINE_FLAG_USED.
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import struct
import subprocess
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from smartflash.core.config import Config
from smartflash.core.errors import DeployError
from smartflash.deploy.firmware import off_level

Runner = Callable[..., subprocess.CompletedProcess[str]]
Which = Callable[[str], str | None]

# Labels of the chip that carries the 40-pin header: Pi 0-3, Pi 4, Pi 5 (RP1).
HEADER_CHIP_LABELS = ("pinctrl-bcm2835", "pinctrl-bcm2711", "pinctrl-rp1")

_LINE = re.compile(r"^\s*(\d+):\s*(.*?)\s*\|\s*(hi|lo|--)\s*(?://\s*(\S+)\s*=\s*(.*?))?\s*$")


class PinError(DeployError, RuntimeError):
    """GPIO state could not be read or set (the message says the fix)."""


@dataclass(frozen=True)
class PinState:
    """One line of `pinctrl get`: `17: op dl pd | lo // GPIO17 = output`."""

    pin: int
    function: str         # "ip", "op", "no" (Pi 5: none) or "a0".."a8" (alternate)
    pull: str             # "pu", "pd", "pn" (none) or "" when not shown
    level: str            # "hi", "lo" or "--"
    name: str             # what the function is called here: "input", "output", "TXD0" ...

    @property
    def alternate(self) -> bool:
        """Taken by a peripheral (UART, SPI, PWM ...), not plain GPIO."""
        return bool(re.fullmatch(r"a\d", self.function))


def parse_pinctrl_get(text: str) -> dict[int, PinState]:
    """`pinctrl get` output, by BCM pin; lines that are not pin lines are skipped."""
    states = {}
    for line in text.splitlines():
        match = _LINE.match(line)
        if not match:
            continue
        pin, left, level, _gpio, name = match.groups()
        words = left.split()
        pull = next((w for w in words[1:] if w in ("pu", "pd", "pn")), "")
        states[int(pin)] = PinState(int(pin), words[0] if words else "", pull, level,
                                    (name or "").strip())
    return states


def read_pins(pins: Iterable[int], *, which: Which = shutil.which,
              run: Runner = subprocess.run) -> dict[int, PinState]:
    """The live state of `pins` from `pinctrl get`; PinError when pinctrl is missing or fails."""
    pins = list(pins)
    tool = which("pinctrl")
    if tool is None:
        raise PinError("pinctrl not found; on Raspberry Pi OS: sudo apt install raspi-utils")
    result = run([tool, "get", ",".join(map(str, pins))], capture_output=True, text=True,
                 check=False)
    if result.returncode != 0:
        raise PinError(f"pinctrl get failed: {(result.stderr or result.stdout).strip()}")
    states = parse_pinctrl_get(result.stdout)
    missing = [p for p in pins if p not in states]
    if missing:
        raise PinError(f"pinctrl get did not report BCM {missing}: {result.stdout.strip()!r}")
    return states


def is_on(state: PinState, active_high: bool) -> bool:
    """Whether the pin's level would switch its LED on."""
    return state.level == ("hi" if active_high else "lo")


def drive_leds_off(config: Config, *, which: Which = shutil.which,
                   run: Runner = subprocess.run, pin_factory: Any = None) -> tuple[str, list[Any]]:
    """Drive every LED pin to its off level; returns the method and any devices it holds.

    With pinctrl the pins stay driven after this process exits. Without it (not Pi OS) the
    gpiozero devices drive them only while they are open: gpiozero makes its pins inputs at
    exit, and the base pull-downs of hardware/wiring.md keep the transistors off from then on.
    """
    level = off_level(config)
    tool = which("pinctrl")
    if tool is not None:
        failed = []
        for pin in config.leds.pins:
            result = run([tool, "set", str(pin), "op", level], capture_output=True, text=True,
                         check=False)
            if result.returncode != 0:
                failed.append(f"BCM {pin}: {(result.stderr or result.stdout).strip()}")
        if failed:
            raise PinError("pinctrl set failed (run as root or in group gpio): "
                           + "; ".join(failed))
        return "pinctrl", []
    from gpiozero import OutputDevice  # late: only needed off Pi OS
    from gpiozero.exc import GPIOZeroError

    devices = []
    try:
        for pin in config.leds.pins:
            devices.append(OutputDevice(pin, active_high=config.leds.active_high,
                                        initial_value=False, pin_factory=pin_factory))
    except GPIOZeroError as err:
        for device in devices:
            device.close()
        raise PinError(f"cannot drive the LED pins with gpiozero ({err}); on the Pi install "
                       "raspi-utils for pinctrl, or stop the program holding the pins") from err
    return "gpiozero", devices


# -- line ownership through the GPIO character device --------------------------------------

def _iowr(nr: int, size: int, read_only: bool = False) -> int:
    direction = 2 if read_only else 3       # _IOC_READ, _IOC_READ | _IOC_WRITE
    return (direction << 30) | (size << 16) | (0xB4 << 8) | nr


_CHIPINFO = struct.Struct("32s32sI")
_LINEINFO = struct.Struct("32s32sIIQ160s16s")
GPIO_GET_CHIPINFO_IOCTL = _iowr(0x01, _CHIPINFO.size, read_only=True)
GPIO_V2_GET_LINEINFO_IOCTL = _iowr(0x05, _LINEINFO.size)
GPIO_V2_LINE_FLAG_USED = 1


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("ascii", "replace")


def header_chip(dev: Path = Path("/dev")) -> Path | None:
    """The /dev/gpiochipN of the 40-pin header, or None when there is none."""
    for chip in sorted(dev.glob("gpiochip*")):
        try:
            fd = os.open(chip, os.O_RDONLY)
        except OSError:
            continue
        try:
            info = fcntl.ioctl(fd, GPIO_GET_CHIPINFO_IOCTL, bytes(_CHIPINFO.size))
        except OSError:
            continue
        finally:
            os.close(fd)
        if _text(_CHIPINFO.unpack(info)[1]) in HEADER_CHIP_LABELS:
            return chip
    return None


def line_users(chip: Path, pins: Sequence[int]) -> dict[int, str]:
    """{pin: consumer} for each of `pins` some process or driver holds on `chip`."""
    users = {}
    fd = os.open(chip, os.O_RDONLY)
    try:
        for pin in pins:
            request = _LINEINFO.pack(b"", b"", pin, 0, 0, b"", b"")
            name, consumer, _offset, _attrs, flags, _a, _p = _LINEINFO.unpack(
                fcntl.ioctl(fd, GPIO_V2_GET_LINEINFO_IOCTL, request))
            if flags & GPIO_V2_LINE_FLAG_USED:
                users[pin] = _text(consumer) or _text(name) or "unnamed"
    finally:
        os.close(fd)
    return users
