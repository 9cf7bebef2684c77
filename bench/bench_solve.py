"""Benchmark of `smartflash solve` at the camera's full 18 MP against OpenCV's decode time.

Renders 8 synthetic 5184x3456 JPEGs with its own forward model, with sensor-like noise so the
files decode like real photographs: `--scene relief` (default) a bumpy textured relief under a
ring of 8 distant lights; `--scene sphere` a textured sphere in front of a flat lit background,
its limb in attached shadow, solved with a given mask.png (like the independent 18 MP set of
issue 15). Then runs, each in a fresh process, measuring wall time and peak RSS:
  decode-only (cv2.imread colour and grey of the 8 files), solve --method ls, --method robust,
  --preview (1/4), ls with --depth (over the full frame, or the sphere's mask: an iterative
  solve, integrate.py), and ls and robust --compact (the device's results
  footprint).
Prints one line per run, the results' bytes and write times (result.json), and the ratios the
issue sets targets for. Usage:
    python bench/bench_solve.py [--width 5184 --height 3456] [--keep DIR] [--scene sphere]
"""

from __future__ import annotations

import argparse
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

DECODE = """
import sys, cv2
for p in sys.argv[2:]:
    assert cv2.imread(p, int(sys.argv[1])) is not None
"""

MEASURE = """
import resource, subprocess, sys, time
t = time.perf_counter()
rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
wall = time.perf_counter() - t
if rc.returncode:
    sys.exit(rc.stderr)
use = resource.getrusage(resource.RUSAGE_CHILDREN)
print(wall, use.ru_utime + use.ru_stime, use.ru_maxrss / 1024.0)
"""


def ring_lights(count: int = 8, elevation_deg: float = 35.0) -> np.ndarray:
    zen = np.radians(90.0 - elevation_deg)
    az = np.arange(count) * 2 * np.pi / count
    return np.stack([np.sin(zen) * np.cos(az), np.sin(zen) * np.sin(az),
                     np.full(count, np.cos(zen))], axis=1)


def shade_rows(images: list[np.ndarray], r0: int, nrm: np.ndarray, alb: np.ndarray,
               lights: np.ndarray, rng: np.random.Generator) -> None:
    """Rows from `r0` of each light's 8-bit sRGB image: Lambertian shading of the normals
    `nrm` and albedo `alb`, plus 2 codes of Gaussian noise."""
    for img, light in zip(images, lights, strict=True):
        shade = np.clip(nrm @ light.astype(np.float32), 0, None)[..., None]
        lin = np.clip(alb * shade, 0, 1)
        srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
        noisy = srgb * 255 + rng.normal(0, 2.0, lin.shape).astype(np.float32)
        img[r0:r0 + nrm.shape[0]] = np.clip(np.round(noisy), 0, 255).astype(np.uint8)


def render(folder: Path, width: int, height: int, seed: int = 1) -> None:
    """Lambertian relief z = sum of Gaussian bumps, textured albedo, 8 lights, sRGB JPEG."""
    rng = np.random.default_rng(seed)
    lights = ring_lights()
    np.savetxt(folder / "lights.txt", lights, fmt="%.6f")
    bumps = [(rng.uniform(0, width), rng.uniform(0, height), rng.uniform(60, 500),
              rng.uniform(-0.6, 0.6)) for _ in range(40)]
    tint = np.array([0.55, 0.7, 0.8], np.float32)  # BGR
    texture = cv2.resize(rng.uniform(0.5, 1.0, (height // 16, width // 16)).astype(np.float32),
                         (width, height), interpolation=cv2.INTER_CUBIC)
    images = [np.empty((height, width, 3), np.uint8) for _ in lights]
    band = 256
    u = np.arange(width, dtype=np.float32)
    for r0 in range(0, height, band):
        v = np.arange(r0, min(r0 + band, height), dtype=np.float32)[:, None]
        gx = np.zeros((v.size, width), np.float32)
        gy = np.zeros((v.size, width), np.float32)
        for cx, cy, s, a in bumps:
            e = a * s * np.exp(-((u - cx) ** 2 + (v - cy) ** 2) / (2 * s * s)) / s
            gx += -e * (u - cx) / s
            gy += e * (v - cy) / s  # image rows go down, y goes up
        nrm = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
        alb = texture[r0:r0 + v.size, :, None] * tint
        shade_rows(images, r0, nrm, alb, lights, rng)
    for k, img in enumerate(images):
        cv2.imwrite(str(folder / f"{k}.JPG"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])


def render_sphere(folder: Path, width: int, height: int, seed: int = 2) -> None:
    """A textured Lambertian sphere (radius 0.45 of the height) in front of a flat lit
    background plane, 8 lights; mask.png is the sphere's disc, so the background is left out
    by a given mask while the limb's attached shadows are inside it."""
    rng = np.random.default_rng(seed)
    lights = ring_lights()
    np.savetxt(folder / "lights.txt", lights, fmt="%.6f")
    radius = 0.45 * height
    cx, cy = width / 2, height / 2
    texture = cv2.resize(rng.uniform(0.4, 1.0, (height // 24, width // 24)).astype(np.float32),
                         (width, height), interpolation=cv2.INTER_CUBIC)
    mask = np.zeros((height, width), np.uint8)
    images = [np.empty((height, width, 3), np.uint8) for _ in lights]
    u = np.arange(width, dtype=np.float32)
    for r0 in range(0, height, 256):
        v = np.arange(r0, min(r0 + 256, height), dtype=np.float32)[:, None]
        x, y = (u - cx) / radius, (cy - v) / radius
        r2 = x * x + y * y
        inside = r2 < 1.0
        z = np.sqrt(np.clip(1.0 - r2, 0.0, None))
        nrm = np.stack([np.where(inside, x, 0), np.where(inside, y, 0),
                        np.where(inside, z, 1)], axis=-1).astype(np.float32)
        mask[r0:r0 + v.size] = inside * 255
        alb = np.where(inside, texture[r0:r0 + v.size], 0.5)[..., None] * np.float32(0.8)
        shade_rows(images, r0, nrm, alb, lights, rng)
    cv2.imwrite(str(folder / "mask.png"), mask)
    for k, img in enumerate(images):
        cv2.imwrite(str(folder / f"{k}.JPG"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])


def results_report(out: Path) -> str:
    """Bytes of a results folder and its write time (result.json's timings)."""
    import json

    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    timings = json.loads((out / "result.json").read_text())["timings"]
    return (f"{size / 1e6:7.1f} MB, write {timings['write_s']:.2f} s, solve (streamed writes) "
            f"{timings['solve_s']:.2f} s")


def measure(cmd: list[str], repeats: int) -> tuple[float, float, float]:
    """Fastest of `repeats` runs (the machine is shared): wall s, CPU s of that run, and the
    largest peak RSS in MB over all runs. The command's --out folder is removed before each
    run (untimed): replacing an earlier run's 540 MB of results frees their disk blocks and
    cached pages, up to 0.9 s that belongs to no solve."""
    runs = []
    for _ in range(repeats):
        if "--out" in cmd:
            shutil.rmtree(cmd[cmd.index("--out") + 1], ignore_errors=True)
        out = subprocess.run([sys.executable, "-c", MEASURE, *cmd], capture_output=True,
                             text=True)
        if out.returncode:
            raise SystemExit(f"failed: {' '.join(cmd)}\n{out.stderr}")
        runs.append(tuple(float(v) for v in out.stdout.split()))
    wall, cpu, _ = min(runs)
    return wall, cpu, max(r[2] for r in runs)


def bench_folder(doc: str, prefix: str, repeats: int, ready: str,
                 render_into: Callable[[Path, int, int], None],
                 scenes: dict[str, Callable[[Path, int, int], None]] | None = None
                 ) -> tuple[Path, int]:
    """The benchmarks' common options (--width, --height, --keep, --repeats): the folder to
    work in, rendered by `render_into(folder, width, height)` unless it already holds `ready`,
    and the runs per case."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--width", type=int, default=5184)
    parser.add_argument("--height", type=int, default=3456)
    parser.add_argument("--keep", type=Path, help="render into (and keep) this folder")
    parser.add_argument("--repeats", type=int, default=repeats,
                        help="runs per case; the fastest counts")
    if scenes:
        parser.add_argument("--scene", choices=sorted(scenes), default=next(iter(scenes)))
    args = parser.parse_args()
    if scenes:
        render_into = scenes[args.scene]
    folder = args.keep or Path(tempfile.mkdtemp(prefix=prefix))
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / ready).exists():
        t = time.perf_counter()
        render_into(folder, args.width, args.height)
        print(f"rendered 8 x {args.width}x{args.height} JPEGs in {time.perf_counter() - t:.1f} s"
              f" into {folder}")
    return folder, args.repeats


def measure_cases(cases: list[tuple[str, list[str]]], repeats: int
                  ) -> dict[str, tuple[float, float, float]]:
    """measure() each (name, command) and print its line."""
    rows = {}
    width = max(len(name) for name, _ in cases)
    for name, cmd in cases:
        rows[name] = measure(cmd, repeats)
        wall, cpu, rss = rows[name]
        print(f"{name:{width}s} wall {wall:6.2f} s   CPU {cpu:6.2f} s   peak RSS {rss:6.0f} MB")
    return rows


def main() -> int:
    folder, repeats = bench_folder(__doc__, "bench-solve-", 3, "7.JPG", render,
                                   {"relief": render, "sphere": render_sphere})
    files = [str(folder / f"{k}.JPG") for k in range(8)]
    size_mb = sum(Path(f).stat().st_size for f in files) / 1e6
    solve = [sys.executable, "-m", "smartflash", "solve", str(folder)]
    masked = (folder / "mask.png").exists()  # the sphere scene: solved with its given mask
    rows = measure_cases([
        ("decode colour", [sys.executable, "-c", DECODE, str(int(cv2.IMREAD_COLOR)), *files]),
        ("decode grey", [sys.executable, "-c", DECODE, str(int(cv2.IMREAD_GRAYSCALE)), *files]),
        ("solve ls", [*solve, "--method", "ls", "--out", str(folder / "out-ls")]),
        ("solve robust", [*solve, "--method", "robust", "--out", str(folder / "out-robust")]),
        ("solve --preview", [*solve, "--preview", "--out", str(folder / "out-preview")]),
        ("solve ls --compact", [*solve, "--compact", "--out", str(folder / "out-ls-compact")]),
        ("solve robust --compact", [*solve, "--method", "robust", "--compact",
                                    "--out", str(folder / "out-robust-compact")]),
        # the full frame's depth is one DCT; within a mask, multigrid conjugate gradients
        ("ls + depth (masked)" if masked else "ls + depth (full frame)",
         [*solve, "--depth", "--out", str(folder / "out-depth")]
         + ([] if masked else ["--auto-mask", "none"])),
    ], repeats)
    for name in ("out-ls", "out-robust", "out-ls-compact", "out-robust-compact"):
        print(f"results {name:20s} {results_report(folder / name)}")
    dec = rows["decode colour"][0]
    ls = rows["solve ls"][0]
    print(f"inputs: {size_mb:.1f} MB of JPEG")
    print(f"ls / decode colour      = {ls / dec:.2f}  (target <= 1.5)")
    print(f"ls / decode grey        = {ls / rows['decode grey'][0]:.2f}")
    print(f"ls / decode colour, CPU = {rows['solve ls'][1] / rows['decode colour'][1]:.2f}"
          "  (what contention from other processes leaves comparable)")
    print(f"robust / ls             = {rows['solve robust'][0] / ls:.2f}  (target <= 4)")
    print(f"compact ls / decode     = {rows['solve ls --compact'][0] / dec:.2f}")
    print(f"preview wall            = {rows['solve --preview'][0]:.2f} s  (target <= 1 s)")
    print(f"max peak RSS            = {max(r[2] for r in rows.values()):.0f} MB"
          "  (target <= 1000 MB)")
    print("(decode rows time a whole interpreter start + 8 imreads: the fairest comparison with a"
          " CLI run)")
    print(f"own process max RSS     = "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB (renderer)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
