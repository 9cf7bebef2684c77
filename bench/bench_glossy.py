"""Accuracy of ls, robust and near on the twin's glossy scenes (small renders; issue 15).

Renders with the twin (sim/render.py, GGX lobes of sim/brdf.py: not the solvers' model) the
sphere and the relief plate at roughness 0.1-0.3 and specular strength 0.2-0.5 on the lens
ring (10 deg off axis), the 16 and 30 deg test rings and the lens ring cross-polarised (2 %
depolarised, exposure raised by the films' 1 / 0.42^2; robust told so, --cross-polarised),
with and without sensor noise, distant lights and equal LED gains, and prints the mean normal
error of each method: ls, robust with an orthographic view, and robust given the session's
rig file (--calibration rig.json: the camera, so the lobe fit sees each pixel's view
direction), with the robust / ls ratios (target <= 0.4 at 16 and 30 deg; the noise-free
renders are the test definition, with noise the matte sphere's own error is the floor) and
near with its robust and its ls estimator on the lens ring (near lights). Usage:
    python bench/bench_glossy.py [--size 324x216]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from smartflash.pipeline.photometry.api import solve_folder
from smartflash.sim.brdf import Polariser
from smartflash.sim.session import render_session
from smartflash.sim.simrig import DEFAULT_INTENSITY_CD, SimRig

GLOSS = ((0.0, 0.3), (0.2, 0.1), (0.5, 0.1), (0.2, 0.3), (0.5, 0.2), (0.5, 0.3))


def error(folder: Path, **options) -> float:
    gt = np.load(folder / "gt_normal.npy")
    name = "-".join("camera" if isinstance(v, Path) else str(v) for v in options.values())
    result = solve_folder(folder, folder / name, **options)
    est = np.load(result.files["normal"])
    ok = np.any(gt != 0, axis=2) & (np.load(result.files["inliers"]) >= 3)
    return float(np.degrees(np.arccos(np.clip(np.sum(est * gt, -1), -1, 1)))[ok].mean())


def ratio(value: float, ls: float) -> float:
    return value / ls if ls > 0.05 else float("nan")


def rig_for(ring: str) -> SimRig:
    if ring == "crossed":
        kit = Polariser(0.02)
        return SimRig.ring(gain_spread=0.0, polariser=kit,
                           intensity_cd=DEFAULT_INTENSITY_CD / kit.diffuse)
    if ring == "10deg":
        return SimRig.ring(gain_spread=0.0)
    return SimRig.off_axis(float(ring[:-3]), gain_spread=0.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="324x216")
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    root = Path(tempfile.mkdtemp(prefix="bench-glossy-"))
    print(f"{'scene':7s} {'ring':8s} {'noise':5s} {'k_s':>4s} {'r':>4s}   ls    robust  ratio"
          "  +camera  ratio")
    for scene in ("sphere", "relief"):
        for ring in ("10deg", "16deg", "30deg", "crossed"):
            for noise in (False, True):
                for ks, r in GLOSS:
                    folder = render_session(root / f"{scene}-{ring}-{noise}-{ks}-{r}", scene,
                                            size=size, image_format="linear", seed=1,
                                            rig=rig_for(ring), light_model="distant",
                                            noise=noise, scene_kwargs={"ks": ks,
                                                                       "roughness": r})
                    crossed = {"cross_polarised": True} if ring == "crossed" else {}
                    ls = error(folder, method="ls")
                    rb = error(folder, method="robust", **crossed)
                    cam = error(folder, method="robust", calibration=folder / "rig.json",
                                **crossed)
                    print(f"{scene:7s} {ring:8s} {str(noise):5s} {ks:4.1f} {r:4.2f} "
                          f"{ls:6.2f} {rb:7.2f}  {ratio(rb, ls):5.2f}  {cam:7.2f}  "
                          f"{ratio(cam, ls):5.2f}", flush=True)
    print("near-light solving (near lights, calibrated rig), sphere, lens ring, noise:")
    for ks, r in GLOSS:
        folder = render_session(root / f"near-{ks}-{r}", "sphere", size=size,
                                image_format="linear", seed=1, rig=SimRig.ring(),
                                scene_kwargs={"ks": ks, "roughness": r})
        near = {m: error(folder, method="near", calibration=folder / "rig.json",
                         near_method=m) for m in ("ls", "robust")}
        print(f"  k_s {ks:.1f} r {r:.2f}: near/ls {near['ls']:.2f}  near/robust "
              f"{near['robust']:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
