"""The twin's camera in continuous drive: frames at the camera's rate, an X-sync pulse each.

Two clocks, one frame model. A released camera opens frame k at
`release + shutter_lag_s + k / frame_rate` and keeps shooting while the release is held (a
release let go late gives extra frames); each open frame closes the X-sync contact. A frame is
exposed for the configured shutter time and is lit by whatever LEDs were on during it, each
weighted by its on-fraction, so a late or wrong switch shows in the images as on a real camera.

- `ContinuousDrive` runs in real time for the appliance and the demo: a thread closes the X-sync
  mock pin at each frame (gpiozero MockFactory, read by the real `rig.sync.XSync`) and samples
  the LED pins during the exposure.
- `VirtualBurstCamera` runs on a virtual clock for tests and benchmarks (hundreds of bursts in
  seconds): it is also the sequencer's `SyncClock`; it notes the LED pins' levels whenever the
  sequencer looks at the clock (the only moments LEDs can change) and integrates them over each
  frame's exposure. Faults are injected by `BurstFaults`: dropped, doubled or late pulses,
  callback jitter, a camera that stops, a release let go late.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from smartflash.rig.camera_api import CameraError, CapturedFile
from smartflash.sim.camera import SimulatedCamera

SYNC_HOLD_S = 0.005   # how long the twin holds X closed (cameras differ: never relied on)


@dataclass(frozen=True)
class BurstFaults:
    """Faults of the camera or the sync line, by frame index."""

    dropped: frozenset[int] = frozenset()                 # no pulse for these frames
    doubled: Mapping[int, float] = field(default_factory=dict)  # second pulse this late, s
    slow: Mapping[int, float] = field(default_factory=dict)     # callback this much later, s
    stop_after: int | None = None                         # the camera stops after N frames
    jitter_s: float = 0.0                                 # callback lateness, uniform 0..jitter
    release_lag_s: float = 0.0                            # the release is let go this late


def frame_open_s(release_s: float, shutter_lag_s: float, frame_rate: float, k: int) -> float:
    """When frame k of a burst released at `release_s` opens."""
    return release_s + shutter_lag_s + k / frame_rate


class VirtualBurstCamera:
    """`camera` in continuous drive on a virtual clock; its `led_levels` are read at each
    clock call. Also the `SyncClock` the burst sequencer waits on."""

    def __init__(self, camera: SimulatedCamera, frame_rate: float = 3.0, *,
                 shutter_lag_s: float = 0.1, faults: BurstFaults = BurstFaults(),
                 seed: int = 0, max_frames: int = 200) -> None:
        self.camera, self.frame_rate, self.shutter_lag_s = camera, frame_rate, shutter_lag_s
        self.faults, self.max_frames = faults, max_frames
        self._rng = np.random.default_rng(seed)
        self._latency = self._rng.uniform(0.0, faults.jitter_s, max_frames) \
            if faults.jitter_s > 0 else np.zeros(max_frames)
        self._t = 0.0
        self._log: list[tuple[float, np.ndarray]] = []
        self._release: float | None = None
        self._stop = float("inf")
        self._consumed = 0
        self.opens: list[float] = []

    # -- clock ---------------------------------------------------------------------------
    def time(self) -> float:
        """The virtual time, without looking at the LEDs (for the LED watchdog's thread)."""
        return self._t

    def _note(self) -> None:
        levels = self.camera.current_levels()
        if not self._log or not np.array_equal(self._log[-1][1], levels):
            self._log.append((self._t, levels))

    def now(self) -> float:
        self._note()
        return self._t

    def sleep_until(self, when: float) -> None:
        self._note()
        self._t = max(self._t, when)

    def _frames(self) -> list[float]:
        """Open times of the frames the camera makes, given when the release goes."""
        if self._release is None:
            return []
        last = self.max_frames if self.faults.stop_after is None \
            else min(self.max_frames, self.faults.stop_after)
        opens = []
        for k in range(last):
            t = frame_open_s(self._release, self.shutter_lag_s, self.frame_rate, k)
            if t >= self._stop + self.faults.release_lag_s:
                break
            opens.append(t)
        return opens

    def _deliveries(self) -> list[float]:
        """When each pulse's callback runs, sorted."""
        times = []
        for k, t in enumerate(self._frames()):
            late = self._latency[k] + self.faults.slow.get(k, 0.0)
            if k not in self.faults.dropped:
                times.append(t + late)
            if k in self.faults.doubled:
                times.append(t + self.faults.doubled[k] + late)
        return sorted(times)

    def next_edge(self, deadline: float) -> float | None:
        self._note()
        pending = self._deliveries()[self._consumed:]
        if pending and pending[0] <= deadline:
            self._consumed += 1
            self._t = max(self._t, pending[0])
            return float(pending[0])
        self._t = max(self._t, deadline)
        return None

    # -- the camera's burst ----------------------------------------------------------------
    def start_burst(self) -> None:
        self._note()
        self._release = self._t

    def stop_burst(self) -> None:
        self._note()
        self._stop = min(self._stop, self._t)

    def _weights(self, start: float, end: float) -> np.ndarray:
        """Each LED's on-fraction over [start, end] from the noted (piecewise constant)
        levels."""
        on = np.zeros(self.camera.rig.count)
        for i, (t0, levels) in enumerate(self._log):
            t1 = self._log[i + 1][0] if i + 1 < len(self._log) else float("inf")
            overlap = min(t1, end) - max(t0, start)
            if overlap > 0:
                on += levels * overlap
        return on / (end - start)

    def burst_files(self, expected: int, timeout_s: float) -> list[CapturedFile]:
        self._note()
        self.opens = self._frames()
        files: list[CapturedFile] = []
        for t in self.opens:
            files.extend(self.camera.store_exposure(
                self._weights(t, t + self.camera.shutter_s)))
        return files

    def download(self, captured: CapturedFile) -> bytes:
        return self.camera.download(captured)

    def delete(self, captured: CapturedFile) -> None:
        self.camera.delete(captured)


class ContinuousDrive:
    """`camera` in continuous drive in real time, closing the X-sync line (`sync(closed)`,
    wired to a gpiozero mock pin) at each frame; for the appliance on the simulated rig."""

    def __init__(self, camera: SimulatedCamera, sync: Callable[[bool], None],
                 frame_rate: float = 3.0, shutter_lag_s: float = 0.1) -> None:
        self.camera, self.sync = camera, sync
        self.frame_rate, self.shutter_lag_s = frame_rate, shutter_lag_s
        self._files: list[CapturedFile] = []
        self._held = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def start_burst(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            raise CameraError("the simulated camera is already shooting a burst")
        self._files, self._error = [], None
        self._held.set()
        self._thread = threading.Thread(target=self._shoot, args=(time.monotonic(),),
                                        name="sim-burst", daemon=True)
        self._thread.start()

    def _shoot(self, release: float) -> None:
        try:
            k = 0
            while self._held.is_set():
                delay = frame_open_s(release, self.shutter_lag_s, self.frame_rate, k) \
                    - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                if not self._held.is_set():
                    return
                self.sync(True)
                try:
                    weights = self.camera.integrate_levels(self.camera.shutter_s)
                finally:
                    time.sleep(SYNC_HOLD_S)
                    self.sync(False)
                self._files.extend(self.camera.store_exposure(weights))
                k += 1
        except BaseException as err:   # reported by burst_files
            self._error = err

    def stop_burst(self) -> None:
        self._held.clear()

    def burst_files(self, expected: int, timeout_s: float) -> list[CapturedFile]:
        self._held.clear()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise CameraError(f"the simulated burst did not end within {timeout_s:g} s")
        if self._error is not None:
            raise CameraError(f"simulated burst failed: {self._error}") from self._error
        return list(self._files)

    def download(self, captured: CapturedFile) -> bytes:
        return self.camera.download(captured)

    def delete(self, captured: CapturedFile) -> None:
        self.camera.delete(captured)
