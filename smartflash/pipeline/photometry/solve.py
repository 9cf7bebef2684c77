"""Per-pixel photometric-stereo solvers over a Stack, tile by tile.

`ls` is Woodham's least squares (Woodham 1980, "Photometric method for determining surface
orientation from multiple images"): per pixel g = albedo x normal minimises |I - L g| over the
samples not flagged saturated or too dark, and not below `shadow_fraction` of the pixel's
brightest sample: an attached shadow reads ~0 + noise where the linear model predicts n.l < 0,
and keeping it bends the normal away from that light. Pixels are grouped by their set of
valid samples (a bit pattern), and each group is solved with one precomputed pseudo-inverse,
so the whole solve is a few matrix products per tile.

`robust` starts from that fit and refits the pixels it does not explain within the noise
(a highlight, a cast shadow) with the sign-aware reweighted fit of robust.py, its noise
measured from the images (noise.py), and the pixels a broad highlight lobe raises with a
Lambertian-plus-lobe fit (lobe.py), the lobe's exponent estimated from the images.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from smartflash.core.errors import Cancelled
from smartflash.pipeline.photometry.load import FULL_SCALE
from smartflash.pipeline.photometry.lobe import (
    SAMPLE_PIXELS,
    band_views,
    candidate_views,
    view_directions,
)
from smartflash.pipeline.photometry.noise import measured, model_tolerance
from smartflash.pipeline.photometry.parallel import run_parallel
from smartflash.pipeline.photometry.robust import (
    DEFAULT_ROBUST,
    DistantDesign,
    RobustOptions,
    inconsistent,
    lobe_exponent,
    refit,
    robust_fit,
)
from smartflash.pipeline.photometry.stack import Stack

METHODS = ("ls", "robust")
MAX_SUBSET_CONDITION = 1e4


@dataclass
class Solution:
    """Per-pixel results: unit normals (photometric frame, zeros where unsolved), albedo,
    RMS residual of the used samples relative to the albedo, and the number of samples used."""

    normal: np.ndarray
    albedo: np.ndarray
    residual: np.ndarray
    inliers: np.ndarray


Allocate = Callable[[str, tuple[int, ...], type], np.ndarray]  # (map name, shape, dtype)


def empty_solution(shape: tuple[int, int], count: int = 8,
                   allocate: Allocate | None = None) -> Solution:
    """Zeroed maps for an image of `shape` (H, W) from `count` images, for
    solve_stack(out=...); the inlier counts are uint16 past 255 images. `allocate(name,
    shape, dtype)` makes each map (default: np.zeros; export.MappedNpy: in its file)."""
    h, w = shape
    counts = np.uint8 if count <= 255 else np.uint16
    layout = {"normal": ((h, w, 3), np.float32), "albedo": ((h, w), np.float32),
              "residual": ((h, w), np.float32), "inliers": ((h, w), counts)}
    return Solution(**{name: np.zeros(*spec) if allocate is None else allocate(name, *spec)
                       for name, spec in layout.items()})


_NORMAL_ITEM = np.dtype((np.void, 12))  # one pixel's three float32 normal components


def store_fit(solution: Solution, r0: int, r1: int, sel: slice | np.ndarray, g: np.ndarray,
              rss: np.ndarray, used: np.ndarray, scale: float = 1.0) -> None:
    """Write the fitted g = albedo * normal (3, M) of rows r0:r1 (pixels `sel`) into the maps:
    unit normal, albedo |g|, residual RMS / albedo, and the number of samples `used`. `scale`
    converts g (and sqrt(rss)) into intensity units, for a fit made in the files' codes."""
    rho = np.sqrt(np.einsum("ij,ij->j", g, g))
    ok = rho > 0
    inv = np.divide(np.float32(1.0), rho, out=np.zeros_like(rho), where=ok)
    used = used * ok
    unit = g * inv
    # cv2.merge interleaves the three rows into (M, 3) at memory speed; a transposed numpy
    # assignment is seven times slower.
    merged = cv2.merge([unit[0][:, None], unit[1][:, None], unit[2][:, None]])
    # Scattered as one 12-byte item per pixel: (M, 3) rows by an index array cost 2.5 times.
    solution.normal[r0:r1].reshape(-1).view(_NORMAL_ITEM)[sel] = \
        merged.reshape(-1).view(_NORMAL_ITEM)
    if scale != 1.0:
        rho *= np.float32(scale)
    solution.albedo[r0:r1].reshape(-1)[sel] = rho
    rms = rss / np.maximum(used, 1)
    np.sqrt(rms, out=rms)
    rms *= inv
    solution.residual[r0:r1].reshape(-1)[sel] = rms
    solution.inliers[r0:r1].reshape(-1)[sel] = used


def apply(matrix: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """matrix (J, K) @ samples (K, M), float32, by BLAS: twice as fast as einsum's loops, and
    solve_stack keeps BLAS to one thread per caller (its tile threads are the parallelism)."""
    return np.matmul(matrix, samples)


def popcount(codes: np.ndarray) -> np.ndarray:
    """Number of set bits of each element of an unsigned integer array."""
    return np.bitwise_count(codes).astype(np.uint8)


class PatternSolver:
    """Least squares for any subset of the lights.

    Pixels with every sample valid share one pseudo-inverse (a BLAS product). The others are
    solved from their weighted normal equations, all at once: b = L^T (w I) by one product,
    then g = (L_S^T L_S)^-1 b with each pixel's 3 x 3 inverse (6 distinct entries) looked up
    by its valid-sample code, so the cost does not grow with the number of patterns (limb
    shadows make hundreds per band). The residual sum of squares comes from the normal
    equations too, |I_S|^2 - g . b, about 20 multiply-adds per pixel instead of the 64 of
    forming the residual vector."""

    LOOKUP_BITS = 16  # up to this many lights the per-code inverses sit in a flat table

    def __init__(self, lights: np.ndarray, min_samples: int = 3) -> None:
        self.lights = np.asarray(lights, dtype=np.float32)
        self.n = self.lights.shape[0]
        self.design = DistantDesign(self.lights)  # for the robust refit
        self.min_samples = max(3, min_samples)
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = {}
        self._lock = threading.Lock()
        self._table: np.ndarray | None = None  # (2^n, 7): inverse Gram entries, solvable
        self._known: np.ndarray | None = None  # which codes the table holds
        if self.n <= self.LOOKUP_BITS:
            self._table = np.zeros((1 << self.n, 7), np.float32)
            self._known = np.zeros(1 << self.n, bool)

    def matrices(self, code: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(3, N) pseudo-inverse using only the samples whose bit is set (zero columns
        elsewhere), the subset's 3 x 3 Gram matrix and its (1, N) 0/1 selector; None when the
        subset has fewer than `min_samples` lights or is degenerate."""
        with self._lock:
            if code in self._cache:
                return self._cache[code]
        idx = [k for k in range(self.n) if code >> k & 1]
        result = None
        if len(idx) >= self.min_samples:
            sub = self.lights[idx].astype(np.float64)
            s = np.linalg.svd(sub, compute_uv=False)
            if s[-1] > s[0] / MAX_SUBSET_CONDITION:
                pinv = np.zeros((3, self.n))
                pinv[:, idx] = np.linalg.pinv(sub)
                use = np.zeros((1, self.n))
                use[0, idx] = 1.0
                result = (pinv.astype(np.float32), (sub.T @ sub).astype(np.float32),
                          use.astype(np.float32))
        with self._lock:
            self._cache[code] = result
        return result

    def _inverse_row(self, code: int) -> np.ndarray:
        """The 6 distinct entries (xx, xy, xz, yy, yz, zz) of code's inverse Gram matrix,
        computed in float64, and 1 where the subset is solvable; zeros where it is not."""
        row = np.zeros(7, np.float32)
        if self.matrices(code) is not None:
            idx = [k for k in range(self.n) if code >> k & 1]
            sub = self.lights[idx].astype(np.float64)
            inv = np.linalg.inv(sub.T @ sub)
            row[:6] = inv[np.triu_indices(3)]
            row[6] = 1.0
        return row

    def _inverses(self, codes: np.ndarray) -> np.ndarray:
        """(7, M) rows of _inverse_row for each pixel's code, by table lookup."""
        if self._table is None:
            uniq, where = np.unique(codes, return_inverse=True)
            rows = np.stack([self._inverse_row(int(c)) for c in uniq])
            return np.ascontiguousarray(rows[where.ravel()].T)
        present = np.flatnonzero(np.bincount(codes.astype(np.intp), minlength=1))
        missing = present[~self._known[present]]
        if missing.size:
            rows = [self._inverse_row(int(c)) for c in missing]
            with self._lock:
                self._table[missing] = rows
                self._known[missing] = True
        return np.ascontiguousarray(self._table[codes].T)

    def _fit(self, mats: tuple[np.ndarray, np.ndarray, np.ndarray],
             intensities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pinv, gram, _ = mats
        g = apply(pinv, intensities)
        total = np.einsum("km,km->m", intensities, intensities)
        total -= np.einsum("jm,jm->m", g, apply(gram, g))
        return g, np.maximum(total, 0.0, out=total)

    def _fit_weighted(self, intensities: np.ndarray, codes: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """g and rss of pixels whose codes leave samples out: the normal equations with 0/1
        weights, each pixel's 3 x 3 system solved by its looked-up inverse."""
        weighted = intensities * _valid_mask(codes, self.n)
        b = apply(self.lights.T, weighted)
        total = np.einsum("km,km->m", weighted, intensities)
        xx, xy, xz, yy, yz, zz, ok = self._inverses(codes)
        g = np.empty_like(b)
        g[0] = xx * b[0] + xy * b[1] + xz * b[2]
        g[1] = xy * b[0] + yy * b[1] + yz * b[2]
        g[2] = xz * b[0] + yz * b[1] + zz * b[2]
        total -= np.einsum("jm,jm->m", g, b)
        total *= ok
        return g, np.maximum(total, 0.0, out=total)

    def solve(self, intensities: np.ndarray, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """g (3, M) and the sum of squared residuals of the used samples (M,) for intensities
        (N, M) and valid-sample codes (M,); both zero where a pixel is unsolvable."""
        m = intensities.shape[1]
        full = (1 << self.n) - 1
        other = np.flatnonzero(codes != full)
        mats = self.matrices(full) if other.size < m else None
        if mats is not None:
            g, rss = self._fit(mats, intensities)
        else:
            g = np.zeros((3, m), np.float32)
            rss = np.zeros(m, np.float32)
        if other.size:
            g[:, other], rss[other] = self._fit_weighted(np.take(intensities, other, axis=1),
                                                         codes[other])
        return g, rss


def _valid_mask(codes: np.ndarray, n: int) -> np.ndarray:
    bits = np.arange(n, dtype=codes.dtype)[:, None]
    return ((codes[None, :] >> bits) & 1).astype(bool)


def pack_codes(keep: np.ndarray, dtype: type[np.unsignedinteger]) -> np.ndarray:
    """(N, M) booleans -> (M,) codes with bit k = row k (one shift-or pass per row: several
    times faster than packbits along the short axis and its transposed copy)."""
    codes = np.zeros(keep.shape[1], dtype)
    for k in range(keep.shape[0]):
        codes |= np.left_shift(keep[k].view(np.uint8), dtype(k), dtype=dtype)
    return codes


def shadow_codes(intensities: np.ndarray, codes: np.ndarray, fraction: float,
                 median: bool = False) -> np.ndarray:
    """Clear the bit of every sample below `fraction` x the pixel's brightest sample, or with
    `median` its median sample: the robust fit's level, which a highlight raising fewer than
    half the samples cannot move (an unsaturated highlight 20 times the diffuse light would
    put every clean sample of its pixel under 5 % of the brightest).

    Works on any numeric type (the solver passes the uint16 codes: a quarter of the memory
    traffic of float32). Only pixels whose darkest sample is below the limit are examined
    sample by sample; on a well-lit subject that is a small part of the image."""
    n = intensities.shape[0]
    level = (np.partition(intensities, n // 2, axis=0)[n // 2] if median
             else intensities.max(axis=0))
    limit = level * np.float32(fraction)
    some = np.flatnonzero(intensities.min(axis=0) < limit)
    if some.size == 0:
        return codes
    sub, sub_limit = intensities[:, some], limit[some]
    dtype = codes.dtype.type
    dark = np.zeros(some.size, codes.dtype)
    for k in range(intensities.shape[0]):
        dark |= np.left_shift(np.less(sub[k], sub_limit).view(np.uint8), dtype(k),
                              dtype=dtype)
    codes = codes.copy()
    codes[some] &= ~dark
    return codes


def fit_samples(lum: np.ndarray, codes: np.ndarray, method: str, solver: PatternSolver,
                robust: RobustOptions, shadow_fraction: float,
                layout: tuple[int, int, np.ndarray | slice] | None = None,
                views: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Fit pixels from their samples `lum` (N, M, linear uint16 codes) and valid-sample
    `codes`: g, rss, the codes used and the factor that turns g into [0, 1] intensity units.
    `ls` fits the codes themselves (the albedo is scaled afterwards; the residual relative to
    the albedo does not depend on the scale); `robust`'s tolerances are in [0, 1] units, and
    with the pixels' `layout` in their band (rows, width, sel) it pools their residuals
    (robust.robust_fit; `views` (3, M) their view directions for the lobe fit)."""
    if shadow_fraction > 0:
        codes = shadow_codes(lum, codes, shadow_fraction, median=method == "robust")
    if method == "robust":
        intensities = lum.astype(np.float32)
        intensities *= np.float32(1.0 / FULL_SCALE)
        g, rss = solver.solve(intensities, codes)
        inliers, changed = robust_fit(intensities, _valid_mask(codes, solver.n), g, rss,
                                      solver.design, robust, layout, views)
        if changed.size:
            codes = codes.copy()
            codes[changed] = pack_codes(inliers[:, changed], codes.dtype.type)
        return g, rss, codes, 1.0
    g, rss = solver.solve(lum.astype(np.float32), codes)
    return g, rss, codes, 1.0 / FULL_SCALE


def fit_many(lum: np.ndarray, method: str, design: DistantDesign, robust: RobustOptions,
             shadow_fraction: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """fit_samples for more images than a flag word holds (stack.py): a sample is usable where
    the loader left it non-zero and not below `shadow_fraction` x the pixel's brightest; one
    weighted 3 x 3 solve per pixel, `robust` refitting as fit_samples does. Returns g, rss and
    the number of samples used, in [0, 1] intensity units."""
    intensities = lum.astype(np.float32)
    intensities *= np.float32(1.0 / FULL_SCALE)
    valid = lum > 0
    if shadow_fraction > 0:
        valid &= intensities >= np.float32(shadow_fraction) * intensities.max(axis=0)
    g = design.fit(intensities, valid.astype(np.float32), slice(None))
    if method == "robust":
        bad = np.flatnonzero(inconsistent(intensities, valid, g, design, robust))
        if bad.size:
            g_bad, inliers = refit(intensities[:, bad], valid[:, bad], g[:, bad], design,
                                   robust, bad)
            g[:, bad] = g_bad
            valid[:, bad] = inliers
    e = intensities - apply(design.lights, g)
    e *= valid
    used = valid.sum(axis=0)
    ok = used >= 3
    g *= ok
    return g, np.einsum("km,km->m", e, e) * ok, used * ok


def fit_band(lum: np.ndarray, codes: np.ndarray | None, method: str, solver: PatternSolver,
             robust: RobustOptions, shadow_fraction: float,
             layout: tuple[int, int, np.ndarray | slice] | None = None,
             views: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """g, rss, samples used and the intensity scale of a band's pixels: fit_samples by valid
    -sample codes, or, where there are none (`codes` None: many images), fit_many (which
    does not pool)."""
    if codes is None:
        return (*fit_many(lum, method, solver.design, robust, shadow_fraction), 1.0)
    g, rss, codes, scale = fit_samples(lum, codes, method, solver, robust, shadow_fraction,
                                       layout, views)
    return g, rss, popcount(codes), scale


def band_codes(stack: Stack, flags: np.ndarray) -> np.ndarray | None:
    """Valid-sample codes of the pixels whose flag words are `flags`; None for a stack with
    more images than a flag word holds (its invalid samples are 0: stack.py)."""
    if stack.sentinel:
        return None
    full = stack.flags.dtype.type((1 << stack.count) - 1)
    return ~flags & full


def solver_for(lights: np.ndarray, method: str, robust: RobustOptions) -> PatternSolver:
    """The pattern solver `method` starts from (`robust` refits some pixels after it)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    return PatternSolver(lights)


def grid_bands(stack: Stack, step: int
               ) -> Iterator[tuple[int, int, np.ndarray, np.ndarray | None]]:
    """For each band with rows on the grid [::step, ::step]: its first grid row, its end
    row, the grid pixels' samples (N, m) and valid-sample codes (band_codes)."""
    n = stack.count
    for index in range(stack.band_count):
        r0, r1 = stack.rows(index)
        first = -(-r0 // step) * step
        if first >= r1:
            continue
        lum = stack.band(index)[:, first - r0:r1 - r0:step, ::step].reshape(n, -1)
        yield first, r1, lum, band_codes(stack, stack.flags[first:r1:step, ::step].ravel())


PlainFit = Callable[[int, int, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def widened(stack: Stack, robust: RobustOptions, fit: PlainFit, shadow_fraction: float,
            step: int = 8) -> RobustOptions:
    """`robust` (its noise measured) with rel_tol raised to the model tolerance
    (noise.model_tolerance) of the grid [::step, ::step] pixels with every sample valid:
    fit(first, r1, which, intensities) gives the plain fits' RMS residual and albedo of the
    pixels `which` (indices into the band's grid pixels, rows first:r1:step)."""
    if robust.noise is None or stack.sentinel:
        return robust
    n = stack.count
    full = stack.flags.dtype.type((1 << n) - 1)
    rms, rho = [], []
    for first, r1, lum, codes in grid_bands(stack, step):
        every = np.flatnonzero(shadow_codes(lum, codes, shadow_fraction) == full)
        if every.size:
            intensities = lum[:, every].astype(np.float32)
            intensities *= np.float32(1.0 / FULL_SCALE)
            r, a = fit(first, r1, every, intensities)
            rms.append(r)
            rho.append(a)
    tolerance = model_tolerance(np.concatenate(rms), np.concatenate(rho), n, robust.noise) \
        if rms else None
    if tolerance is None or tolerance <= robust.rel_tol:
        return robust
    return dataclasses.replace(robust, rel_tol=tolerance)


def measured_for(stack: Stack, lights: np.ndarray, robust: RobustOptions,
                 shadow_fraction: float = 0.05) -> RobustOptions:
    """`robust` with the noise of `stack` (noise.measured) and the model tolerance the
    plain fits under distant `lights` show (widened), and the lobe exponent
    (robust.lobe_exponent) under its camera or, where none is known, under the one of
    lobe.candidate_views the lobe fits best; unchanged where already measured."""
    if robust.noise is not None:
        return robust
    solver = PatternSolver(lights)
    n = stack.count

    def fit(first: int, r1: int, which: np.ndarray, intensities: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        g, rss = solver.solve(intensities, np.full(which.size, (1 << n) - 1, stack.flags.dtype))
        return np.sqrt(np.maximum(rss, 0.0) / n), np.sqrt(np.einsum("ij,ij->j", g, g))

    robust = widened(stack, measured(stack, robust), fit, shadow_fraction)
    rows, cols, intensities, valid = grid_samples(stack, shadow_fraction)
    cameras = [robust.view] if robust.view is not None else candidate_views(stack.shape)
    return lobe_exponent(intensities, valid, solver.design,
                         [(c, view_directions(c, rows, cols)) for c in cameras], robust)


def _grid_pixels(first: int, r1: int, step: int, cols: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the grid pixels of rows first:r1:step, row by row (the order of
    grid_bands' samples)."""
    rows = np.arange(first, r1, step)
    return np.repeat(rows, cols.size), np.tile(cols, rows.size)


def grid_samples(stack: Stack, shadow_fraction: float, pixels: int = SAMPLE_PIXELS
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """About `pixels` pixels on a regular grid over the frame, for the lobe exponent's
    estimate (robust.lobe_exponent): their rows, columns, samples (N, m, [0, 1]) and valid
    samples (the loader's flags and shadow_codes with the median rule, as the robust fit
    has them); none for a stack of more images than a flag word holds."""
    h, w = stack.shape
    n = stack.count
    step = max(1, int(np.ceil(np.sqrt(h * w / pixels))))
    cols = np.arange(0, w, step)
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    if not stack.sentinel:
        for first, r1, lum, codes in grid_bands(stack, step):
            assert codes is not None
            codes = shadow_codes(lum, codes, shadow_fraction, median=True)
            intensities = lum.astype(np.float32)
            intensities *= np.float32(1.0 / FULL_SCALE)
            parts.append((*_grid_pixels(first, r1, step, cols), intensities,
                          _valid_mask(codes, n)))
    if not parts:
        return (np.zeros(0, int), np.zeros(0, int), np.zeros((n, 0), np.float32),
                np.zeros((n, 0), bool))
    rows_, cols_, samples, valid = zip(*parts, strict=True)
    return (np.concatenate(rows_), np.concatenate(cols_), np.concatenate(samples, axis=1),
            np.concatenate(valid, axis=1))


def grid_albedo(stack: Stack, lights: np.ndarray, method: str = "ls",
                robust: RobustOptions = DEFAULT_ROBUST, shadow_fraction: float = 0.05,
                step: int = 4) -> np.ndarray:
    """Albedo of every pixel of the grid [::step, ::step], fitted as solve_stack fits it: what
    albedo.png's white level is taken from, known before the full solve so that albedo.png
    can stream like the other maps (1/16 of the pixels, 1/16 of the solve). Needs no mask, so
    it can run while the mask is being made."""
    solver = solver_for(lights, method, robust)
    if method == "robust":
        robust = measured_for(stack, lights, robust, shadow_fraction)
    h, w = stack.shape
    albedo = np.zeros((-(-h // step), -(-w // step)), np.float32)
    cols = np.arange(0, w, step)
    with threadpool_limits(limits=1, user_api="blas"):
        for first, r1, lum, codes in grid_bands(stack, step):
            views = view_directions(robust.view, *_grid_pixels(first, r1, step, cols)) \
                if robust.lobe else None
            g, _, _, scale = fit_band(np.ascontiguousarray(lum), codes, method, solver,
                                      robust, shadow_fraction, views=views)
            rho = np.sqrt(np.einsum("ij,ij->j", g, g))
            rho *= np.float32(scale)
            g0 = first // step
            albedo[g0:g0 + -(-(r1 - first) // step)] = rho.reshape(-1, albedo.shape[1])
    return albedo


def solve_stack(stack: Stack, lights: np.ndarray, mask: np.ndarray, method: str = "ls",
                robust: RobustOptions = DEFAULT_ROBUST, shadow_fraction: float = 0.05,
                progress: Callable[[float, str], None] | None = None,
                cancel: threading.Event | None = None, workers: int | None = None,
                release: bool = False, out: Solution | None = None,
                on_band: Callable[[int], None] | None = None) -> Solution:
    """Solve every masked pixel of `stack` under distant `lights` (N, 3 unit, photometric),
    band by band on `workers` threads; `release` frees each stack band once solved. `out`
    (from empty_solution) receives the maps; `on_band(index)` is called as each band's rows
    are final (stream.py's RowWatermark.done, so writers can stream them). `robust`'s noise
    is measured from the stack unless it already holds it (noise.py)."""
    solver = solver_for(lights, method, robust)
    if method == "robust":
        robust = measured_for(stack, lights, robust, shadow_fraction)
    solution = out if out is not None else empty_solution(stack.shape, stack.count)
    if solution.albedo.shape != stack.shape:
        raise ValueError(f"out maps are {solution.albedo.shape}, the stack is {stack.shape}")

    def fit(r0: int, r1: int, sel: slice | np.ndarray, lum: np.ndarray,
            codes: np.ndarray) -> None:
        layout = (r1 - r0, stack.shape[1], sel)
        views = band_views(robust.view, r0, r1, stack.shape[1], sel) if robust.lobe else None
        g, rss, used, scale = fit_band(lum, codes, method, solver, robust, shadow_fraction,
                                       layout, views)
        store_fit(solution, r0, r1, sel, g, rss, used, scale)

    each_masked_band(stack, mask, fit, "solved", progress, cancel, release, workers, on_band)
    return solution


def each_masked_band(stack: Stack, mask: np.ndarray,
                     fit: Callable[[int, int, slice | np.ndarray, np.ndarray, np.ndarray], None],
                     label: str, progress: Callable[[float, str], None] | None = None,
                     cancel: threading.Event | None = None, release: bool = False,
                     workers: int | None = None,
                     on_band: Callable[[int], None] | None = None) -> None:
    """Call `fit(r0, r1, sel, lum, codes)` for the masked pixels of every band of `stack`, on
    `workers` threads: `sel` picks them out of rows r0:r1, `lum` (N, M) are their samples and
    `codes` their valid-sample bits (none set by the loader's flags; None for a stack of more
    images than a flag word holds, band_codes). Checks `cancel` before
    each band; after it frees the band if `release`, calls `on_band(index)` and reports
    `progress(fraction, "<label> rows r0-r1")`."""
    n = stack.count
    count = stack.band_count
    lock = threading.Lock()
    done = [0]

    def job(index: int) -> None:
        if cancel is not None and cancel.is_set():
            raise Cancelled("solve cancelled")
        r0, r1 = stack.rows(index)
        inside = mask[r0:r1].ravel()
        sel = slice(None) if inside.all() else np.flatnonzero(inside)
        lum = stack.band(index).reshape(n, -1)
        if not isinstance(sel, slice):
            # take() keeps the samples row-major; lum[:, sel] comes out column-major, and
            # every later reduction over the N samples then ran 40 times slower.
            lum = np.take(lum, sel, axis=1)
        if lum.size:
            fit(r0, r1, sel, lum, band_codes(stack, stack.flags[r0:r1].ravel()[sel]))
        if release:
            stack.release(index)
        if on_band is not None:
            on_band(index)
        with lock:
            done[0] += 1
            if progress is not None:
                progress(done[0] / count, f"{label} rows {r0}-{r1}")

    # BLAS would otherwise wake its own threads for every tile's product, and they spin
    # against the tile threads: on 2 cores the ls solve took 2.7 times as long.
    with threadpool_limits(limits=1, user_api="blas"):
        run_parallel(job, count, workers)
