"""The `materials` method over a Stack: materials fitted on a subsample, then every pixel.

1. `sample_materials`: about SAMPLE_PIXELS masked pixels on a regular grid are fitted by the
   robust solver (its normals start the materials' fit: robust.py), then the shared lobes are
   fitted on them (materials.fit_materials);
2. `solve_materials`: band by band (solve.each_masked_band, so an 18 MP stack is never held
   as floats), each pixel is fitted robustly, then by materials.fit_pixels under the fitted
   lobes from the robust normal and the lobe-guided starts; the maps go into a Solution as
   the other solvers' do (albedo: the diffuse part d; inliers: the informative samples) and
   the material index into an int8 map (-1 outside or unsolved).

Usable samples: those the loader kept (not clipped, not dark) minus the ones the robust fit
found reading under `shadow` x its prediction (cast shadows); the highlights it trimmed stay,
for the lobe. A sample the loader flagged but read above its dark level is clipped: its luma
is a lower bound on the true one (a colour channel or the luma itself hit the clip).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from smartflash.pipeline.photometry.load import FULL_SCALE
from smartflash.pipeline.photometry.lobe import band_views, view_directions
from smartflash.pipeline.photometry.materials import (
    Geometry,
    Material,
    PixelFit,
    fit_materials,
    fit_pixels,
)
from smartflash.pipeline.photometry.robust import RobustOptions, residual_scale
from smartflash.pipeline.photometry.solve import (
    PatternSolver,
    Solution,
    _grid_pixels,
    _valid_mask,
    each_masked_band,
    empty_solution,
    fit_samples,
    grid_bands,
    store_fit,
)
from smartflash.pipeline.photometry.stack import Stack

SAMPLE_PIXELS = 12_000
CLIP_LEVEL = 0.05  # a flagged sample above this (linear) is clipped, not dark


@dataclass
class BandSamples:
    """One group of pixels ready for materials.fit_pixels."""

    intensities: np.ndarray
    usable: np.ndarray
    lower: np.ndarray | None
    n0: np.ndarray
    rho0: np.ndarray
    kept: np.ndarray  # the robust fit's inliers


def prepare_samples(lum: np.ndarray, codes: np.ndarray, solver: PatternSolver,
                    robust: RobustOptions, shadow_fraction: float,
                    layout: tuple[int, int, np.ndarray | slice] | None,
                    views: np.ndarray | None) -> BandSamples:
    """The robust fit of pixels with samples `lum` (N, M codes) and loader `codes`, and the
    usable samples and clip levels for the materials fit (module docstring)."""
    g, _, used, _ = fit_samples(lum, codes, "robust", solver, robust, shadow_fraction, layout,
                                views)
    intensities = lum.astype(np.float32)
    intensities *= np.float32(1.0 / FULL_SCALE)
    return samples_from(intensities, codes, g, used)


def samples_from(intensities: np.ndarray, codes: np.ndarray, g: np.ndarray,
                 used: np.ndarray) -> BandSamples:
    """BandSamples of pixels with samples `intensities` (N, M, [0, 1]), loader `codes`, and
    their robust fit g (3, M) with the codes of the samples it kept, `used`."""
    n = intensities.shape[0]
    loader_valid = _valid_mask(codes, n)
    rho = np.sqrt(np.einsum("im,im->m", g, g))
    n0 = g / np.maximum(rho, 1e-12)
    flat = np.abs(rho) < 1e-12
    n0[:, flat] = np.array([[0.0], [0.0], [1.0]], np.float32)
    usable = loader_valid
    kept = _valid_mask(used, n) & loader_valid
    clipped = ~loader_valid & (intensities > CLIP_LEVEL)
    lower = np.where(clipped, intensities, 0.0).astype(np.float32) if clipped.any() else None
    return BandSamples(intensities, usable, lower, n0.astype(np.float32), rho, kept)


def noise_floor(robust: RobustOptions) -> float:
    """The level under which a predicted sample carries no information: the robust fit's
    noise scale at a zero albedo (two read-noise sd, at least a 12-bit code)."""
    return float(residual_scale(np.zeros((3, 1), np.float32), robust)[0])


def sample_materials(stack: Stack, lights: np.ndarray, mask: np.ndarray,
                     robust: RobustOptions, shadow_fraction: float = 0.05,
                     pixels: int = SAMPLE_PIXELS, most: int = 3
                     ) -> tuple[list[Material], np.ndarray]:
    """The materials of the masked pixels of a grid of about `pixels` pixels, with the
    pixels' mean colour per material (the stack's mean colour, linear RGB, normalised to
    sum 1), and the grid fit's share of unsolved pixels."""
    h, w = stack.shape
    area = max(1, int(mask.sum()))
    step = max(1, int(np.sqrt(area / pixels)))
    cols = np.arange(0, w, step)
    solver = PatternSolver(lights)
    parts = []
    for first, r1, lum, codes in grid_bands(stack, step):
        rows, cc = _grid_pixels(first, r1, step, cols)
        inside = mask[rows, cc]
        if not inside.any() or codes is None:
            continue
        pick = np.flatnonzero(inside)
        views = view_directions(robust.view, rows[pick], cc[pick]) if robust.view else None
        s = prepare_samples(np.ascontiguousarray(lum[:, pick]), codes[pick], solver, robust,
                            shadow_fraction, None, views)
        parts.append((s, views, rows[pick], cc[pick]))
    if not parts:
        return [Material(np.eye(8)[4])], np.zeros(0)
    cat = np.concatenate
    intensities = cat([p[0].intensities for p in parts], axis=1)
    usable = cat([p[0].usable for p in parts], axis=1)
    lowers = [p[0].lower if p[0].lower is not None else np.zeros_like(p[0].intensities)
              for p in parts]
    lower = cat(lowers, axis=1)
    n0 = cat([p[0].n0 for p in parts], axis=1)
    views = cat([p[1] for p in parts], axis=1) if robust.view else None
    geo = Geometry.build(lights, intensities.shape[1], views)
    rho0 = cat([p[0].rho0 for p in parts])
    mats, fit = fit_materials(intensities, usable, lower if lower.any() else None, geo, n0,
                              rho0, noise_floor(robust), most)
    rows, cc = cat([p[2] for p in parts]), cat([p[3] for p in parts])
    _colours(stack, mats, fit, rows, cc)
    return mats, fit.material


def _colours(stack: Stack, mats: list[Material], fit: PixelFit, rows: np.ndarray,
             cols: np.ndarray) -> None:
    """Each material's mean colour over its pixels (the stack keeps a half-size BGR mean)."""
    h, w = stack.shape
    ch, cw = stack.colour.shape[:2]
    rgb = stack.colour[np.minimum(rows * ch // h, ch - 1),
                       np.minimum(cols * cw // w, cw - 1)][:, ::-1].astype(np.float64)
    for index, mat in enumerate(mats):
        pick = fit.material == index + 1
        if pick.any():
            mean = rgb[pick].mean(axis=0)
            total = mean.sum()
            if total > 0:
                mat.colour = tuple(float(c) for c in mean / total)


def solve_materials(stack: Stack, lights: np.ndarray, mask: np.ndarray,
                    robust: RobustOptions, materials: list[Material],
                    shadow_fraction: float = 0.05,
                    progress: Callable[[float, str], None] | None = None,
                    cancel: threading.Event | None = None, release: bool = False,
                    out: Solution | None = None, material_map: np.ndarray | None = None,
                    on_band: Callable[[int], None] | None = None,
                    workers: int | None = None) -> tuple[Solution, np.ndarray]:
    """Every masked pixel under distant `lights` and the fitted `materials`, band by band
    (module docstring); returns the maps and the material index map (int8, -1: none)."""
    solver = PatternSolver(lights)
    solution = out if out is not None else empty_solution(stack.shape, stack.count)
    index_map = material_map if material_map is not None \
        else np.full(stack.shape, -1, np.int8)
    floor = noise_floor(robust)
    width = stack.shape[1]

    def fit(r0: int, r1: int, sel: slice | np.ndarray, lum: np.ndarray,
            codes: np.ndarray) -> None:
        if codes is None:
            raise ValueError("the materials method takes at most 64 images")
        views = band_views(robust.view, r0, r1, width, sel)
        s = prepare_samples(lum, codes, solver, robust, shadow_fraction,
                            (r1 - r0, width, sel), views)
        geo = Geometry.build(lights, s.intensities.shape[1], views)
        res = fit_pixels(s.intensities, s.usable, s.lower, geo, materials, s.n0, s.rho0, floor,
                         kept=s.kept)
        store_pixels(solution, index_map, r0, r1, sel, res)

    each_masked_band(stack, mask, fit, "materials", progress, cancel, release, workers,
                     on_band)
    return solution, index_map


def store_pixels(solution: Solution, index_map: np.ndarray, r0: int, r1: int,
                 sel: slice | np.ndarray, res: PixelFit) -> None:
    """A band's materials fit into the maps: g = d n (albedo the diffuse part), the residual
    RMS over the informative samples, the informative count, the material index."""
    solved = res.material >= 0
    g = (res.normal * np.maximum(res.d, 1e-6) * solved).astype(np.float32)
    rss = (res.cost * solved).astype(np.float32)
    store_fit(solution, r0, r1, sel, g, rss, res.informative * solved)
    index_map[r0:r1].reshape(-1)[sel] = res.material.astype(np.int8)
