"""The trust grade's evidence on the twin: the same capture solved with the nominal ring and
with a calibration (the twin's true LED positions, as a perfect calibration would give), each
with its normal error against the twin's exact ground truth, its fit residual and coverage and
the grade pipeline/photometry/trust.py gives it.

The point it measures: the residual and the coverage barely move while the normal error goes
from about half a degree to many degrees, so a result cannot grade itself; the calibration has
to be part of the grade. Usage: python bench/bench_trust.py [--size 324x216] [--scene sphere]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from smartflash.cli import main
from smartflash.core.config import load_config
from smartflash.sim.camera_model import CameraModel
from smartflash.sim.simrig import SimRig


def one(root: Path, size: str, scene: str, calibrated: bool) -> dict:
    width, height = (int(v) for v in size.split("x"))
    if calibrated:
        rig = SimRig.from_config(load_config().rig, count=8, seed=0)
        rig.save(root / "data" / "calibration" / "latest.json",
                 CameraModel.canon_1200d().scaled(width, height))
    t0 = time.perf_counter()
    code = main(["run", "--simulate", "--out", str(root), "--size", size, "--scene", scene,
                 "--script", "wait:idle,press:shutter,wait:idle", "--timeout", "120"])
    if code != 0:
        raise SystemExit(f"run failed ({code})")
    (session,) = (root / "data" / "sessions").iterdir()
    result = json.loads((session / "results" / "result.json").read_text())
    quality = json.loads((root / "quality.json").read_text())
    return {"calibrated": calibrated, "method": result["method"],
            "mean_deg": quality["mean_deg"], "median_deg": quality.get("median_deg"),
            "residual": result.get("residual_median"),
            "coverage": result["solved_pixels"] / max(1, result["mask_pixels"]),
            "condition": result.get("light_condition_number"),
            "trust": result["trust"], "seconds": time.perf_counter() - t0}


def bench() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="324x216")
    parser.add_argument("--scene", default="sphere")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [one(Path(tmp) / name, args.size, args.scene, name == "cal")
                for name in ("nominal", "cal")]
    print(f"twin {args.scene} at {args.size}")
    print("lights       method  mean deg  median deg  residual  coverage  cond  grade  reasons")
    for r in rows:
        residual = "-" if r["residual"] is None else f"{100 * r['residual']:.2f}%"
        print(f"{'calibrated' if r['calibrated'] else 'nominal':<12} {r['method']:<7} "
              f"{r['mean_deg']:8.2f}  {r['median_deg'] or 0:10.2f}  {residual:>8}  "
              f"{100 * r['coverage']:7.1f}%  {r['condition'] or 0:4.1f}  "
              f"{r['trust']['grade']:<5}  {', '.join(r['trust']['reasons']) or '-'}")


if __name__ == "__main__":
    bench()
