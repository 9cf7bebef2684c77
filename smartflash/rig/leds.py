"""The LED ring: one gpiozero output per LED, an exposure context and a safety watchdog.

The prototype had no LED resistors and its LEDs smoked when left on, so every path that can
turn an LED on is fenced (DESIGN.md, "LED safety invariants"):

1. an LED goes on only through `exposure()`, and only while the ring is armed (the appliance
   arms it in its capturing and calibrating states);
2. at most `max_simultaneous` LEDs are on at once;
3. a watchdog thread, independent of the caller, forces all LEDs low once any LED has been on
   for longer than `max_on_s`, and latches a fault until `clear_fault()`;
4. `all_off()` is idempotent, takes no lock and so is safe from a signal handler or another
   thread while an exposure is in progress.

Pins come from a gpiozero pin factory handed in from outside: the default (lgpio) on the Pi,
`gpiozero.pins.mock.MockFactory` in the simulation and the tests.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

from gpiozero import OutputDevice
from gpiozero.pins import Factory

from smartflash.core.errors import RigError

log = logging.getLogger(__name__)


class LedSafetyError(RigError, RuntimeError):
    """An LED was asked to go on where the safety rules forbid it."""

    prefix = "LED safety: "


class LedWatchdogError(LedSafetyError):
    """The watchdog forced the LEDs off: an LED stayed on past `max_on_s`."""

    oled = "LED watchdog tripped: LEDs forced off."


def _drive_low(led: OutputDevice) -> None:
    """Switch one LED off; a closed device is already released, a failing pin is logged."""
    if led.closed:
        return
    try:
        led.off()
    except Exception:  # one failing pin must not keep the others on
        log.exception("could not drive LED pin %s low", led.pin)


class LedRing:
    """The ring of LEDs in ring order (index 0 at 12 o'clock, clockwise seen from the subject)."""

    def __init__(self, pins: Sequence[int], *, pin_factory: Factory | None = None,
                 active_high: bool = True, max_on_s: float = 2.0, max_simultaneous: int = 1,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if max_on_s <= 0:
            raise ValueError("max_on_s must be positive")
        self.max_on_s = max_on_s
        self.max_simultaneous = max_simultaneous
        self._clock = clock
        self._pins = [int(pin) for pin in pins]
        self._leds: list[OutputDevice] = []
        try:
            for pin in pins:
                # initial_value=False claims the line low with no glitch (PLATFORM-NOTES).
                self._leds.append(OutputDevice(pin, active_high=active_high,
                                               initial_value=False, pin_factory=pin_factory))
        except BaseException:
            self.close()
            raise
        self._on_since: list[float | None] = [None] * len(self._leds)
        self._lock = threading.Lock()
        self._armed = False
        self._fault: str | None = None
        self._closed = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="led-watchdog", daemon=True)
        self._watchdog.start()

    def __len__(self) -> int:
        return len(self._leds)

    @property
    def pins(self) -> list[int]:
        """BCM numbers of the LEDs in ring order."""
        return list(self._pins)

    @property
    def fault(self) -> str | None:
        """Why the watchdog last forced the LEDs off, until `clear_fault()`; else None."""
        return self._fault

    def clear_fault(self) -> None:
        """Acknowledge a watchdog trip so LEDs may be used again."""
        self._fault = None

    def arm(self) -> None:
        """Allow exposures (the capturing and calibrating states call this on entry)."""
        self._armed = True

    def disarm(self) -> None:
        """Forbid exposures and force every LED low."""
        self._armed = False
        self.all_off()

    @property
    def armed(self) -> bool:
        return self._armed

    def is_on(self, index: int) -> bool:
        return bool(self._leds[index].value)

    def states(self) -> list[bool]:
        """On/off of each LED in ring order, read back from the pins."""
        return [bool(led.value) for led in self._leds]

    def all_off(self) -> None:
        """Force every LED low. Idempotent, lock-free: safe from signal handlers and threads."""
        for led in self._leds:
            _drive_low(led)
        self._on_since = [None] * len(self._leds)

    @contextmanager
    def exposure(self, index: int) -> Iterator[None]:
        """Turn LED `index` on for the body of the `with` block; it is off on exit, always."""
        if not 0 <= index < len(self._leds):
            raise IndexError(f"no LED {index}: the ring has {len(self._leds)}")
        with self._lock:
            if self._closed.is_set():
                raise LedSafetyError("the LED ring is closed")
            if not self._armed:
                raise LedSafetyError("LEDs may only be switched on while capturing or calibrating")
            if self._fault:
                raise LedWatchdogError(self._fault)
            lit = sum(1 for since in self._on_since if since is not None)
            if lit >= self.max_simultaneous:
                raise LedSafetyError(f"{lit} LED(s) already on; at most "
                                     f"{self.max_simultaneous} may be on at once")
            self._on_since[index] = self._clock()
            self._leds[index].on()
            if not self._armed:  # disarm() takes no lock: it may have run between check and on
                _drive_low(self._leds[index])
                self._on_since[index] = None
                raise LedSafetyError("the ring was disarmed as the LED went on")
        try:
            yield
        finally:
            _drive_low(self._leds[index])
            self._on_since[index] = None
        if self._fault:
            raise LedWatchdogError(self._fault)

    def _watch(self) -> None:
        """Force all LEDs low once any has been on longer than `max_on_s`."""
        period = min(0.02, self.max_on_s / 10)
        while not self._closed.wait(period):
            now = self._clock()
            for index, since in enumerate(self._on_since):
                if since is not None and now - since > self.max_on_s:
                    self.all_off()
                    self._fault = (f"LED {index} was on for more than {self.max_on_s:g} s: "
                                   "the watchdog forced all LEDs off")
                    log.error(self._fault)
                    break
            if any(led.value for led in self._leds) and not any(
                    since is not None for since in self._on_since):
                # A pin is high although no exposure holds it (e.g. written behind our back).
                self.all_off()

    def close(self) -> None:
        """Force all LEDs low, stop the watchdog and release the pins."""
        self.all_off()
        closed = getattr(self, "_closed", None)
        if closed is not None:
            closed.set()
            if self._watchdog.is_alive() and self._watchdog is not threading.current_thread():
                self._watchdog.join(timeout=1.0)
        for led in self._leds:
            led.close()

    def __enter__(self) -> LedRing:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
