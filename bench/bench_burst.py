"""Burst capture on the twin: sync accuracy, LED on-time, fault detection and cycle time.

- 200 randomised bursts on the virtual clock (callback jitter 0-50 ms, frame rate 2.8-3.2
  frames/s, shutter lag 0.05-0.3 s, exposure 1/30 s): the share of frames lit by their own LED
  alone for their whole exposure (target 100 %), the LED on-time per frame (target <= 0.45 s)
  and the camera time of a 9-frame cycle (target <= 3.5 s; downloads reported apart);
- every injected fault (dropped, doubled and late pulses, a camera that stops) over 20 seeds
  each: detected, and accepted mis-synced sessions (target 0);
- cycle time single-trigger vs burst in real time on the twin (its camera has no USB latency:
  the real camera's figures are estimated in the README).

Run: .venv/bin/python bench/bench_burst.py [--bursts 200] [--size 96x64]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time

import numpy as np
from gpiozero.pins.mock import MockFactory

from smartflash.core.config import load_config
from smartflash.core.session import SessionStore
from smartflash.rig.assembly import build_ring, cycle_settings, ring_azimuths
from smartflash.rig.burst import BurstError, BurstTiming, run_burst_cycle
from smartflash.rig.capture import run_capture_cycle
from smartflash.rig.sync import XSync
from smartflash.sim.burst import BurstFaults, ContinuousDrive, VirtualBurstCamera
from smartflash.sim.camera import build_simulated_camera, mock_led_levels

EXPOSURE_S = 1 / 30
FAULTS = {
    "dropped pulse": lambda rng: BurstFaults(dropped=frozenset({int(rng.integers(0, 9))})),
    "double pulse": lambda rng: BurstFaults(doubled={int(rng.integers(0, 9)):
                                                     float(rng.uniform(0.002, 0.3))}),
    "late callback": lambda rng: BurstFaults(slow={int(rng.integers(1, 9)):
                                                   float(rng.uniform(0.1, 0.4))}),
    "camera stops": lambda rng: BurstFaults(stop_after=int(rng.integers(1, 9))),
}


def one_hot(virtual: VirtualBurstCamera, plan: list[int | None]) -> list[bool]:
    """Per frame of the plan: lit by its LED alone for its whole exposure."""
    out = []
    for t, led in zip(virtual.opens, plan, strict=False):
        weights = virtual._weights(t, t + virtual.camera.shutter_s)
        expected = np.zeros_like(weights)
        if led is not None:
            expected[led] = 1.0
        out.append(bool(np.allclose(weights, expected, atol=1e-9)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bursts", type=int, default=200)
    parser.add_argument("--seeds", type=int, default=20, help="per fault kind")
    parser.add_argument("--size", default="96x64")
    args = parser.parse_args()
    logging.basicConfig(level=logging.CRITICAL)   # refused bursts log errors by design
    size = tuple(int(v) for v in args.size.split("x"))
    config = load_config(None)
    factory = MockFactory()
    ring = build_ring(config, factory)
    camera = build_simulated_camera(config, mock_led_levels(factory, config.leds), size=size,
                                    image_format="jpeg")
    camera.open()
    camera.shutter_s = EXPOSURE_S
    ring.arm()
    azimuths = ring_azimuths(config)
    settings = cycle_settings(config)
    plan = [None, *range(len(ring))]
    store = SessionStore(tempfile.mkdtemp(prefix="bench-burst-"))
    rng = np.random.default_rng(1)

    lit, on_times, camera_s, download_s = [], [], [], []
    for seed in range(args.bursts):
        rate = float(rng.uniform(2.8, 3.2))
        virtual = VirtualBurstCamera(camera, rate, shutter_lag_s=float(rng.uniform(0.05, 0.3)),
                                     faults=BurstFaults(jitter_s=float(rng.uniform(0, 0.05))),
                                     seed=seed)
        timing = BurstTiming(frame_rate=rate, exposure_s=EXPOSURE_S)
        record = run_burst_cycle(ring, virtual, virtual, store.create(), timing, settings,
                                 azimuths)
        lit.extend(one_hot(virtual, plan))
        on_times.extend(record.on_times())
        camera_s.append(record.camera_s)
        download_s.append(record.download_s)
    print(f"{args.bursts} bursts, jitter 0-50 ms: frames lit by their LED alone "
          f"{100 * np.mean(lit):.1f} % of {len(lit)}")
    q = np.percentile(on_times, [50, 95, 100])
    print(f"LED on-time per frame: median {q[0]:.3f} s, p95 {q[1]:.3f} s, max {q[2]:.3f} s "
          "(target <= 0.45 s)")
    print(f"camera time of a 9-frame cycle: median {statistics.median(camera_s):.2f} s, max "
          f"{max(camera_s):.2f} s (target <= 3.5 s); downloads + checks here "
          f"{statistics.median(download_s):.2f} s")

    for name, make in FAULTS.items():
        detected = accepted_bad = accepted_ok = 0
        for seed in range(args.seeds):
            faults = make(rng)
            faults = BurstFaults(**{**faults.__dict__, "jitter_s": 0.05})
            virtual = VirtualBurstCamera(camera, 3.0, faults=faults, seed=seed)
            session = store.create()
            try:
                run_burst_cycle(ring, virtual, virtual, session,
                                BurstTiming(frame_rate=3.0, exposure_s=EXPOSURE_S), settings,
                                azimuths)
            except BurstError:
                detected += 1
                assert ring.states() == [False] * len(ring)
                continue
            if all(one_hot(virtual, plan)):
                accepted_ok += 1 if session.manifest["burst"]["warnings"] else 0
            else:
                accepted_bad += 1
        print(f"fault '{name}': {detected}/{args.seeds} refused, {accepted_ok} accepted with "
              f"a warning and every frame right, {accepted_bad} accepted mis-synced "
              "(target 0)")

    sync = XSync(config.capture.xsync_pin, pin_factory=factory)
    pin = factory.pin(config.capture.xsync_pin)
    drive = ContinuousDrive(camera, lambda closed: pin.drive_low() if closed
                            else pin.drive_high(), 3.0)
    started = time.perf_counter()
    run_burst_cycle(ring, drive, sync, store.create(),
                    BurstTiming(frame_rate=3.0, exposure_s=EXPOSURE_S), settings, azimuths)
    burst_s = time.perf_counter() - started
    camera.exposure_s = EXPOSURE_S
    started = time.perf_counter()
    run_capture_cycle(ring, camera, store.create(), settings)
    single_s = time.perf_counter() - started
    print(f"real time on the twin, 9 frames: burst {burst_s:.2f} s (camera at 3 frames/s), "
          f"single trigger {single_s:.2f} s (the twin has no USB trigger/download latency)")
    ring.close()
    sync.close()


if __name__ == "__main__":
    main()
