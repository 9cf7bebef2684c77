"""Issue 14's targets on the twin: the appliance's own calibration (mirror poses, then the
white card) of a ring with real beams (mu from a viewing angle with a +-3 deg spread, axes
4 deg off their aim) behind a vignetting lens, then near-light solves of the sphere and the
relief plate with that calibration, against the twin's truth.

Prints, per LED viewing angle: axis, mu and gain errors of the beam fit; the sphere's mean
normal error with the calibration, with the true beams and with the old assumptions (nominal
aim, mu = 1, true gains); the plate's error beside its noise bound (Cramer-Rao, per pixel from
a noise-free render). `python bench/bench_beams.py [--angles 70,30] [--size 648x432]`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from smartflash.core.rigfile import load_rig, mu_from_viewing_angle, save_rig
from smartflash.pipeline.calibration.beams import assume_nominal_beams, calibrate_beams
from smartflash.pipeline.calibration.board import BoardSpec
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.intrinsics import Intrinsics
from smartflash.pipeline.calibration.lights import calibrate_lights
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.sim.calibration_scenes import (
    SessionSpec,
    render_gain_session,
    render_mirror_session,
)
from smartflash.sim.camera_model import CameraModel, Sensor
from smartflash.sim.session import render_session
from smartflash.sim.simrig import SimRig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_near_twin import normal_noise_bound_deg  # noqa: E402  (the tests' bound)

AIM = (0.0, 0.0, 300.0)


def _error_deg(result, gt: np.ndarray) -> float:
    normal = np.load(result.files["normal"])
    solved = (np.load(result.files["inliers"]) >= 3) & np.any(gt != 0, axis=2)
    return float(np.degrees(np.arccos(np.clip(np.sum(normal * gt, axis=2), -1, 1)))[
        solved].mean()), solved


def _solve(folder: Path, calibration: Path, out: Path):
    return solve_folder(folder, out, method="near", calibration=calibration)


def run(angle: float, size: tuple[int, int], work: Path) -> None:
    camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(*size)
    rig = SimRig.ring(viewing_angle_deg=angle, axis_error_deg=4.0, seed=3)
    spec = SessionSpec(camera=camera, rig=rig)
    print(f"\n== LEDs of {angle:g} deg (true mu {rig.mu.min():.2f}-{rig.mu.max():.2f}), "
          f"axes 4 deg off, lens vignetting, {size[0]}x{size[1]}")
    start = time.perf_counter()
    mirror = render_mirror_session(work / "mirror", poses=6, views=0, seed=3, spec=spec)
    card = render_gain_session(work / "card", seed=3, spec=spec)
    intr = Intrinsics(camera.K, camera.dist, camera.size)
    try:
        lights = calibrate_lights(sorted(mirror.glob("pose-*")), intr, BoardSpec())
    except CalibrationError as err:
        print(f"position calibration (mirror) fails first: {err}")
        return
    pos_err = np.linalg.norm(lights.positions_mm - rig.positions_mm, axis=1)
    print(f"positions: max error {pos_err.max():.2f} mm")
    try:
        t0 = time.perf_counter()
        fit = calibrate_beams(card, lights.positions_mm, intr, BoardSpec(), aim_mm=AIM,
                              mu_start=mu_from_viewing_angle(angle))
        fit_s = time.perf_counter() - t0
    except CalibrationError as err:
        print(f"beam calibration (white card) refuses: {err}")
        return
    axis = np.degrees(np.arccos(np.clip(np.sum(fit.axes * rig.axes, axis=1), -1, 1)))
    gains = rig.gains / rig.gains.mean()
    print(f"beam fit ({fit_s:.1f} s): axis error max {axis.max():.2f} deg, mu error max "
          f"{np.abs(fit.mu / rig.mu - 1).max():.1%}, gain error max "
          f"{np.abs(fit.gains / gains - 1).max():.2%}, residual max {fit.residual.max():.2%}"
          f", flat field {'yes' if fit.flat_field else 'no'}")
    calib = lights.to_rig()
    fit.apply(calib, str(card))
    calibrated = save_rig(work / "calibrated.json", calib)
    nominal = lights.to_rig()                  # what was assumed before: nominal aim, mu 1
    for led, gain in zip(nominal.leds, gains, strict=True):
        led.gain = float(gain)                 # (with the true gains, to isolate the beams)
    assume_nominal_beams(nominal, AIM, 1.0)
    old = save_rig(work / "nominal-mu1.json", nominal)
    for scene in ("sphere", "relief"):
        folder = render_session(work / scene, scene, size=size, image_format="linear", seed=3,
                                rig=rig, camera=camera)
        gt = np.load(folder / "gt_normal.npy")
        errors = {}
        for name, path in (("calibrated", calibrated), ("true beams", folder / "rig.json"),
                           ("nominal, mu 1", old)):
            errors[name], solved = _error_deg(_solve(folder, path, work / f"{scene}-{name}"), gt)
        line = ", ".join(f"{k} {v:.2f} deg" for k, v in errors.items())
        if scene == "relief":
            clean = render_session(work / "relief-clean", scene, size=size,
                                   image_format="linear", seed=3, rig=rig, camera=camera,
                                   noise=False)
            bound = normal_noise_bound_deg(clean, solved, Sensor().full_well_e,
                                           Sensor().read_noise_e)
            line += f"; noise bound {bound:.2f} deg"
        print(f"{scene}: {line}")
    print(f"({time.perf_counter() - start:.0f} s in all; machine shared)")
    true_rig = json.loads((work / "sphere" / "rig.json").read_text())
    assert len(true_rig["leds"]) == rig.count
    assert load_rig(calibrated).extra["beams"]["flat_field"] == (fit.flat_field is not None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--angles", default="70,30")
    parser.add_argument("--size", default="648x432")
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    for angle in (float(a) for a in args.angles.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            run(angle, size, Path(tmp))


if __name__ == "__main__":
    main()
