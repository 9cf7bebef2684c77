"""The materials fit under near lights (near.py's final full-resolution pass): each pixel
sees each LED along its own vector s_k (direction, inverse square, LED gain and axis
fall-off: near.light_vectors) from the surface point the settled depth gives, and the
camera along its own view direction, so the lobes are functions of each pixel's own half
vectors. The materials are fitted on a grid subsample under those vectors, then every pixel
band by band, starting from the robust near fit (near.near_fit) as the distant solver does.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

from smartflash.pipeline.photometry.load import FULL_SCALE
from smartflash.pipeline.photometry.material_solve import (
    SAMPLE_PIXELS,
    noise_floor,
    samples_from,
    store_pixels,
)
from smartflash.pipeline.photometry.materials import Geometry, Material, fit_materials, fit_pixels
from smartflash.pipeline.photometry.robust import RobustOptions
from smartflash.pipeline.photometry.solve import (
    Solution,
    _grid_pixels,
    each_masked_band,
    empty_solution,
    grid_bands,
    shadow_codes,
)
from smartflash.pipeline.photometry.stack import Stack


def _fit_group(lum: np.ndarray, codes: np.ndarray, points: np.ndarray, leds, d0: float,
               robust: RobustOptions, shadow_fraction: float, layout):
    """Robust near fit and the BandSamples, Geometry of pixels at surface `points` (3, M)."""
    from smartflash.pipeline.photometry.near import light_vectors, near_fit, view_from
    intensities = lum.astype(np.float32)
    intensities *= np.float32(1.0 / FULL_SCALE)
    s = light_vectors(points, leds, d0)
    views = view_from(points)
    trimmed = shadow_codes(lum, codes, shadow_fraction, median=True)
    g, _, used = near_fit(intensities, trimmed, s, "robust", robust, layout, views)
    return samples_from(intensities, codes, g, used), Geometry.build(s, s.shape[2], views)


def near_materials(stack: Stack, camera, leds, depth: np.ndarray, mask: np.ndarray,
                   robust: RobustOptions, d0: float, shadow_fraction: float = 0.05,
                   progress: Callable[[float, str], None] | None = None,
                   cancel: threading.Event | None = None, release: bool = False,
                   most: int = 3) -> tuple[Solution, np.ndarray, list[Material]]:
    """Materials on a grid subsample, then every masked pixel, under the lights from
    `depth` (mm, full size); returns the maps, the material index map and the materials."""
    from smartflash.pipeline.photometry.near import _rays_at
    h, w = stack.shape
    floor = noise_floor(robust)
    step = max(1, int(np.sqrt(max(1, int(mask.sum())) / SAMPLE_PIXELS)))
    cols = np.arange(0, w, step)
    parts = []
    for first, r1, lum, codes in grid_bands(stack, step):
        rows, cc = _grid_pixels(first, r1, step, cols)
        pick = np.flatnonzero(mask[rows, cc])
        if pick.size == 0 or codes is None:
            continue
        points = _rays_at(camera, rows[pick], cc[pick]) * depth[rows[pick], cc[pick]]
        parts.append(_fit_group(np.ascontiguousarray(lum[:, pick]), codes[pick], points, leds,
                                d0, robust, shadow_fraction, None))
    mats = [Material(np.eye(8)[4])]
    if parts:
        cat = np.concatenate
        geo = Geometry(cat([g.l for _, g in parts], axis=2), cat([g.mag for _, g in parts],
                                                                  axis=1),
                       cat([g.h for _, g in parts], axis=2))
        lower = cat([p.lower if p.lower is not None else np.zeros_like(p.intensities)
                     for p, _ in parts], axis=1)
        mats, _ = fit_materials(cat([p.intensities for p, _ in parts], axis=1),
                                cat([p.usable for p, _ in parts], axis=1),
                                lower if lower.any() else None, geo,
                                cat([p.n0 for p, _ in parts], axis=1),
                                cat([p.rho0 for p, _ in parts]), floor, most)
    solution = empty_solution(stack.shape, stack.count)
    index_map = np.full(stack.shape, -1, np.int8)

    def fit(r0: int, r1: int, sel, lum: np.ndarray, codes: np.ndarray) -> None:
        if codes is None:
            raise ValueError("the materials method takes at most 64 images")
        points = camera.rays(r0, r1, w)[:, sel] * depth[r0:r1].ravel()[sel]
        s, geo = _fit_group(lum, codes, points, leds, d0, robust, shadow_fraction,
                            (r1 - r0, w, sel))
        res = fit_pixels(s.intensities, s.usable, s.lower, geo, mats, s.n0, s.rho0, floor,
                         kept=s.kept)
        store_pixels(solution, index_map, r0, r1, sel, res)

    each_masked_band(stack, mask, fit, "near materials", progress, cancel, release)
    return solution, index_map, mats
