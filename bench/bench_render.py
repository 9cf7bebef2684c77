"""Benchmark of the twin's renderer (issue 3 targets: 9 frames at 1296x864 <= 5 s; a full
18 MP frame within 2 GB of memory).

For each scene: the time to produce the 9 frames of a capture cycle (ambient + 8 LEDs) as the
simulated camera does it (render, sensor noise, JPEG encode), wall and CPU time. With --full,
one full-size 5184x3456 frame per scene in a fresh process, with its peak resident memory.

    .venv/bin/python bench/bench_render.py [--size 1296x864] [--scenes sphere blocks] [--full]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time

import numpy as np

from smartflash.sim.camera import SimulatedCamera
from smartflash.sim.camera_model import CameraModel
from smartflash.sim.library import make_scene, scene_names
from smartflash.sim.simrig import SimRig


def nine_frames(scene: str, size: tuple[int, int], image_format: str) -> tuple[float, float]:
    """Wall and CPU seconds for ambient + 8 LED frames, from a cold camera."""
    wall, cpu = time.perf_counter(), time.process_time()
    rig = SimRig.ring()
    cam = SimulatedCamera(make_scene(scene), rig, lambda: [0.0] * rig.count,
                          CameraModel.canon_1200d().scaled(*size), image_format=image_format)
    for weights in [np.zeros(rig.count), *np.eye(rig.count)]:
        cam.encode(cam.render_linear(weights))
    return time.perf_counter() - wall, time.process_time() - cpu


def full_frame(scene: str) -> None:
    """Child process: one 18 MP JPEG frame lit by LED 0; prints seconds and peak RSS."""
    wall = time.perf_counter()
    rig = SimRig.ring()
    cam = SimulatedCamera(make_scene(scene), rig, lambda: [0.0] * rig.count,
                          CameraModel.canon_1200d())
    data = cam.encode(cam.render_linear(np.eye(rig.count)[0]))
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{time.perf_counter() - wall:.1f} {peak_mb:.0f} {len(data)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="1296x864")
    parser.add_argument("--scenes", nargs="*", default=scene_names())
    parser.add_argument("--format", default="jpeg", choices=["jpeg", "linear"])
    parser.add_argument("--full", action="store_true", help="also one 18 MP frame per scene")
    parser.add_argument("--full-child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.full_child:
        full_frame(args.full_child)
        return 0
    size = tuple(int(v) for v in args.size.split("x"))
    print(f"9 frames (ambient + 8 LEDs) at {size[0]}x{size[1]}, {args.format}, "
          f"target <= 5 s")
    for scene in args.scenes:
        wall, cpu = nine_frames(scene, size, args.format)
        print(f"  {scene:20s} wall {wall:6.2f} s   cpu {cpu:6.2f} s")
    if args.full:
        print("one 5184x3456 JPEG frame (row bands), target <= 2048 MB peak RSS")
        for scene in args.scenes:
            out = subprocess.run([sys.executable, __file__, "--full-child", scene],
                                 capture_output=True, text=True, check=True).stdout.split()
            print(f"  {scene:20s} wall {float(out[0]):6.1f} s   peak RSS {out[1]:>5s} MB   "
                  f"JPEG {int(out[2]) / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
