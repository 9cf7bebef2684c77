"""Benchmark of `smartflash solve` with many lights (RTI domes): 96 at 1 MP, 1000 at 0.25 MP.

Renders with its own forward model (not the solver's code) a textured Lambertian sphere with a
Blinn-Phong sheen under `count` lights spread over the upper hemisphere, as 8-bit JPEGs named
"IMG NNNN.jpg" (spaces, as RTI tools write them) listed in an .lp file, then times
`solve --lights dome.lp` with ls and robust in a fresh process each (fastest of --repeats; the
machine is shared), with peak RSS, and prints the mean normal error. Usage:
    python bench/bench_many.py [--repeats 1] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
from bench_solve import measure_cases

CASES = ((96, 1152, 864), (1000, 576, 432))  # lights, width, height


def dome(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    z = rng.uniform(np.sin(np.radians(15)), 1.0, count)
    phi = rng.uniform(0, 2 * np.pi, count)
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def render(folder: Path, count: int, width: int, height: int, seed: int = 1) -> np.ndarray:
    """The images, dome.lp and the true normals (returned)."""
    rng = np.random.default_rng(seed)
    lights = dome(count, seed)
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    radius = 0.45 * height
    x, y = (u - width / 2) / radius, (height / 2 - v) / radius
    inside = x * x + y * y < 1
    z = np.sqrt(np.clip(1 - x * x - y * y, 0, None))
    normal = np.where(inside[..., None], np.stack([x, y, z], -1), 0).astype(np.float32)
    texture = cv2.resize(rng.uniform(0.4, 0.9, (height // 16, width // 16)).astype(np.float32),
                         (width, height), interpolation=cv2.INTER_CUBIC)
    names = [f"IMG {k:04d}.jpg" for k in range(count)]
    view = np.array([0, 0, 1], np.float32)
    for name, light in zip(names, lights.astype(np.float32), strict=True):
        shade = np.clip(normal @ light, 0, None)
        half = (light + view) / np.linalg.norm(light + view)
        sheen = 0.3 * np.clip(normal @ half, 0, None) ** 40 * (shade > 0)
        lin = np.clip((texture * shade + sheen) * inside, 0, 1)
        srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
        noisy = srgb * 255 + rng.normal(0, 1.5, lin.shape)
        cv2.imwrite(str(folder / name), np.clip(np.round(noisy), 0, 255).astype(np.uint8),
                    [cv2.IMWRITE_JPEG_QUALITY, 92])
    lines = [str(count)] + [f"{n} {lx:.6f} {ly:.6f} {lz:.6f}"
                            for n, (lx, ly, lz) in zip(names, lights, strict=True)]
    (folder / "dome.lp").write_text("\n".join(lines) + "\n")
    cv2.imwrite(str(folder / "mask.png"), inside.astype(np.uint8) * 255)
    return normal


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--keep", type=Path)
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench-many-"))
    for count, width, height in CASES:
        folder = root / f"dome-{count}"
        folder.mkdir(parents=True, exist_ok=True)
        truth = render(folder, count, width, height)
        print(f"{count} lights at {width}x{height} ({width * height / 1e6:.2f} MP):")
        solve = [sys.executable, "-m", "smartflash", "solve", str(folder), "--lights",
                 str(folder / "dome.lp")]
        measure_cases([(f"  {m}", [*solve, "--method", m, "--out", str(folder / m)])
                       for m in ("ls", "robust")], args.repeats)
        inside = np.any(truth != 0, axis=2)
        for m in ("ls", "robust"):
            est = np.load(folder / m / "normal.npy")
            err = np.degrees(np.arccos(np.clip(np.sum(est * truth, -1), -1, 1)))[inside]
            timings = json.loads((folder / m / "result.json").read_text())["timings"]
            print(f"  {m:6s} mean error {err.mean():.2f} deg; decode {timings['decode_s']:.1f} s,"
                  f" solve {timings['solve_s']:.1f} s")
    print("(target: each within 1.0 GB peak RSS)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
