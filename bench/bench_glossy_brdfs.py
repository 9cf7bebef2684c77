"""Robust against ls on glossy renders made without the twin: other lobes than its GGX.

The twin (sim/brdf.py) draws GGX lobes, and the robust fit's lobe step models a lobe too; a
fit tuned on one family of lobes could fail on another. This bench renders its own sphere and
bumpy plate, 256 x 256, 16-bit linear PNG with lights.txt, mask.png and the true normals,
under 8 distant lights on a ring (45, 30 and 15 deg off the view axis), with other
reflectance models of the literature:
- Cook-Torrance (Cook & Torrance 1982): Beckmann distribution of slope m, the V-groove
  shadowing G = min(1, 2 (n.h)(n.v) / (v.h), 2 (n.h)(n.l) / (v.h)), Schlick's Fresnel with
  F0 = 0.04, specular weight 0.5;
- Ward's isotropic model (Ward 1992, "Measuring and modeling anisotropic reflection"),
  roughness 0.2, specular weight 0.3;
- a metal, as a coin is: Cook-Torrance with a tinted Fresnel F0 = (1.00, 0.71, 0.29), gold's
  (linear RGB, Hoffman's tables in Real-Time Rendering, 4th ed., 9.5), slopes 0.15 and 0.3,
  and a weak diffuse part (a twentieth of the dielectrics' albedo: patina); exposed at a
  quarter, so the peaks clip as a real exposure for the object would let them;
dielectrics' diffuse albedo coloured and varying, no noise, no cast shadows. Each object is
rendered with one specular weight ("uniform") and with stripes of two materials ("stripes":
the weight and a fifth of it), as a glazed pot with a matte band or a varnished picture is
(the metal: stripes of it and of a fifth of its specular weight). Prints the mean normal
error of `ls` and `robust` over the object, robust / ls, and the error of `materials`
(shared lobes, pipeline/photometry/materials.py). Usage:
    python bench/bench_glossy_brdfs.py [--size 256] [--materials 1 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from smartflash.pipeline.photometry.api import solve_folder

MODELS = (("cook-torrance", 0.15, 0.5), ("cook-torrance", 0.3, 0.5), ("ward", 0.2, 0.3),
          ("metal", 0.15, 1.0), ("metal", 0.3, 1.0))
GOLD_F0 = np.array([1.0, 0.71, 0.29])  # RGB
METAL_DIFFUSE = 0.05  # of the dielectrics' albedo
METAL_EXPOSURE = 0.25  # the irradiance scale (the dielectrics' is 0.8): the peaks still clip
OFF_AXIS_DEG = (45, 30, 15)


def surface(shape: str, size: int) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """Unit normals (H, W, 3; photometric frame, y up), the object's pixels and the image
    coordinates x, y in [-1, 1] (y up)."""
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    x = (u - size / 2 + 0.5) / (0.45 * size)
    y = -(v - size / 2 + 0.5) / (0.45 * size)
    if shape == "sphere":
        r2 = x * x + y * y
        inside = r2 < 0.98
        normal = np.dstack([x, y, np.sqrt(np.clip(1 - r2, 0, None))])
    else:  # a plate with z = 0.2 sin 3x cos 2y bumps
        inside = (np.abs(x) < 1) & (np.abs(y) < 1)
        zx, zy = 0.6 * np.cos(3 * x) * np.cos(2 * y), -0.4 * np.sin(3 * x) * np.sin(2 * y)
        normal = np.dstack([-zx, -zy, np.ones_like(x)])
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    normal[~inside] = 0
    return normal, inside, (x, y)


def specular(model: str, rough: float, n: np.ndarray, light: np.ndarray) -> np.ndarray:
    """The specular BRDF value of `model` at normals n for one light (view along +z): (H, W),
    or (H, W, 3) RGB for the metal's tinted Fresnel."""
    view = np.array([0.0, 0.0, 1.0])
    half = (light + view) / np.linalg.norm(light + view)
    nl = np.clip(n @ light, 1e-4, None)
    nv = np.clip(n @ view, 1e-4, None)
    nh = np.clip(n @ half, 1e-6, 1.0)
    tan2 = (1 - nh ** 2) / nh ** 2
    if model == "ward":
        return np.exp(-tan2 / rough ** 2) / (4 * np.pi * rough ** 2 * np.sqrt(nl * nv))
    vh = float(view @ half)
    beckmann = np.exp(-tan2 / rough ** 2) / (np.pi * rough ** 2 * nh ** 4)
    shadowing = np.minimum(1, np.minimum(2 * nh * nv / vh, 2 * nh * nl / vh))
    if model == "metal":
        fresnel = GOLD_F0 + (1 - GOLD_F0) * (1 - vh) ** 5
        return (beckmann * shadowing / (4 * nv * nl))[..., None] * fresnel
    fresnel = 0.04 + 0.96 * (1 - vh) ** 5
    return fresnel * beckmann * shadowing / (4 * nv * nl)


def render(folder: Path, shape: str, model: str, rough: float, weight: float,
           off_axis_deg: float, size: int, materials: int = 1) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    normal, inside, (x, y) = surface(shape, size)
    if materials == 2:  # stripes a fifth as glossy between stripes of the full weight
        weight = np.where(np.sin(2 * np.pi * x) > 0, weight, weight / 5)
    azimuth = np.arange(8) * np.pi / 4 + 0.2
    zen = np.radians(off_axis_deg)
    lights = np.stack([np.sin(zen) * np.cos(azimuth), np.sin(zen) * np.sin(azimuth),
                       np.full(8, np.cos(zen))], axis=1)
    albedo = np.dstack([0.7 + 0.2 * np.sin(5 * x), 0.5 + 0.2 * np.cos(4 * y), 0.4 + 0 * x])
    exposure = 0.8
    if model == "metal":
        albedo, exposure = albedo * METAL_DIFFUSE, METAL_EXPOSURE
    gloss = np.asarray(weight, float)
    gloss = gloss[..., None] if gloss.ndim == 2 else gloss  # per pixel, all channels
    for k, light in enumerate(lights):
        cos_in = np.clip(normal @ light, 0, None)[..., None]
        spec = specular(model, rough, normal, light)
        lobe = np.pi * gloss * (spec if spec.ndim == 3 else spec[..., None])
        radiance = (albedo + lobe) * cos_in * exposure
        radiance[~inside] = 0
        rgb = np.round(np.clip(radiance, 0, 1) * 65535).astype(np.uint16)
        cv2.imwrite(str(folder / f"{k}.png"), rgb[..., ::-1])
    np.savetxt(folder / "lights.txt", lights, fmt="%.6f")
    cv2.imwrite(str(folder / "mask.png"), inside.astype(np.uint8) * 255)
    np.save(folder / "gt_normal.npy", normal.astype(np.float32))


def error(folder: Path, method: str) -> float:
    result = solve_folder(folder, folder / f"out-{method}", method=method)
    gt = np.load(folder / "gt_normal.npy")
    est = np.load(result.files["normal"])
    ok = np.any(gt != 0, axis=2)
    return float(np.degrees(np.arccos(np.clip(np.sum(est * gt, -1), -1, 1)))[ok].mean())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--materials", type=int, nargs="+", choices=(1, 2), default=[1, 2],
                        help="1: one specular weight; 2: stripes of it and of a fifth of it")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-brdfs-"))
    print(f"{'scene':7s} {'model':14s} {'rough':>5s} {'gloss':>7s} {'off-axis':>8s} "
          f"{'ls':>7s} {'robust':>7s} {'ratio':>6s} {'materials':>9s}")
    for materials in args.materials:
        for shape in ("sphere", "plate"):
            for model, rough, weight in MODELS:
                for off_axis in OFF_AXIS_DEG:
                    folder = root / f"{shape}-{model}-{rough}-{off_axis}-{materials}"
                    render(folder, shape, model, rough, weight, off_axis, args.size,
                           materials)
                    ls, robust = error(folder, "ls"), error(folder, "robust")
                    shared = error(folder, "materials")
                    print(f"{shape:7s} {model:14s} {rough:5.2f} "
                          f"{'uniform' if materials == 1 else 'stripes':>7s} {off_axis:6d} deg "
                          f"{ls:7.2f} {robust:7.2f} {robust / ls:6.2f} {shared:9.2f}",
                          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
