"""The response fit on real cameras' tone curves: every curve x bracket design, fit and solve.

For each measured tone curve of the twin's camera family (sim/tone_profiles.py: darktable's
base curves fitted to real cameras' raw + JPEG pairs) a white-card bracket is rendered in four
designs, fitted (`fit_bracket_folder`), and a coloured Lambertian sphere of the same camera
(the fine mode's 4 JPEGs per LED, shot noise, q95, exposed 0.7 x the shipped time so that its
brightest codes stay near 235) is solved with the fitted curve (near-light solve):

- "half/vignetted": half stops over the EOS 1200D's third-stop list, the card as the gain
  step sees it (the lens's vignetting, the beam's falloff, the board around it);
- "third": third stops (the gain step's plan);
- "half/graded": half stops, the card lit over a wider range (1.5 stops across the frame);
- "half/nominal": a half-stop camera (1/45, 1/90, 1/180 ...) whose bracket.json carries the
  labels' face values as seconds: the times come from the labels by the APEX rule.

Every frame lasts its APEX time plus a shutter error of 30 us rms (1/6 stop at 1/4000 s).
Printed per cell: the sphere's mean error (deg; target <= 0.6) and the fit's largest error
against the true inverse curve over codes 20-245 (%); per curve the same sphere solved with
the exact inverse ("exact": the floor the twin's noise and 8-bit codes set).
`python bench/bench_response_curves.py [--size 324x216] [--profiles a,b,...] [--keep DIR]`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.response import ResponseCurve, fit_bracket_folder
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.sim.calibration_scenes import render_response_bracket
from smartflash.sim.camera_model import Exposure
from smartflash.sim.engine import tone_curve
from smartflash.sim.session import render_session

PROFILES = ("canon-eos-like", "nikon-d7000", "sony-rx100m2", "pentax-k5")
HALF_STOP_SPEEDS = ("1", "0.7", "0.5", "0.3", "1/4", "1/6", "1/8", "1/10", "1/15", "1/20",
                    "1/30", "1/45", "1/60", "1/90", "1/125", "1/180", "1/250", "1/350",
                    "1/500", "1/750", "1/1000", "1/1500", "1/2000", "1/3000", "1/4000")
DESIGNS = {
    "half/vignetted": {"step_stops": 0.5},
    "third": {"step_stops": 1 / 3},
    "half/graded": {"step_stops": 0.5, "grade": 1.5},
    "half/nominal": {"step_stops": 0.5, "speeds": HALF_STOP_SPEEDS, "nominal": True},
}
ALBEDO = (0.7, 0.55, 0.45)
EXPOSURE_SCALE = 0.7     # the sphere's brightest codes near 235: a measured curve compresses
FRAMES_PER_LED = 4       # its highlights (the shipped exposure puts them at 245-250)


def true_inverse(profile: str) -> np.ndarray:
    """(256,) exposure of each code under `profile` (the curve inverted numerically)."""
    levels = np.linspace(0, 1, 65536)
    return np.interp(np.arange(256), tone_curve(levels, profile) * 255, levels)


def exact_curve(profile: str) -> ResponseCurve:
    g = np.maximum.accumulate(np.maximum(true_inverse(profile), 1e-7))
    return ResponseCurve(np.stack([g, g, g], axis=1), g, top_code=250)


def curve_error(curve: ResponseCurve, profile: str) -> float:
    """Largest relative error (%) of the fitted channels over codes 20-245, scale-free."""
    truth = true_inverse(profile)[20:246]
    worst = 0.0
    for g in (curve.channels[20:246, c] for c in range(3)):
        ratio = g / truth
        ratio = ratio / np.exp(np.mean(np.log(ratio)))
        worst = max(worst, float(np.abs(ratio - 1).max()))
    return 100 * worst


def sphere_error(folder: Path, curve: ResponseCurve | None, out: Path) -> float:
    rig = json.loads((folder / "rig.json").read_text())
    if curve is not None:
        rig["response"] = curve.to_json()
    calibration = out.with_suffix(".json")
    calibration.write_text(json.dumps(rig))
    result = solve_folder(folder, out_dir=out, method="near", calibration=calibration,
                          mask=folder / "mask.png")
    n = np.load(result.out_dir / "normal.npy")
    gt = np.load(folder / "gt_normal.npy")
    m = (cv2.imread(str(folder / "mask.png"), 0) > 0) & (np.linalg.norm(n, axis=2) > 0)
    return float(np.degrees(np.arccos(np.clip(np.sum(n * gt, axis=2), -1, 1)))[m].mean())


def cell(root: Path, profile: str, design: str, sphere: Path, size: tuple[int, int]
         ) -> tuple[float | None, float | None, str]:
    """(sphere error, curve error, note) of one curve x design."""
    bracket = render_response_bracket(root / f"{profile}-{design.replace('/', '-')}", profile,
                                      size=size, **DESIGNS[design])
    try:
        curve = fit_bracket_folder(bracket)
    except CalibrationError as err:
        return None, None, str(err)
    error = sphere_error(sphere, curve, root / f"solve-{profile}-{design.replace('/', '-')}")
    return error, curve_error(curve, profile), ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="324x216")
    parser.add_argument("--profiles", default=",".join(PROFILES))
    parser.add_argument("--keep", metavar="DIR")
    args = parser.parse_args(argv)
    size = tuple(int(v) for v in args.size.split("x"))
    root = Path(args.keep or tempfile.mkdtemp(prefix="bench-response-"))
    start = time.perf_counter()
    print(f"{'curve':22s} {'exact':>6s} " + " ".join(f"{d:>18s}" for d in DESIGNS))
    refused, over, excess = 0, 0, 0.0
    for profile in args.profiles.split(","):
        shipped = Exposure.shipped()
        exposure = replace(shipped, shutter_s=shipped.shutter_s * EXPOSURE_SCALE)
        sphere = render_session(root / f"sphere-{profile}", "sphere", size=size,
                                profile=profile, scene_kwargs={"albedo": ALBEDO},
                                exposure=exposure, frames_per_led=FRAMES_PER_LED)
        exact = sphere_error(sphere, exact_curve(profile), root / f"exact-{profile}")
        cells = []
        for design in DESIGNS:
            error, fit, note = cell(root, profile, design, sphere, size)
            if error is None:
                refused += 1
                cells.append(f"{'refused':>18s}")
                print(f"  {profile} {design}: {note}", file=sys.stderr)
            else:
                over += error > 0.6
                excess = max(excess, error - exact)
                cells.append(f"{error:8.2f} deg {fit:4.1f} %")
        print(f"{profile:22s} {exact:6.2f} " + " ".join(cells), flush=True)
    print(f"refused: {refused}; over 0.6 deg: {over}; largest excess over the exact inverse: "
          f"{excess:.2f} deg; {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
