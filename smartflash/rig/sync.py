"""The camera's X-sync contact, read on a GPIO: one timestamped edge per frame.

The hot shoe's centre contact (ISO 518) closes to the shoe's rails when the shutter is fully
open, on every frame, also in continuous drive. Our box reads it through an optocoupler (PC817,
hardware/wiring.md): the contact sinks the opto's LED current, the opto's transistor pulls the
GPIO low against the Pi's pull-up. So the line is active low and its falling edge is the start
of the exposure, later by the opto's few microseconds and by however late gpiozero runs the
callback (tens of ms on a loaded Pi): the burst sequencer allows for that lateness rather than
trusting the edge's time to the millisecond, and never relies on the pulse's end (cameras hold
X closed for different times).

The pin comes from a gpiozero pin factory handed in: lgpio on the Pi, MockFactory in the twin,
whose camera drives the mock pin low at each frame.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Callable

from gpiozero import DigitalInputDevice
from gpiozero.pins import Factory


class XSync:
    """Falling edges of the X-sync line as `clock()` times, queued for the burst sequencer.

    Also the sequencer's clock (`now`, `sleep_until`, `next_edge`): on the Pi that is the
    monotonic clock; the twin's virtual-time camera offers the same three calls.
    """

    def __init__(self, pin: int, *, pin_factory: Factory | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._edges: queue.SimpleQueue[float] = queue.SimpleQueue()
        # pull_up: the opto's open collector pulls low while the contact is closed.
        self._device = DigitalInputDevice(pin, pull_up=True, pin_factory=pin_factory)
        self._device.when_activated = self._edge

    def _edge(self) -> None:
        self._edges.put(self._clock())

    @property
    def closed_now(self) -> bool:
        """The contact is closed at this moment (a stuck contact shows in `doctor`)."""
        return bool(self._device.is_active)

    def clear(self) -> int:
        """Forget queued edges (from frames before this burst); how many there were."""
        dropped = 0
        while True:
            try:
                self._edges.get_nowait()
            except queue.Empty:
                return dropped
            dropped += 1

    def now(self) -> float:
        return self._clock()

    def sleep_until(self, when: float) -> None:
        delay = when - self._clock()
        if delay > 0:
            time.sleep(delay)

    def next_edge(self, deadline: float) -> float | None:
        """The next edge's time, waiting until `deadline` at most (None: no edge by then)."""
        try:
            return self._edges.get(timeout=max(0.0, deadline - self._clock()))
        except queue.Empty:
            return None

    def close(self) -> None:
        self._device.close()
