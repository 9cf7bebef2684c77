"""The shared-material solver against ls, robust and the published robust baselines.

Renders (bench_glossy_brdfs' renderer: Cook-Torrance/Beckmann, Ward and gold, written apart
from the solvers; no noise) small objects under the 8-LED ring at 16, 30 and 45 deg off the
view axis, distant lights, orthographic view, 16-bit linear PNG:
- the project's bare-metal sphere and plate (gold, Beckmann slope 0.15, 45 deg ring);
- glazed (Cook-Torrance) and Ward dielectrics with coloured diffuse parts, sphere and plate;
- a matte sphere (no lobe: materials must stay within 0.1 deg of ls);
- stripes of gold and of a fifth of its lobe;
- a blob with dimples (the bunny-like object's concavities) made of three materials: a
  coloured glaze with a sharp lobe, a rough Ward dielectric and gold. Idealisations: no cast
  shadows and no interreflection are rendered in the dimples.
Prints the mean angular error (deg) over the object, unsolved pixels counted as 90 deg, of
ls, robust and materials (smartflash solve), of RPCA, SBL and L1 (bench/baselines.py) on the
same luma samples, and of ls on SUV's highlight-free diffuse image (Mallick et al. 2005:
RGB rotated so that one axis is the LEDs' white; the norm of the two others is the diffuse
part times a chroma factor) where the object is a coloured dielectric. Usage:
    python bench/bench_materials.py [--size 128] [--only NAME]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import baselines  # noqa: E402
import bench_glossy_brdfs as brdfs  # noqa: E402

from smartflash.pipeline.photometry.api import solve_folder  # noqa: E402
from smartflash.pipeline.photometry.dataset import read_folder  # noqa: E402
from smartflash.pipeline.photometry.load import FULL_SCALE  # noqa: E402
from smartflash.pipeline.photometry.stack import load_stack  # noqa: E402

SCENES = (  # name, shape, model, roughness, weight, ring deg, stripes
    ("metal-sphere-45", "sphere", "metal", 0.15, 1.0, 45, 1),
    ("metal-plate-45", "plate", "metal", 0.15, 1.0, 45, 1),
    ("metal-stripes-30", "sphere", "metal", 0.15, 1.0, 30, 2),
    ("glaze-sphere-30", "sphere", "cook-torrance", 0.15, 0.5, 30, 1),
    ("glaze-plate-45", "plate", "cook-torrance", 0.3, 0.5, 45, 1),
    ("ward-sphere-16", "sphere", "ward", 0.2, 0.3, 16, 1),
    ("matte-sphere-30", "sphere", "cook-torrance", 0.15, 0.0, 30, 1),
    ("blob-3mat-30", "blob", "", 0.0, 0.0, 30, 3),
    ("blob-3mat-16", "blob", "", 0.0, 0.0, 16, 3),
)
DIELECTRIC = ("cook-torrance", "ward")


def ring(off_axis_deg: float) -> np.ndarray:
    azimuth = np.arange(8) * np.pi / 4 + 0.2
    zen = np.radians(off_axis_deg)
    return np.stack([np.sin(zen) * np.cos(azimuth), np.sin(zen) * np.sin(azimuth),
                     np.full(8, np.cos(zen))], axis=1)


def render_blob(folder: Path, off_axis: float, size: int) -> None:
    """A dome with dimples (height field), three materials in sectors: glaze (CT 0.1),
    rough Ward (0.3), gold (CT 0.15, weak diffuse)."""
    folder.mkdir(parents=True, exist_ok=True)
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    x = (u - size / 2 + 0.5) / (0.45 * size)
    y = -(v - size / 2 + 0.5) / (0.45 * size)
    r2 = x * x + y * y
    inside = r2 < 0.95
    dimples = [(0.35, 0.3, -0.12), (-0.4, 0.1, -0.1), (0.05, -0.45, -0.12), (-0.1, 0.55, 0.08)]
    # z = sqrt(1 - r2) + bumps; normal from the gradient
    zx = -x / np.sqrt(np.clip(1 - r2, 0.05, None))
    zy = -y / np.sqrt(np.clip(1 - r2, 0.05, None))
    for cx, cy, a in dimples:
        g = a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / 0.03)
        zx += g * -2 * (x - cx) / 0.03
        zy += g * -2 * (y - cy) / 0.03
    normal = np.dstack([-zx, -zy, np.ones_like(x)])
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    normal[~inside] = 0
    sector = (np.floor((np.arctan2(y, x) + np.pi) / (2 * np.pi / 3)).astype(int)) % 3
    albedo = np.dstack([0.7 + 0.2 * np.sin(5 * x), 0.5 + 0.2 * np.cos(4 * y), 0.3 + 0 * x])
    albedo[sector == 2] *= brdfs.METAL_DIFFUSE
    lights = ring(off_axis)
    for k, light in enumerate(lights):
        cos_in = np.clip(normal @ light, 0, None)[..., None]
        spec = np.zeros(normal.shape)
        spec[sector == 0] = 0.5 * brdfs.specular("cook-torrance", 0.1, normal, light)[
            sector == 0][:, None]
        spec[sector == 1] = 0.3 * brdfs.specular("ward", 0.3, normal, light)[sector == 1][
            :, None]
        spec[sector == 2] = brdfs.specular("metal", 0.15, normal, light)[sector == 2]
        radiance = (albedo + np.pi * spec) * cos_in * 0.5
        radiance[~inside] = 0
        rgb = np.round(np.clip(radiance, 0, 1) * 65535).astype(np.uint16)
        cv2.imwrite(str(folder / f"{k}.png"), rgb[..., ::-1])
    np.savetxt(folder / "lights.txt", lights, fmt="%.6f")
    cv2.imwrite(str(folder / "mask.png"), inside.astype(np.uint8) * 255)
    np.save(folder / "gt_normal.npy", normal.astype(np.float32))


def render(folder: Path, scene: tuple, size: int) -> None:
    name, shape, model, rough, weight, off_axis, stripes = scene
    if shape == "blob":
        render_blob(folder, off_axis, size)
        return
    brdfs.render(folder, shape, model, rough, weight, off_axis, size, min(stripes, 2))
    np.savetxt(folder / "lights.txt", ring(off_axis), fmt="%.6f")
    if off_axis not in brdfs.OFF_AXIS_DEG:  # the ring angle the bench's renderer lacks
        brdfs.OFF_AXIS_DEG = (*brdfs.OFF_AXIS_DEG, off_axis)


def error(normal: np.ndarray, gt: np.ndarray) -> float:
    """Mean angle (deg) over the object, unsolved (zero) normals counted as 90 deg."""
    ok = np.any(gt != 0, axis=-1)
    e = np.degrees(np.arccos(np.clip(np.sum(normal * gt, -1), -1, 1)))
    e[np.all(normal == 0, axis=-1)] = 90.0
    return float(e[ok].mean())


def samples(folder: Path, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The luma samples (N, P) of the object's pixels as the solvers see them, and the usable
    ones (the loader's flags, and not under 5 % of the pixel's brightest: ls's rule)."""
    stack = load_stack(read_folder(folder).frames)
    lum = np.stack([stack.image(k) for k in range(stack.count)])[:, mask].astype(float)
    lum /= FULL_SCALE
    flags = stack.flags[mask]
    valid = ~((flags[None, :] >> np.arange(stack.count)[:, None]) & 1).astype(bool)
    valid &= lum >= 0.05 * np.where(valid, lum, 0).max(axis=0)
    return lum, valid


def suv_ls(folder: Path, mask: np.ndarray, lights: np.ndarray) -> np.ndarray:
    """ls on SUV's diffuse channels: |RGB - (RGB . s) s| with s the LEDs' white."""
    s = np.ones(3) / np.sqrt(3)
    rows = []
    for k in range(len(lights)):
        rgb = cv2.imread(str(folder / f"{k}.png"), cv2.IMREAD_UNCHANGED)[..., ::-1]
        rgb = rgb[mask].astype(float) / FULL_SCALE
        clipped = (rgb >= 0.98).any(axis=1)
        diffuse = np.linalg.norm(rgb - np.outer(rgb @ s, s), axis=1)
        rows.append(np.where(clipped, np.nan, diffuse))
    d = np.stack(rows)
    usable = np.isfinite(d)
    d = np.nan_to_num(d)
    usable &= d >= 0.05 * d.max(axis=0)
    g = baselines.weighted_ls(d, usable.astype(float), lights)
    return baselines._unit(g) * (usable.sum(axis=0) >= 3)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--only", default="")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-materials-"))
    cols = ("ls", "robust", "materials", "rpca", "sbl", "l1", "suv-ls")
    print(f"{'scene':18s} " + " ".join(f"{c:>9s}" for c in cols) + "  materials_s")
    for scene in SCENES:
        if args.only and args.only not in scene[0]:
            continue
        folder = root / scene[0]
        render(folder, scene, args.size)
        gt = np.load(folder / "gt_normal.npy")
        mask = np.any(gt != 0, axis=2)
        lights = np.loadtxt(folder / "lights.txt")
        row, seconds = {}, 0.0
        for method in ("ls", "robust", "materials"):
            t0 = time.process_time()
            result = solve_folder(folder, folder / f"out-{method}", method=method)
            seconds = time.process_time() - t0
            row[method] = error(np.load(result.files["normal"]), gt)
        lum, usable = samples(folder, mask)
        for name, fit in (("rpca", baselines.rpca), ("sbl", baselines.sbl),
                          ("l1", baselines.l1)):
            est = np.zeros_like(gt)
            est[mask] = fit(lum, usable, lights).T
            row[name] = error(est, gt)
        if scene[2] in DIELECTRIC and scene[4] > 0:
            est = np.zeros_like(gt)
            est[mask] = suv_ls(folder, mask, lights).T
            row["suv-ls"] = error(est, gt)
        print(f"{scene[0]:18s} " + " ".join(f"{row[c]:9.2f}" if c in row else f"{'-':>9s}"
                                            for c in cols) + f"  {seconds:6.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
