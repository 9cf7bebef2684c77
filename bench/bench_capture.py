"""Capture-cycle software overhead per frame, on mock pins and the simulated camera.

Overhead = wall time of a frame minus the camera's own capture + download time minus the
configured LED settle time: what our code adds (LED switching, watchdog bookkeeping, writing and
hashing the image, the atomic manifest update). Target (foundation issue): <= 20 ms per frame.
Also prints the LED on-time per frame (settle + exposure), the figure that matters for the LEDs.

Run: .venv/bin/python bench/bench_capture.py [--cycles N] [--size WxH]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

from gpiozero.pins.mock import MockFactory

from smartflash.core.config import load_config
from smartflash.core.session import SessionStore
from smartflash.rig.assembly import build_ring, cycle_settings
from smartflash.rig.capture import run_capture_cycle
from smartflash.sim.camera import build_simulated_camera, mock_led_levels


class TimedCamera:
    """Wraps a camera and adds up the time spent inside its own capture and download."""

    def __init__(self, camera) -> None:
        self.camera = camera
        self.camera_s = 0.0

    def _timed(self, fn, *args):
        start = time.perf_counter()
        try:
            return fn(*args)
        finally:
            self.camera_s += time.perf_counter() - start

    def capture(self):
        return self._timed(self.camera.capture)

    def download(self, captured):
        return self._timed(self.camera.download, captured)

    def delete(self, captured):
        return self._timed(self.camera.delete, captured)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=5)
    parser.add_argument("--size", default="1296x864")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    config = load_config()
    settings = cycle_settings(config)
    factory = MockFactory()
    camera = build_simulated_camera(config, mock_led_levels(factory, config.leds),
                                    size=(width, height))
    camera.open()
    ring = build_ring(config, factory)
    ring.arm()
    overheads, on_times = [], []
    with tempfile.TemporaryDirectory() as root:
        store = SessionStore(root)
        for cycle in range(args.cycles + 1):   # cycle 0 warms the render cache
            timed = TimedCamera(camera)
            session = store.create()
            start = time.perf_counter()
            run_capture_cycle(ring, timed, session, settings)
            wall = time.perf_counter() - start
            frames = session.manifest["images"]
            if cycle == 0:
                continue
            led_frames = [f for f in frames if f["led"] is not None]
            overhead = (wall - timed.camera_s - settings.settle_s * len(led_frames)) / len(frames)
            overheads.append(overhead)
            on_times += [f["timings"]["led_on_s"] for f in led_frames]
    ring.close()
    print(f"capture cycle on the simulated camera, {width}x{height} JPEG, "
          f"{args.cycles} cycles x 9 frames, settle {settings.settle_s * 1000:.0f} ms, "
          f"exposure {camera.exposure_s * 1000:.0f} ms")
    print(f"software overhead per frame: median {statistics.median(overheads) * 1000:.2f} ms, "
          f"max {max(overheads) * 1000:.2f} ms (target <= 20 ms)")
    print(f"LED on-time per frame: median {statistics.median(on_times) * 1000:.1f} ms, "
          f"max {max(on_times) * 1000:.1f} ms (max_on_s {config.leds.max_on_s:g} s)")


if __name__ == "__main__":
    main()
