"""Accuracy of the calibration on renders of the twin with exact ground truth.

Prints the figures of the calibration issue's targets: intrinsics (focal length, board normal),
spot localisation with a lamp reflection and LED glow present, LED positions from 6 mirror
poses (realistic noise; and noise-free), the light direction at the object centre, for a
first-surface and a second-surface (3 mm acrylic) mirror, plus the time each step takes.

    python bench/bench_calibration.py [--size 2592x1728] [--poses 6] [--views 12]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from smartflash.pipeline.calibration.board import BoardSpec
from smartflash.pipeline.calibration.intrinsics import Intrinsics, calibrate_intrinsics
from smartflash.pipeline.calibration.lights import calibrate_lights
from smartflash.sim.calibration_scenes import Look, Mirror, SessionSpec, render_mirror_session
from smartflash.sim.camera_model import CameraModel
from smartflash.sim.simrig import SimRig

OBJECT_CENTRE = np.array([0.0, 0.0, 400.0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(_unit(a) * _unit(b), axis=-1), -1.0, 1.0)))


def run_case(name: str, root: Path, size: tuple[int, int], poses: int, views: int,
             thickness: float, noise: bool, seed: int) -> None:
    camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(*size)
    supersample = 3 if size[0] <= 1400 else 2
    spec = SessionSpec(camera=camera, rig=SimRig.ring(seed=seed), noise=noise, lamp=True,
                       mirror=Mirror(thickness_mm=thickness),
                       look=Look(glow=0.08, flicker=0.03, supersample=supersample))
    t0 = time.perf_counter()
    out = render_mirror_session(root / name, poses=poses, views=views, seed=seed, spec=spec,
                                image_format="jpeg" if noise else "linear")
    render_s = time.perf_counter() - t0
    truth = json.loads((out / "rig.json").read_text())
    board = BoardSpec(mirror_thickness_mm=thickness)
    print(f"\n== {name}: {size[0]}x{size[1]}, {poses} poses, mirror "
          f"{'first-surface' if thickness == 0 else f'second-surface {thickness:g} mm'}, "
          f"{'noise + JPEG' if noise else 'noise-free, 16-bit linear'} "
          f"(render {render_s:.0f} s)")
    K_true = np.array(truth["K"])
    if views:
        t0 = time.perf_counter()
        intr = calibrate_intrinsics(sorted((out / "views").iterdir()), board)
        took = time.perf_counter() - t0
        f_err = 100 * np.abs(np.diag(intr.K)[:2] / np.diag(K_true)[:2] - 1)
        normals = []
        for view in intr.views:
            if view.rejected is None:
                k = int(Path(view.path).stem.split("-")[1])
                n = cv2.Rodrigues(np.array(view.rvec))[0][:, 2]
                normals.append(_angles_deg(n, np.array(
                    truth["views"][k]["board_to_camera"]["normal"])))
        print(f"intrinsics ({took:.1f} s): focal error fx {f_err[0]:.3f} %, fy {f_err[1]:.3f} % "
              f"(target 0.1 %); board normal error rms {np.sqrt(np.mean(np.square(normals))):.3f}"
              f" deg, max {max(normals):.3f} deg (target 0.05); reprojection rms "
              f"{intr.rms_px:.3f} px")
    else:
        intr = Intrinsics(K_true, np.array(truth["dist"]), size)
        print("intrinsics: true K and dist")
    t0 = time.perf_counter()
    result = calibrate_lights(sorted(out.glob("pose-*")), intr, board)
    took = time.perf_counter() - t0
    true_pos = np.array([led["position_mm"] for led in truth["leds"]])
    err = np.linalg.norm(result.positions_mm - true_pos, axis=1)
    sigma = np.linalg.norm(result.uncertainty_mm, axis=1)
    angle = _angles_deg(result.positions_mm - OBJECT_CENTRE, true_pos - OBJECT_CENTRE)
    print(f"LED positions ({took:.1f} s): error max {err.max():.3f} mm, rms "
          f"{np.sqrt(np.mean(err ** 2)):.3f} mm (target 3 mm noisy / 0.5 mm noise-free); "
          f"reported 1-sigma {sigma.min():.2f}-{sigma.max():.2f} mm")
    print(f"light direction at the object centre {OBJECT_CENTRE.tolist()}: error max "
          f"{angle.max():.3f} deg (target 0.2 deg)")
    if thickness == 0:
        spots = []
        for k, pose in enumerate(result.poses):
            expected = np.array(truth["mirror_poses"][k]["spots_px_first_surface"])
            spots += [np.asarray(xy) - expected[int(i)] for i, xy in pose["spots_px"].items()]
        spots = np.array(spots)
        print(f"spots ({len(spots)} of {poses * len(true_pos)}): error rms "
              f"{np.sqrt(np.mean(np.sum(spots ** 2, 1))):.3f} px, max "
              f"{np.abs(spots).max():.3f} px (target 0.2 px rms, never the wrong blob)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="2592x1728", help="image size (5184x3456 = full)")
    parser.add_argument("--poses", type=int, default=6)
    parser.add_argument("--views", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.lower().split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        run_case("first-surface", root, size, args.poses, args.views, 0.0, True, args.seed)
        run_case("noise-free", root, size, args.poses, 0, 0.0, False, args.seed)
        run_case("acrylic-3mm", root, size, args.poses, 0, 3.0, True, args.seed)


if __name__ == "__main__":
    main()
