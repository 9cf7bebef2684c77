"""Benchmark of `smartflash solve --method near` at the camera's full 18 MP against `ls`.

Renders with its own forward model (not the solver's code) 8 JPEGs of 5184x3456: a textured
relief (Gaussian bumps on a plane at 300 mm) lit by a ring of 8 near point LEDs (radius
45 mm, 45 mm in front of the lens, +-10 % gains, cos^1 emission about axes aimed at the
subject, inverse-square falloff), seen by a pinhole camera, plus the rig file with K and the
LEDs. Then times, each in fresh processes (fastest of --repeats; the machine is shared), the
OpenCV decode of the 8 files, `solve --method ls` (directions from the scene centre) and
`solve --method near --calibration rig.json` with its robust and its ls estimator, and the
robust one again within a disc mask (the appliance's case: its full-resolution depth is then
the masked iterative solve), with CPU time and peak RSS, and prints the ratios the issues set
targets for (near robust <= 6 x ls, near ls <= 5 x ls, peak RSS <= 1000 MB) and the accuracy
of each against the rendered normals. Usage:
    python bench/bench_near.py [--width 5184 --height 3456] [--keep DIR] [--repeats 2]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
from bench_solve import DECODE, bench_folder, measure_cases

RING_MM, OFFSET_MM, DISTANCE_MM, FOCAL_PX_PER_WIDTH = 45.0, 45.0, 300.0, 1.57


def ring(seed: int = 3):
    phi = np.arange(8) * 2 * np.pi / 8
    pos = np.stack([-RING_MM * np.sin(phi), -RING_MM * np.cos(phi), np.full(8, OFFSET_MM)], 1)
    axes = np.array([0.0, 0.0, DISTANCE_MM]) - pos
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    gains = 1.0 + 0.1 * np.random.default_rng(seed).uniform(-1, 1, 8)
    return pos, axes, gains


def render(folder: Path, width: int, height: int, seed: int = 5) -> None:
    rng = np.random.default_rng(seed)
    f = FOCAL_PX_PER_WIDTH * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    pos, axes, gains = ring()
    bumps = [(rng.uniform(-60, 60), rng.uniform(-40, 40), rng.uniform(4, 15),
              rng.uniform(-3, 3)) for _ in range(25)]

    def height_and_slope(x, y):
        h = np.zeros_like(x)
        hx = np.zeros_like(x)
        hy = np.zeros_like(x)
        for cx, cy, s, a in bumps:
            e = a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s))
            h += e
            hx += -e * (x - cx) / (s * s)
            hy += -e * (y - cy) / (s * s)
        return h, hx, hy

    texture = cv2.resize(rng.uniform(0.55, 0.9, (height // 32, width // 32)).astype(np.float32),
                         (width, height), interpolation=cv2.INTER_CUBIC)
    images = [np.empty((height, width, 3), np.uint8) for _ in range(8)]
    truth = np.empty((height, width, 3), np.float16)
    tint = np.array([0.8, 0.9, 1.0], np.float32)
    u = np.arange(width, dtype=np.float64)
    level = 0.5 / (gains.mean() / (DISTANCE_MM - OFFSET_MM) ** 2)
    for r0 in range(0, height, 128):
        v = np.arange(r0, min(r0 + 128, height), dtype=np.float64)[:, None]
        mx, my = np.broadcast_arrays((u[None, :] - K[0, 2]) / f, (v - K[1, 2]) / f)
        z = np.full(mx.shape, DISTANCE_MM)
        for _ in range(6):  # ray / surface Z = D - h(X, Y), h small: fixed point
            h, hx, hy = height_and_slope(z * mx, z * my)
            z = DISTANCE_MM - h
        pts = np.stack([z * mx, z * my, z], -1)
        n_cv = -np.stack([hx, hy, np.ones_like(hx)], -1)
        n_cv /= np.linalg.norm(n_cv, axis=-1, keepdims=True)
        truth[r0:r0 + v.size] = n_cv * [1, -1, -1]
        albedo = texture[r0:r0 + v.size, :, None] * tint
        for k in range(8):
            d = pos[k] - pts
            r2 = np.sum(d * d, -1)
            lv = d / np.sqrt(r2)[..., None]
            emit = np.clip(-(lv @ axes[k]), 0, None)
            shade = np.clip(np.sum(n_cv * lv, -1), 0, None) * emit * gains[k] / r2 * level
            lin = np.clip(albedo * shade[..., None].astype(np.float32), 0, 1)
            srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
            noisy = srgb * 255 + rng.normal(0, 1.5, lin.shape).astype(np.float32)
            images[k][r0:r0 + v.size] = np.clip(np.round(noisy), 0, 255).astype(np.uint8)
    for k, img in enumerate(images):
        cv2.imwrite(str(folder / f"{k}.JPG"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    np.save(folder / "truth_normal.npy", truth)
    centre = np.array([0.0, 0.0, DISTANCE_MM])
    dirs = (pos - centre) / np.linalg.norm(pos - centre, axis=1, keepdims=True) * [1, -1, -1]
    np.savetxt(folder / "lights.txt", dirs, fmt="%.8f")
    rig = {"K": K.tolist(), "dist": [0, 0, 0, 0, 0], "working_distance_mm": DISTANCE_MM,
           "leds": [{"position_mm": p.tolist(), "gain": float(g), "axis": a.tolist(), "mu": 1.0}
                    for p, a, g in zip(pos, axes, gains, strict=True)]}
    (folder / "rig.json").write_text(json.dumps(rig, indent=1))


def error_deg(folder: Path, out: str) -> float:
    est = np.load(folder / out / "normal.npy", mmap_mode="r")
    truth = np.load(folder / "truth_normal.npy", mmap_mode="r")
    sub = (slice(None, None, 4), slice(None, None, 4))
    e, t = np.asarray(est[sub], np.float64), np.asarray(truth[sub], np.float64)
    ok = np.any(e != 0, axis=-1)
    return float(np.degrees(np.arccos(np.clip(np.sum(e * t, -1), -1, 1)))[ok].mean())


def disc_mask(folder: Path) -> Path:
    """A centred disc 0.9 x the frame's height across, as the appliance's threshold mask
    leaves around an object: the full-resolution depth is then the masked solve."""
    path = folder / "disc-mask.png"
    if not path.exists():
        h, w = cv2.imread(str(folder / "0.JPG"), cv2.IMREAD_GRAYSCALE).shape
        v, u = np.mgrid[0:h, 0:w]
        disc = (u - w / 2) ** 2 + (v - h / 2) ** 2 < (0.45 * h) ** 2
        cv2.imwrite(str(path), disc.astype(np.uint8) * 255)
    return path


def main() -> int:
    folder, repeats = bench_folder(__doc__, "bench-near-", 2, "rig.json", render)
    files = [str(folder / f"{k}.JPG") for k in range(8)]
    solve = [sys.executable, "-m", "smartflash", "solve", str(folder), "--auto-mask", "none"]
    rows = measure_cases([
        ("decode colour", [sys.executable, "-c", DECODE, str(int(cv2.IMREAD_COLOR)), *files]),
        ("solve ls", [*solve, "--method", "ls", "--out", str(folder / "out-ls")]),
        ("solve near", [*solve, "--method", "near", "--calibration", str(folder / "rig.json"),
                        "--out", str(folder / "out-near")]),
        ("solve near --near-method ls", [*solve, "--method", "near", "--near-method", "ls",
                                         "--calibration", str(folder / "rig.json"),
                                         "--out", str(folder / "out-near-ls")]),
        ("solve near, masked", [*solve, "--method", "near", "--mask", str(disc_mask(folder)),
                                "--calibration", str(folder / "rig.json"),
                                "--out", str(folder / "out-near-masked")]),
    ], repeats)
    masked = json.loads((folder / "out-near-masked" / "result.json").read_text())["timings"]
    print(f"masked near: depth and writes {masked['write_s']:.2f} s of "
          f"{masked['total_s']:.2f} s (the full-resolution depth on a mask is the iterative "
          "solve, integrate.py)")
    near = json.loads((folder / "out-near" / "result.json").read_text())["near"]
    print(f"near: {near['iterations']} iterations, converged {near['converged']}, final rms "
          f"residual {near['final_rms_residual']}, reduced by {near['reduced_by']}, distance "
          f"{near['distance_mm']} mm (truth: plane at {DISTANCE_MM} mm + bumps)")
    ls_t, near_t, plain_t = rows["solve ls"], rows["solve near"], \
        rows["solve near --near-method ls"]
    print(f"near (robust) / ls wall = {near_t[0] / ls_t[0]:.2f}, CPU = "
          f"{near_t[1] / ls_t[1]:.2f}  (target <= 6)")
    print(f"near (ls) / ls wall     = {plain_t[0] / ls_t[0]:.2f}, CPU = "
          f"{plain_t[1] / ls_t[1]:.2f}  (target <= 5)")
    print(f"near peak RSS  = {max(near_t[2], plain_t[2]):.0f} MB, masked "
          f"{rows['solve near, masked'][2]:.0f} MB  (target <= 1000 MB)")
    print(f"mean angular error: ls {error_deg(folder, 'out-ls'):.2f} deg, near (robust) "
          f"{error_deg(folder, 'out-near'):.2f} deg, near (ls) "
          f"{error_deg(folder, 'out-near-ls'):.2f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
