"""The two hot-shoe buttons: shutter (press) and mode (press, or hold for `hold_s`).

Buttons are wired from the pin to ground with the internal pull-up (config [buttons]).
gpiozero's `Button` gives press/release edges and its own hold timer (`when_held` fires once the
button has been down for `hold_time`), so a mode press is "released before the hold fired" and a
mode hold is `when_held`. gpiozero's `bounce_time` is honoured by the real pin drivers but not
by `MockFactory` (PLATFORM-NOTES), so edges closer than `bounce_s` to the previous accepted edge
are also dropped here: the same debounce on the Pi and in the simulation.

Callbacks run on gpiozero's threads; `emit` must be thread-safe (the appliance's event queue).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from gpiozero import Button
from gpiozero.pins import Factory

SHUTTER = "shutter"
MODE_PRESS = "mode_press"
MODE_HOLD = "mode_hold"

Emit = Callable[[str], None]


class _Debounced:
    """Accepts an edge only if `bounce_s` has passed since the last accepted one."""

    def __init__(self, bounce_s: float, clock: Callable[[], float]) -> None:
        self.bounce_s = bounce_s
        self._clock = clock
        self._last = -float("inf")
        self._lock = threading.Lock()

    def accept(self) -> bool:
        with self._lock:
            now = self._clock()
            if now - self._last < self.bounce_s:
                return False
            self._last = now
            return True


class Buttons:
    """Shutter and mode buttons that turn edges into the events SHUTTER, MODE_PRESS, MODE_HOLD."""

    def __init__(self, shutter_pin: int, mode_pin: int, emit: Emit, *, hold_s: float = 2.0,
                 bounce_s: float = 0.05, pin_factory: Factory | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._emit = emit
        bounce = bounce_s or None
        self.shutter = Button(shutter_pin, pull_up=True, bounce_time=bounce,
                              pin_factory=pin_factory)
        try:
            self.mode = Button(mode_pin, pull_up=True, bounce_time=bounce, hold_time=hold_s,
                               pin_factory=pin_factory)
        except BaseException:
            self.shutter.close()
            raise
        self._shutter_edges = _Debounced(bounce_s, clock)
        self._mode_edges = _Debounced(bounce_s, clock)
        self._mode_down = False
        self._mode_held = False
        self.shutter.when_pressed = self._on_shutter
        self.mode.when_pressed = self._on_mode_down
        self.mode.when_released = self._on_mode_up
        self.mode.when_held = self._on_mode_held

    def _on_shutter(self) -> None:
        if self._shutter_edges.accept():
            self._emit(SHUTTER)

    def _on_mode_down(self) -> None:
        if self._mode_down or not self._mode_edges.accept():
            return
        self._mode_down = True
        self._mode_held = False

    def _on_mode_held(self) -> None:
        if self._mode_down and not self._mode_held:
            self._mode_held = True
            self._emit(MODE_HOLD)

    def _on_mode_up(self) -> None:
        if not self._mode_down:
            return
        self._mode_down = False
        if not self._mode_held:
            self._emit(MODE_PRESS)

    def close(self) -> None:
        self.shutter.close()
        self.mode.close()

    def __enter__(self) -> Buttons:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
