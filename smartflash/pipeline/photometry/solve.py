"""Per-pixel photometric-stereo solvers over a Stack, tile by tile.

`ls` is Woodham's least squares (Woodham 1980, "Photometric method for determining surface
orientation from multiple images"): per pixel g = albedo x normal minimises |I - L g| over the
samples not flagged saturated or too dark, and not below `shadow_fraction` of the pixel's
brightest sample: an attached shadow reads ~0 + noise where the linear model predicts n.l < 0,
and keeping it bends the normal away from that light. Pixels are grouped by their set of
valid samples (a bit pattern), and each group is solved with one precomputed pseudo-inverse,
so the whole solve is a few matrix products per tile.

`robust` starts from that fit; while a pixel's largest absolute residual exceeds
`abs_tol + rel_tol x albedo` and it has more than `min_inliers` samples, it refits with each
sample left out in turn and drops the one whose removal leaves the smallest residual
(leave-one-out trimming). A specular highlight lies far above the Lambertian prediction and a
cast shadow far below it, so both are dropped; pixels whose fit is already consistent are
never touched again.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from smartflash.pipeline.photometry.errors import SolveCancelled
from smartflash.pipeline.photometry.load import FULL_SCALE
from smartflash.pipeline.photometry.parallel import run_parallel
from smartflash.pipeline.photometry.stack import Stack

METHODS = ("ls", "robust")
MAX_SUBSET_CONDITION = 1e4


@dataclass(frozen=True)
class RobustOptions:
    """Trimming threshold (linear intensity) and the fewest samples a pixel keeps (at least 4:
    with 3 left every fit is exact and an outlier can no longer be told apart)."""

    abs_tol: float = 0.01
    rel_tol: float = 0.05
    min_inliers: int = 4


@dataclass
class Solution:
    """Per-pixel results: unit normals (photometric frame, zeros where unsolved), albedo,
    RMS residual of the used samples relative to the albedo, and the number of samples used."""

    normal: np.ndarray
    albedo: np.ndarray
    residual: np.ndarray
    inliers: np.ndarray


def empty_solution(shape: tuple[int, int]) -> Solution:
    """Zeroed maps for an image of `shape` (H, W), for solve_stack(out=...)."""
    h, w = shape
    return Solution(normal=np.zeros((h, w, 3), np.float32), albedo=np.zeros((h, w), np.float32),
                    residual=np.zeros((h, w), np.float32), inliers=np.zeros((h, w), np.uint8))


def store_fit(solution: Solution, r0: int, r1: int, sel: slice | np.ndarray, g: np.ndarray,
              rss: np.ndarray, codes: np.ndarray) -> None:
    """Write the fitted g = albedo * normal (3, M) of rows r0:r1 (pixels `sel`) into the maps:
    unit normal, albedo |g|, residual RMS / albedo, and the number of samples used."""
    rho = np.sqrt(np.einsum("ij,ij->j", g, g))
    ok = rho > 0
    inv = np.where(ok, 1.0 / np.where(ok, rho, 1.0), 0.0).astype(np.float32)
    used = popcount(codes) * ok
    solution.normal[r0:r1].reshape(-1, 3)[sel] = (g * inv).T
    solution.albedo[r0:r1].reshape(-1)[sel] = rho
    solution.residual[r0:r1].reshape(-1)[sel] = np.sqrt(rss / np.maximum(used, 1)) * inv
    solution.inliers[r0:r1].reshape(-1)[sel] = used


def apply(matrix: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """matrix (J, K) @ samples (K, M) by einsum's own loops: for K <= 64 and huge M this is
    several times faster than a threaded BLAS call, and it does not fight our tile threads."""
    return np.einsum("jk,km->jm", matrix, samples)


DEFAULT_ROBUST = RobustOptions()


def popcount(codes: np.ndarray) -> np.ndarray:
    """Number of set bits of each element of an unsigned integer array."""
    return np.bitwise_count(codes).astype(np.uint8)


class PatternSolver:
    """Least squares for any subset of the lights, one cached pseudo-inverse per subset.

    The residual sum of squares comes from the normal equations, |I_S|^2 - g^T (L_S^T L_S) g,
    about 20 multiply-adds per pixel instead of the 64 of forming the residual vector."""

    def __init__(self, lights: np.ndarray, min_samples: int = 3) -> None:
        self.lights = np.asarray(lights, dtype=np.float32)
        self.n = self.lights.shape[0]
        self.min_samples = max(3, min_samples)
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = {}
        self._lock = threading.Lock()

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

    def _fit(self, mats: tuple[np.ndarray, np.ndarray, np.ndarray], intensities: np.ndarray,
             squares: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pinv, gram, use = mats
        g = apply(pinv, intensities)
        rss = apply(use, squares)[0] - np.einsum("jm,jm->m", g, apply(gram, g))
        return g, np.maximum(rss, 0.0)

    def solve(self, intensities: np.ndarray, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """g (3, M) and the sum of squared residuals of the used samples (M,) for intensities
        (N, M) and valid-sample codes (M,); both zero where a pixel is unsolvable."""
        m = intensities.shape[1]
        squares = intensities * intensities
        g = np.zeros((3, m), np.float32)
        rss = np.zeros(m, np.float32)
        full = (1 << self.n) - 1
        other = np.flatnonzero(codes != full)
        if other.size < m:
            mats = self.matrices(full)
            if mats is not None:
                g, rss = self._fit(mats, intensities, squares)
        if other.size == 0:
            return g, rss
        other_codes = codes[other]
        order = np.argsort(other_codes, kind="stable")
        sorted_codes = other_codes[order]
        starts = np.concatenate(([0], np.flatnonzero(np.diff(sorted_codes)) + 1,
                                 [sorted_codes.size]))
        for s, e in zip(starts[:-1], starts[1:], strict=True):
            idx = other[order[s:e]]
            mats = self.matrices(int(sorted_codes[s]))
            if mats is None:
                g[:, idx] = 0.0
                rss[idx] = 0.0
                continue
            g[:, idx], rss[idx] = self._fit(mats, intensities[:, idx], squares[:, idx])
        return g, rss


def _valid_mask(codes: np.ndarray, n: int) -> np.ndarray:
    bits = np.arange(n, dtype=codes.dtype)[:, None]
    return ((codes[None, :] >> bits) & 1).astype(bool)


def robust_trim(intensities: np.ndarray, codes: np.ndarray, solver: PatternSolver,
                options: RobustOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leave-one-out trimming; returns g (3, M), residual sum of squares and the final codes.

    A pixel is inconsistent while its largest absolute residual exceeds the tolerance; for
    each inconsistent pixel every one of its samples is left out in turn, and the sample whose
    removal leaves the smallest residual is dropped. That test needs a residual after the drop,
    so a pixel keeps at least `min_inliers` (>= 4) samples.
    """
    codes = codes.copy()
    g, rss = solver.solve(intensities, codes)
    lights = solver.lights
    n = solver.n
    keep_at_least = max(4, options.min_inliers)
    active = np.arange(codes.size)
    one = codes.dtype.type(1)
    for _ in range(max(0, n - keep_at_least)):
        ia, ga, ca = intensities[:, active], g[:, active], codes[active]
        resid = np.abs(ia - apply(lights, ga)) * _valid_mask(ca, n)
        limit = options.abs_tol + options.rel_tol * np.sqrt(np.einsum("ij,ij->j", ga, ga))
        bad = (resid.max(axis=0) > limit) & (popcount(ca) > keep_at_least)
        if not bad.any():
            break
        active, ia, ca = active[bad], ia[:, bad], ca[bad]
        best_rss = np.full(active.size, np.inf, np.float32)
        best_g = np.zeros((3, active.size), np.float32)
        best_codes = ca.copy()
        for k in range(n):
            has = (ca >> codes.dtype.type(k)) & one == one
            if not has.any():
                continue
            trial = ca[has] & ~(one << codes.dtype.type(k))
            g_k, rss_k = solver.solve(ia[:, has], trial)
            better = np.zeros(active.size, bool)
            better[has] = rss_k < best_rss[has]
            take = better[has]
            best_rss[better] = rss_k[take]
            best_g[:, better] = g_k[:, take]
            best_codes[better] = trial[take]
        codes[active], g[:, active], rss[active] = best_codes, best_g, best_rss
    return g, rss, codes


def pack_codes(keep: np.ndarray, dtype: type[np.unsignedinteger]) -> np.ndarray:
    """(N, M) booleans -> (M,) codes with bit k = row k (one shift-or pass per row: several
    times faster than packbits along the short axis and its transposed copy)."""
    codes = np.zeros(keep.shape[1], dtype)
    for k in range(keep.shape[0]):
        codes |= np.left_shift(keep[k].view(np.uint8), dtype(k), dtype=dtype)
    return codes


def shadow_codes(intensities: np.ndarray, codes: np.ndarray, fraction: float) -> np.ndarray:
    """Clear the bit of every sample below `fraction` x the pixel's brightest sample."""
    limit = intensities.max(axis=0)
    limit *= np.float32(fraction)
    dtype = codes.dtype.type
    dark = np.zeros_like(codes)
    for k in range(intensities.shape[0]):
        dark |= np.left_shift(np.less(intensities[k], limit).view(np.uint8), dtype(k),
                              dtype=dtype)
    return codes & ~dark


def solve_stack(stack: Stack, lights: np.ndarray, mask: np.ndarray, method: str = "ls",
                robust: RobustOptions = DEFAULT_ROBUST, shadow_fraction: float = 0.05,
                progress: Callable[[float, str], None] | None = None,
                cancel: threading.Event | None = None, workers: int = 2,
                release: bool = False, out: Solution | None = None,
                on_band: Callable[[int], None] | None = None) -> Solution:
    """Solve every masked pixel of `stack` under distant `lights` (N, 3 unit, photometric),
    band by band on `workers` threads; `release` frees each stack band once solved. `out`
    (from empty_solution) receives the maps; `on_band(index)` is called as each band's rows
    are final (stream.py's RowWatermark.done, so writers can stream them)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    n = stack.count
    solver = PatternSolver(lights, robust.min_inliers if method == "robust" else 3)
    solution = out if out is not None else empty_solution(stack.shape)
    if solution.albedo.shape != stack.shape:
        raise ValueError(f"out maps are {solution.albedo.shape}, the stack is {stack.shape}")
    full = stack.flags.dtype.type((1 << n) - 1)
    count = stack.band_count
    lock = threading.Lock()
    done = [0]

    def job(index: int) -> None:
        if cancel is not None and cancel.is_set():
            raise SolveCancelled("solve cancelled")
        r0, r1 = stack.rows(index)
        inside = mask[r0:r1].ravel()
        sel = slice(None) if inside.all() else np.flatnonzero(inside)
        lum = stack.band(index).reshape(n, -1)[:, sel]
        if lum.size:
            intensities = lum.astype(np.float32)
            intensities *= np.float32(1.0 / FULL_SCALE)
            codes = ~stack.flags[r0:r1].ravel()[sel] & full
            if shadow_fraction > 0:
                codes = shadow_codes(intensities, codes, shadow_fraction)
            if method == "robust":
                g, rss, codes = robust_trim(intensities, codes, solver, robust)
            else:
                g, rss = solver.solve(intensities, codes)
            store_fit(solution, r0, r1, sel, g, rss, codes)
        if release:
            stack.release(index)
        if on_band is not None:
            on_band(index)
        with lock:
            done[0] += 1
            if progress is not None:
                progress(done[0] / count, f"solved rows {r0}-{r1}")

    run_parallel(job, count, workers)
    return solution
