"""Appliance latencies on the simulated rig: button press -> OLED update, press -> preview.

The buttons are pressed on gpiozero mock pins (edges go through gpiozero and the appliance's
event queue exactly as on the Pi); the times are taken from when the dummy OLED received each
frame. I2C transfer time is not included (about 25 ms per full 128x64 frame at 400 kHz on the
Pi). Usage: python bench/bench_appliance.py [--size 648x432] [--presses 20]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import threading
import time
from pathlib import Path

from smartflash.appliance.export import StickDetector
from smartflash.appliance.service import build_appliance
from smartflash.core.config import load_config
from smartflash.sim.world import SimWorld, wait_for

TARGET_MS = 100.0


def title_starts(image, text: str) -> bool:
    """True when the OLED frame's title bar begins with `text` (pixel comparison)."""
    from smartflash.appliance import pages

    box = (0, 0, 1 + 6 * len(text), pages.TITLE_H)
    return image.crop(box).tobytes() == pages.text_page(text, []).image.crop(box).tobytes()


def first_frame_after(world: SimWorld, t0: float, title: str, timeout_s: float = 600.0) -> float:
    """Seconds from t0 until the OLED first showed a frame whose title begins with `title`."""
    deadline = time.monotonic() + timeout_s
    seen = 0
    while time.monotonic() < deadline:
        frames = world.oled.frames[seen:]
        for t, image in frames:
            if t >= t0 and title_starts(image, title):
                return t - t0
        seen += len(frames)
        time.sleep(0.001)
    raise TimeoutError(f"no {title!r} frame within {timeout_s} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="648x432")
    parser.add_argument("--presses", type=int, default=20)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    config = load_config()
    with tempfile.TemporaryDirectory() as tmp:
        world = SimWorld(config, Path(tmp), size=(width, height), record_frames=False)
        appliance = build_appliance(config, world.camera, pin_factory=world.factory,
                                    oled=world.oled, data_root=world.data_root,
                                    detector=StickDetector(world.mountinfo, [world.media]))
        ctl = appliance.controller
        stop = threading.Event()
        thread = appliance.start_thread(stop)
        wait_for(ctl, "idle", 60)
        mode = world.factory.pin(config.buttons.mode_pin)
        latencies = []
        for k in range(args.presses):
            mode.drive_low()
            time.sleep(0.08)
            expected = "CONTROLS" if k % 2 == 0 else "READY"
            t0 = time.monotonic()
            mode.drive_high()                      # a mode press is emitted on release
            latencies.append(first_frame_after(world, t0, expected, 5.0) * 1000)
            time.sleep(0.25)                       # let the frame throttle window pass
        shutter = world.factory.pin(config.buttons.shutter_pin)
        t0 = time.monotonic()
        shutter.drive_low()
        capture_ms = first_frame_after(world, t0, "CAPTURING", 5.0) * 1000
        time.sleep(0.08)
        shutter.drive_high()
        solving_s = first_frame_after(world, t0, "SOLVING")
        preview_s = first_frame_after(world, t0, "PREVIEW")
        wait_for(ctl, "idle", 600)
        total_s = time.monotonic() - t0
        stop.set()
        thread.join(30)
        appliance.close()
        world.close()
    print(f"simulated sensor {width}x{height}, {args.presses} mode presses")
    print(f"mode press -> OLED page: median {statistics.median(latencies):.1f} ms, "
          f"max {max(latencies):.1f} ms (target <= {TARGET_MS:.0f} ms)")
    print(f"shutter press -> OLED 'CAPTURING': {capture_ms:.1f} ms")
    print(f"shutter press -> preview on the OLED: {preview_s:.2f} s "
          f"(capture of 9 frames + preview solve at 1/{config.solve.preview_scale})")
    print(f"  of which capture (twin rendering 9 frames): {solving_s:.2f} s, "
          f"capture done -> preview on the OLED: {preview_s - solving_s:.2f} s")
    print(f"shutter press -> full result, back in idle: {total_s:.2f} s")


if __name__ == "__main__":
    main()
