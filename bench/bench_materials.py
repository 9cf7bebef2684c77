"""The shared-material solver against ls, robust and the published robust baselines.

Renders (bench_glossy_brdfs' renderer: Cook-Torrance/Beckmann, Ward and gold, written apart
from the solvers; no noise) small objects under the 8-LED ring at 16, 30 and 45 deg off the
view axis, distant lights, orthographic view, 16-bit linear PNG:
- the project's bare-metal sphere and plate (gold, Beckmann slope 0.15, 45 deg ring);
- glazed (Cook-Torrance) and Ward dielectrics with coloured diffuse parts, sphere and plate;
- a matte sphere (no lobe: materials must stay within 0.1 deg of ls);
- stripes of gold and of a fifth of its lobe;
- the appliance's near geometry (bench_near's LED ring and pinhole camera, a relief at
  300 mm): half gold, half a coloured glaze, solved with --method near (robust and
  materials; the baselines assume distant lights and are not run there);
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


def render_near(folder: Path, size: int, seed: int = 5) -> None:
    """The appliance's near geometry (bench_near's ring: 8 LEDs on a 45 mm ring 45 mm in
    front of the lens, gains +-10 %, cos^1 emission; a relief of bumps at 300 mm, a pinhole
    camera), small: left half gold (Cook-Torrance/Beckmann 0.15, weak diffuse), right half a
    coloured glaze (Beckmann 0.15, F0 0.04), each pixel lit and seen along its own vectors.
    Writes 16-bit linear PNGs, rig.json and the true normals."""
    import json

    from bench_near import DISTANCE_MM, FOCAL_PX_PER_WIDTH, OFFSET_MM
    from bench_near import ring as near_ring
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    width, height = size * 3 // 2, size
    f = FOCAL_PX_PER_WIDTH * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    pos, axes, gains = near_ring()
    bumps = [(rng.uniform(-60, 60), rng.uniform(-40, 40), rng.uniform(6, 15),
              rng.uniform(-4, 4)) for _ in range(20)]
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    mx, my = (u - K[0, 2]) / f, (v - K[1, 2]) / f
    z = np.full(mx.shape, DISTANCE_MM)
    for _ in range(6):
        x, y = z * mx, z * my
        h = hx = hy = 0.0
        for cx, cy, s_, a in bumps:
            e = a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s_ * s_))
            h, hx, hy = h + e, hx - e * (x - cx) / (s_ * s_), hy - e * (y - cy) / (s_ * s_)
        z = DISTANCE_MM - h
    pts = np.stack([z * mx, z * my, z], -1)
    n_cv = -np.stack([hx, hy, np.ones_like(hx)], -1)
    n_cv /= np.linalg.norm(n_cv, axis=-1, keepdims=True)
    view = -pts / np.linalg.norm(pts, axis=-1, keepdims=True)
    metal = u < width / 2
    albedo = np.dstack([0.7 + 0.1 * np.sin(u / 9), 0.45 + 0 * u, 0.3 + 0 * u])
    albedo[metal] *= brdfs.METAL_DIFFUSE
    f0 = np.where(metal[..., None], brdfs.GOLD_F0, 0.04)
    weight = np.where(metal, 1.0, 0.5)[..., None]
    # the metal exposed at bench_glossy_brdfs' METAL_EXPOSURE / 0.8, as there
    exposure = np.where(metal, brdfs.METAL_EXPOSURE / 0.8, 1.0)[..., None]
    level = 0.5 / (gains.mean() / (DISTANCE_MM - OFFSET_MM) ** 2)
    m = 0.15
    for k in range(8):
        d = pos[k] - pts
        r2 = np.sum(d * d, -1)
        lv = d / np.sqrt(r2)[..., None]
        emit = np.clip(-(lv @ axes[k]), 0, None)
        irradiance = emit * gains[k] / r2 * level
        half = lv + view
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        nl = np.clip(np.sum(n_cv * lv, -1), 1e-4, None)
        nv = np.clip(np.sum(n_cv * view, -1), 1e-4, None)
        nh = np.clip(np.sum(n_cv * half, -1), 1e-6, 1)
        vh = np.clip(np.sum(view * half, -1), 1e-6, 1)
        tan2 = (1 - nh ** 2) / nh ** 2
        beck = np.exp(-tan2 / m ** 2) / (np.pi * m ** 2 * nh ** 4)
        geom = np.minimum(1, np.minimum(2 * nh * nv / vh, 2 * nh * nl / vh))
        fres = f0 + (1 - f0) * ((1 - vh) ** 5)[..., None]
        spec = (beck * geom / (4 * nv * nl))[..., None] * fres * weight
        lit = (np.sum(n_cv * lv, -1) > 0)[..., None]
        radiance = (albedo + np.pi * spec) * (nl * irradiance)[..., None] * lit * exposure
        rgb = np.round(np.clip(radiance, 0, 1) * 65535).astype(np.uint16)
        cv2.imwrite(str(folder / f"{k}.png"), rgb[..., ::-1])
    np.save(folder / "gt_normal.npy", (n_cv * [1, -1, -1]).astype(np.float32))
    centre = np.array([0.0, 0.0, DISTANCE_MM])
    dirs = (pos - centre) / np.linalg.norm(pos - centre, axis=1, keepdims=True) * [1, -1, -1]
    np.savetxt(folder / "lights.txt", dirs, fmt="%.8f")
    rig = {"K": K.tolist(), "dist": [0, 0, 0, 0, 0], "working_distance_mm": DISTANCE_MM,
           "leds": [{"position_mm": p.tolist(), "gain": float(g), "axis": a.tolist(), "mu": 1.0}
                    for p, a, g in zip(pos, axes, gains, strict=True)]}
    (folder / "rig.json").write_text(json.dumps(rig, indent=1))


def near_row(root: Path, size: int) -> None:
    """ls (distant, from the scene centre), near robust and near materials on render_near."""
    folder = root / "near-gold-glaze"
    render_near(folder, size)
    gt = np.load(folder / "gt_normal.npy")
    row = {"ls": error(np.load(solve_folder(folder, folder / "out-ls").files["normal"]), gt)}
    for name in ("robust", "materials"):
        t0 = time.process_time()
        result = solve_folder(folder, folder / f"out-near-{name}", method="near",
                              calibration=folder / "rig.json", near_method=name)
        seconds = time.process_time() - t0
        row[name] = error(np.load(result.files["normal"]), gt)
    print(f"{'near-gold-glaze':18s} {row['ls']:9.2f} {row['robust']:9.2f} "
          f"{row['materials']:9.2f} " + " ".join(f"{'-':>9s}" for _ in range(4))
          + f"  {seconds:6.1f}  (near: robust and materials are --method near)", flush=True)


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


def sanity(size: int = 48, count: int = 40, seed: int = 1) -> None:
    """The baselines on the papers' synthetic setting (Wu et al. 2010 sec. 5.1, Ikehata et
    al. 2012 sec. 5.1: a Lambertian sphere, `count` lights in the upper hemisphere, a share
    of the samples replaced by large sparse errors, uniform in [0, 1]): where the papers
    report near-exact normals for RPCA, SBL and L1 up to about 30 % corruption, and ls
    degrading. Their exact figures are for their own objects (the Bunny, Caesar) and cannot
    be checked here; this checks the behaviour they report. Attached shadows are left out of
    the scene: as missing entries they bias this RPCA's completion (the whole sphere under
    lights 60 deg off the axis: 0.8 deg with no corruption, 2.2 deg at 10 %), which the
    glossy rows below show too."""
    rng = np.random.default_rng(seed)
    normal, inside, _ = brdfs.surface("sphere", size)
    n = normal[inside].T
    n = n[:, n[2] > 0.8]  # the cap no light leaves in attached shadow (see below)
    lights = rng.normal(size=(count, 3))
    lights[:, 2] = np.abs(lights[:, 2]) + 2.0
    lights /= np.linalg.norm(lights, axis=1, keepdims=True)
    clean = np.clip(lights @ n, 0, None) * 0.8
    for share in (0.1, 0.3):
        corrupt = rng.random(clean.shape) < share
        data = np.where(corrupt, rng.random(clean.shape), clean)
        usable = clean > 0  # attached shadows known, as the papers' shadow masks
        row = {}
        for name, fit in (("ls", None), ("rpca", baselines.rpca), ("sbl", baselines.sbl),
                          ("l1", baselines.l1)):
            if fit is None:
                g = baselines._unit(baselines.weighted_ls(data, usable.astype(float), lights))
            else:
                g = fit(data, usable, lights)
            row[name] = float(np.degrees(np.arccos(np.clip(np.sum(g * n, 0), -1, 1))).mean())
        print(f"sanity: Lambertian sphere, {count} lights, {share:.0%} sparse corruption: "
              + ", ".join(f"{k} {v:.3f}" for k, v in row.items()) + " deg", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--only", default="")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-materials-"))
    if not args.only:
        sanity()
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
    if not args.only or args.only in "near-gold-glaze":
        near_row(root, args.size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
