"""Helpers that read gpiozero mock-pin histories to check the LED invariants of DESIGN.md.

MockPin's own `.states` holds time deltas per pin, which cannot be lined up across pins, so the
tests use `RecordingMockPin`: a MockPin that also logs every change with an absolute time.
"""

from __future__ import annotations

import threading
import time

from gpiozero.pins.mock import MockFactory, MockPin


class RecordingMockPin(MockPin):
    """A MockPin whose changes are logged as (monotonic time, BCM number, state)."""

    log: list[tuple[float, int, bool]] = []
    _log_lock = threading.Lock()

    def _change_state(self, value):
        changed = super()._change_state(value)
        if changed:
            with self._log_lock:
                RecordingMockPin.log.append((time.monotonic(), self.info.name, bool(value)))
        return changed


def _bcm(name: str) -> int:
    return int(str(name).removeprefix("GPIO"))


def events(pins: list[int]) -> list[tuple[float, int, bool]]:
    wanted = set(pins)
    return [(t, _bcm(n), s) for t, n, s in RecordingMockPin.log if _bcm(n) in wanted]


def max_simultaneous_on(factory: MockFactory, pins: list[int]) -> int:
    """Largest number of LED pins high at the same moment, over the whole history."""
    level = dict.fromkeys(pins, False)
    worst = 0
    for _, pin, state in events(pins):
        level[pin] = state
        worst = max(worst, sum(level.values()))
    return worst


def on_intervals(factory: MockFactory, pin: int) -> list[float]:
    """Durations (s) of each high period of `pin`; one still running counts as infinite."""
    out = []
    since = None
    for t, _, state in events([pin]):
        if state and since is None:
            since = t
        elif not state and since is not None:
            out.append(t - since)
            since = None
    if since is not None:
        out.append(float("inf"))
    return out


def histories(factory: MockFactory, pins: list[int]) -> dict[int, list[tuple[float, bool]]]:
    """Each pin's own MockPin history (time deltas, states)."""
    return {pin: [(s.timestamp, bool(s.state)) for s in factory.pin(pin).states] for pin in pins}


def all_low(factory: MockFactory, pins: list[int]) -> bool:
    return all(not factory.pin(pin).state for pin in pins)
