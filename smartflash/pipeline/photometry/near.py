"""Near-light photometric stereo from calibrated LED positions (issue 6).

Image model per pixel and LED k (Queau, Durou, Aujol et al. 2018, "LED-based photometric
stereo: modeling, calibration and numerical solution", JMIV):

    I_k = rho * gain_k * (axis_k . -l_k)^mu_k / r_k^2 * max(0, n . l_k)

with X the surface point (OpenCV camera frame, mm), l_k = (P_k - X) / r_k the unit vector
toward the LED at P_k and r_k = |P_k - X|. Writing s_k = gain_k (axis_k . -l_k)^mu_k
(d0 / r_k)^2 l_k (d0 = working distance, so the numbers stay near 1) makes the model linear in
g = rho n: I_k = s_k . g, a least-squares problem per pixel with its own 3 x 3 normal
equations; samples flagged saturated, too dark or attached-shadowed are left out, and
`robust` refits the pixels the plain fit does not explain with the sign-aware reweighted fit
of robust.py (the distant solver's too), under each pixel's own light vectors, its final pass
with the Lambertian-plus-lobe step (lobe.py) under each pixel's own view direction.

The depth X = z m (m = K^-1 [u, v, 1]) enters only through s_k, which varies slowly with z.
So the depth is found on a reduced copy of the images (about 0.06 MP): with the geometric-mean
depth pinned, alternating "normals under the current depth" and "depth from the normals"
(perspective integration of log z: for a normal n in the camera frame, d log z / du =
-n_x / (f_x n.m), d log z / dv = -n_y / (f_y n.m)) settles in a few passes, starting from a
plane at the working distance. The scale is only weakly observable (a flat plate and a
slightly bent plate at another distance explain the images almost equally) but the settled
solution's photometric residual is smallest at the true distance, so with `fit_scale` a
golden-section search over the pinned distance picks it (on the twin's noise-free plate
300.06-300.09 mm from starts at 270-330 mm; 2 % off would tilt normals by ~0.7 deg at the edge
of the field). Without
`fit_scale` the geometric-mean depth is the given distance. The settled depth, upsampled,
gives the lights for one full-resolution normal solve, and the full-resolution normals are
integrated once more for the final depth map, anchored to the reduced depth.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.flatfield import FlatField
from smartflash.pipeline.photometry.integrate import integrate
from smartflash.pipeline.photometry.load import FULL_SCALE
from smartflash.pipeline.photometry.noise import measured
from smartflash.pipeline.photometry.parallel import run_parallel
from smartflash.pipeline.photometry.robust import (
    DEFAULT_ROBUST,
    PAIRS,
    RobustOptions,
    lobe_exponent,
    robust_fit,
    solve3,
)
from smartflash.pipeline.photometry.solve import (
    Solution,
    _valid_mask,
    each_masked_band,
    empty_solution,
    grid_samples,
    pack_codes,
    popcount,
    shadow_codes,
    store_fit,
    widened,
)
from smartflash.pipeline.photometry.stack import Stack, downsample_stack

COARSE_PIXELS = 60_000
MAX_ITERATIONS = 12
MIN_DENOMINATOR = 0.05


@dataclass(frozen=True)
class LedModel:
    """Calibrated LEDs in image order: positions (N, 3) mm and unit axes (N, 3) in OpenCV's
    camera frame, gains (N,), anisotropy exponents (N,; 0 = isotropic) and, where the beam
    calibration stored one, each LED's flat field over emission directions."""

    positions: np.ndarray
    gains: np.ndarray
    axes: np.ndarray
    mu: np.ndarray
    flat_fields: tuple[FlatField | None, ...] = ()

    @classmethod
    def from_rig(cls, rig, leds: list[int], source: str) -> LedModel:
        """Select the rig's LEDs by index (the images' LED numbers)."""
        if max(leds) >= len(rig.leds):
            raise SolveInputError(f"{source}: has {len(rig.leds)} LEDs but the images use LED "
                                  f"{max(leds)}")
        chosen = [rig.leds[k] for k in leds]
        positions = np.array([led.position_mm for led in chosen], float)
        gains = np.array([led.gain for led in chosen], float)
        if not np.all(gains > 0):
            raise SolveInputError(f"{source}: LED gains must be positive")
        forward = np.array([0.0, 0.0, 1.0])  # unused: an LED without an axis is isotropic
        axes = np.array([led.axis if led.axis is not None else forward for led in chosen],
                        float)
        norms = np.linalg.norm(axes, axis=1, keepdims=True)
        if np.any(norms < 1e-9):
            raise SolveInputError(f"{source}: an LED axis is a zero vector")
        mu = np.array([led.mu if led.mu is not None and led.axis is not None else 0.0
                       for led in chosen], float)
        flat = tuple(None if led.extra.get("flat_field") is None or led.axis is None
                     else FlatField.from_json(led.extra["flat_field"], f"{source}: LED {k}")
                     for k, led in zip(leds, chosen, strict=True))
        return cls(positions, gains, axes / norms, mu, flat if any(flat) else ())


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics at the solve resolution (distortion removed from the rays)."""

    K: np.ndarray
    dist: np.ndarray

    def scaled(self, factor: float) -> Camera:
        """Intrinsics of an image reduced `factor` times (pixel centres kept aligned)."""
        K = np.array(self.K, float)
        K[0, 0] /= factor
        K[1, 1] /= factor
        K[0, 2] = (K[0, 2] + 0.5) / factor - 0.5
        K[1, 2] = (K[1, 2] + 0.5) / factor - 0.5
        return Camera(K, self.dist)

    def rays(self, r0: int, r1: int, width: int) -> np.ndarray:
        """(3, M) rays m = (x, y, 1) (camera frame) of the pixels of rows r0:r1."""
        if not np.any(self.dist):  # x depends on the column only, y on the row only
            rays = np.ones((3, r1 - r0, width), np.float32)
            rays[0] = ((np.arange(width) - self.K[0, 2]) / self.K[0, 0]).astype(np.float32)
            rays[1] = ((np.arange(r0, r1) - self.K[1, 2]) / self.K[1, 1]).astype(
                np.float32)[:, None]
            return rays.reshape(3, -1)
        v, u = np.mgrid[r0:r1, 0:width].astype(np.float64)
        pts = np.stack([u.ravel(), v.ravel()], axis=1)
        xy = cv2.undistortPoints(pts.reshape(-1, 1, 2), self.K, self.dist).reshape(-1, 2)
        return np.vstack([xy.T, np.ones(len(xy))]).astype(np.float32)


@dataclass
class NearResult:
    """Solution maps, the converged coarse depth upsampled to full size (log mm; near_depth
    turns it into the final depth map), the convergence record and the robust options the
    final pass used (their model tolerance and lobe exponent measured)."""

    solution: Solution
    log_depth: np.ndarray
    history: list[dict] = field(default_factory=list)
    scale_factor: int = 1
    distance_mm: float = 0.0
    robust: RobustOptions = DEFAULT_ROBUST
    materials: tuple = ()  # method "materials": the fitted materials (material_near.py)
    material_map: np.ndarray | None = None  # and each pixel's index (-1: none)


def light_vectors(points: np.ndarray, leds: LedModel, d0: float) -> np.ndarray:
    """(N, 3, M) s_k per pixel (photometric frame) for surface points (3, M) in mm (OpenCV
    frame). Worked in the photometric frame from the start: (x, y, z) -> (x, -y, -z) is a
    reflection, so distances and the cosine to the LED axis are unchanged."""
    flip = np.array([1.0, -1.0, -1.0], np.float32)
    pos = (leds.positions * flip).astype(np.float32)
    s = pos[:, :, None] - (points * flip[:, None])[None]  # (N, 3, M): toward the LEDs
    inv_r = np.einsum("kim,kim->km", s, s)
    np.sqrt(inv_r, out=inv_r)
    np.reciprocal(inv_r, out=inv_r)
    # gain (d0 / r)^2 / r: the last 1 / r normalises the direction.
    weight = inv_r * inv_r
    weight *= inv_r
    weight *= (leds.gains.astype(np.float32) * np.float32(d0 * d0))[:, None]
    if np.any(leds.mu):
        axes = (leds.axes * flip).astype(np.float32)
        cos = np.einsum("ki,kim->km", -axes, s)
        cos *= inv_r
        np.clip(cos, 0.0, None, out=cos)
        for k, mu in enumerate(leds.mu):
            if mu == 1.0:
                weight[k] *= cos[k]
            elif mu != 0.0:
                weight[k] *= cos[k] ** np.float32(mu)
    for k, flat in enumerate(leds.flat_fields):
        if flat is not None:
            # s[k] points to the LED, in the photometric frame: back to the camera frame's
            weight[k] *= flat.factor(-s[k] * flip[:, None], leds.axes[k])
    s *= weight[:, None, :]
    return s


def _normal_equations(s: np.ndarray, intensities: np.ndarray, weights: np.ndarray | None):
    """A (6, M) packed, b (3, M) and sum of weighted squares (M,) of the per-pixel system;
    `weights` None means every sample counts."""
    ws = s if weights is None else s * weights[:, None, :]
    wi = intensities if weights is None else intensities * weights
    # einsum sums the products without the (N, M) temporaries: half the time.
    a = np.stack([np.einsum("km,km->m", ws[:, i], s[:, j]) for i, j in PAIRS])
    b = np.stack([np.einsum("km,km->m", ws[:, i], intensities) for i in range(3)])
    sq = np.einsum("km,km->m", wi, intensities)
    return a, b, sq


def _fit(a, b, sq, count, min_samples: int = 3):
    g, ok = solve3(a, b)
    ok &= count >= min_samples
    g *= ok
    rss = np.maximum(sq - np.einsum("im,im->m", g, b), 0.0) * ok
    return g, rss


class NearDesign:
    """Per-pixel light vectors s (N, 3, M) as a robust.py design."""

    def __init__(self, s: np.ndarray) -> None:
        self.s = s

    def predict(self, g: np.ndarray, which: np.ndarray | slice) -> np.ndarray:
        s = self.s[:, :, which]
        return np.einsum("kjm,jm->km", s, g)

    def directions(self, which: np.ndarray | slice) -> tuple[np.ndarray, np.ndarray]:
        s = self.s[:, :, which]
        scale = np.sqrt(np.einsum("kjm,kjm->km", s, s))
        return s / np.maximum(scale, np.float32(1e-12))[:, None], scale

    def fit(self, intensities: np.ndarray, weights: np.ndarray, which: np.ndarray | slice
            ) -> np.ndarray:
        a, b, sq = _normal_equations(self.s[:, :, which], intensities, weights)
        g, _ = _fit(a, b, sq, weights.sum(axis=0))
        return g


def near_fit(intensities: np.ndarray, codes: np.ndarray, s: np.ndarray, method: str,
             robust: RobustOptions, layout: tuple[int, int, np.ndarray | slice] | None = None,
             views: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel least squares under per-pixel lights s (N, 3, M), refitted robustly
    (robust.robust_fit, pooling residuals over the pixels' `layout` if given, `views` (3, M)
    their view directions for the lobe fit) where `method` is "robust"; returns g, rss,
    codes."""
    n = intensities.shape[0]
    full = codes.dtype.type((1 << n) - 1)
    everything = bool(np.all(codes == full))
    valid = _valid_mask(codes, n)
    weights = valid.astype(np.float32)
    a, b, sq = _normal_equations(s, intensities, None if everything else weights)
    g, rss = _fit(a, b, sq, popcount(codes))
    if method != "robust":
        return g, rss, codes
    inliers, changed = robust_fit(intensities, valid, g, rss, NearDesign(s), robust, layout,
                                  views)
    if changed.size:
        codes = codes.copy()
        codes[changed] = pack_codes(inliers[:, changed], codes.dtype.type)
    return g, rss, codes


def perspective_gradients(normal: np.ndarray, mask: np.ndarray, camera: Camera
                          ) -> tuple[np.ndarray, np.ndarray]:
    """d log z / du and d log z / dv from unit normals (photometric frame), zero outside
    `mask` and where the surface is seen edge-on."""
    h, w = mask.shape
    p = np.zeros((h, w), np.float32)
    q = np.zeros((h, w), np.float32)
    fx, fy = float(camera.K[0, 0]), float(camera.K[1, 1])
    rows = max(1, (1 << 16) // max(1, w))

    def band(index: int) -> None:
        r0 = index * rows
        r1 = min(h, r0 + rows)
        m = camera.rays(r0, r1, w)
        n = normal[r0:r1].reshape(-1, 3).T
        ncv = n * np.array([[1.0], [-1.0], [-1.0]], np.float32)
        denom = np.einsum("im,im->m", ncv, m)
        ok = mask[r0:r1].ravel() & (denom < -MIN_DENOMINATOR)
        inv = np.where(ok, 1.0 / np.where(ok, denom, -1.0), 0.0)
        p[r0:r1] = (-ncv[0] * inv / fx).reshape(r1 - r0, w)
        q[r0:r1] = (-ncv[1] * inv / fy).reshape(r1 - r0, w)

    run_parallel(band, -(-h // rows), 2)
    return p, q


def _pass(stack: Stack, camera: Camera, leds: LedModel, depth: np.ndarray, mask: np.ndarray,
          method: str, robust: RobustOptions, d0: float, shadow_fraction: float,
          cancel: threading.Event | None, progress: Callable[[float, str], None] | None,
          release: bool, workers: int | None = None) -> Solution:
    """One normal/albedo solve of every masked pixel under lights from `depth` (mm)."""
    h, w = stack.shape
    solution = empty_solution((h, w))

    def fit(r0: int, r1: int, sel: slice | np.ndarray, lum: np.ndarray,
            codes: np.ndarray) -> None:
        codes = shadow_codes(lum, codes, shadow_fraction, median=method == "robust")
        intensities = lum.astype(np.float32)
        intensities *= np.float32(1.0 / FULL_SCALE)
        points = camera.rays(r0, r1, w)[:, sel] * depth[r0:r1].ravel()[sel]
        s = light_vectors(points, leds, d0)
        g, rss, codes = near_fit(intensities, codes, s, method, robust,
                                 (r1 - r0, w, sel), view_from(points) if robust.lobe else None)
        store_fit(solution, r0, r1, sel, g, rss, popcount(codes))

    each_masked_band(stack, mask, fit, "near solve", progress, cancel, release, workers)
    return solution


@dataclass
class _Samples:
    """A fixed subset of solved pixels for the scale search: intensities, codes, rays, zeta."""

    intensities: np.ndarray
    codes: np.ndarray
    rays: np.ndarray
    zeta: np.ndarray


def _samples(stack: Stack, camera: Camera, solved: np.ndarray, zeta: np.ndarray,
             limit: int = 5_000) -> _Samples:
    h, w = stack.shape
    flat = np.flatnonzero(solved.ravel())
    flat = flat[:: max(1, flat.size // limit)]
    rows, cols = np.divmod(flat, w)
    lum = np.stack([stack.image(k)[rows, cols] for k in range(stack.count)])
    intensities = lum.astype(np.float32) / np.float32(FULL_SCALE)
    n = stack.count
    full = stack.flags.dtype.type((1 << n) - 1)
    codes = ~stack.flags[rows, cols] & full
    codes = shadow_codes(intensities, codes, 0.05)
    return _Samples(intensities, codes, _rays_at(camera, rows, cols), zeta[rows, cols])


def _rays_at(camera: Camera, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    pts = np.stack([cols, rows], axis=1).astype(np.float64)
    if np.any(camera.dist):
        xy = cv2.undistortPoints(pts.reshape(-1, 1, 2), camera.K, camera.dist).reshape(-1, 2)
    else:
        xy = (pts - camera.K[:2, 2]) / np.diag(camera.K)[:2]
    return np.vstack([xy.T, np.ones(len(xy))]).astype(np.float32)


def _photometric_residual(samples: _Samples, leds: LedModel, log_scale: float,
                          d0: float) -> float:
    points = samples.rays * np.exp(samples.zeta + log_scale).astype(np.float32)
    s = light_vectors(points, leds, d0)
    weights = _valid_mask(samples.codes, samples.intensities.shape[0]).astype(np.float32)
    a, b, sq = _normal_equations(s, samples.intensities, weights)
    g, _ = _fit(a, b, sq, popcount(samples.codes))
    # Formed explicitly: |I|^2 - g.b cancels to float32 round-off (~1e-7 on the twin's
    # plate), as large as the residual of a noise-free fit, which made the score a noise
    # floor whose minimum lay anywhere within ~10 mm.
    resid = samples.intensities - np.einsum("kjm,jm->km", s, g)
    resid *= weights
    return float(np.mean(np.einsum("km,km->m", resid, resid)))


def _with_tolerance(stack: Stack, camera: Camera, leds: LedModel, depth: np.ndarray,
                    d0: float, robust: RobustOptions, shadow_fraction: float,
                    step: int = 8) -> RobustOptions:
    """`robust` (its noise measured) with the model tolerance the plain near-light fits of
    the grid [::step, ::step] show under the lights from `depth` (solve.widened)."""
    n = stack.count
    cols = np.arange(0, stack.shape[1], step)

    def fit(first: int, r1: int, which: np.ndarray, intensities: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        rows = np.arange(first, r1, step)
        rr, cc = np.repeat(rows, cols.size)[which], np.tile(cols, rows.size)[which]
        s = light_vectors(_rays_at(camera, rr, cc) * depth[rr, cc], leds, d0)
        a, b, sq = _normal_equations(s, intensities, None)
        g, _ = _fit(a, b, sq, np.full(which.size, n))
        resid = intensities - np.einsum("kjm,jm->km", s, g)  # explicit: no cancellation
        return (np.sqrt(np.einsum("km,km->m", resid, resid) / n),
                np.sqrt(np.einsum("ij,ij->j", g, g)))

    return widened(stack, robust, fit, shadow_fraction, step)


def view_from(points: np.ndarray) -> np.ndarray:
    """Unit directions (3, M, photometric frame) from surface points (3, M, mm, OpenCV
    frame) back to the camera."""
    v = points * np.array([[-1.0], [1.0], [1.0]], np.float32)
    v /= np.maximum(np.sqrt(np.einsum("jm,jm->m", v, v)), np.float32(1e-12))
    return v


def _with_lobe(stack: Stack, camera: Camera, leds: LedModel, depth: np.ndarray, d0: float,
               robust: RobustOptions, shadow_fraction: float) -> RobustOptions:
    """`robust` with the lobe exponent (robust.lobe_exponent) of sample pixels spread over
    the frame (solve.grid_samples) under the lights from `depth` (mm)."""
    rows, cols, intensities, valid = grid_samples(stack, shadow_fraction)
    points = _rays_at(camera, rows, cols) * depth[rows, cols]
    return lobe_exponent(intensities, valid, NearDesign(light_vectors(points, leds, d0)),
                         [(robust.view, view_from(points))], robust)


def _reduce_mask(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = shape
    cropped = mask[: h * (mask.shape[0] // h), : w * (mask.shape[1] // w)]
    return cv2.resize(cropped.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) > 0.99


@dataclass
class _Coarse:
    """The reduced problem the depth is found on."""

    stack: Stack
    camera: Camera
    mask: np.ndarray
    leds: LedModel
    method: str
    robust: RobustOptions
    d0: float
    shadow_fraction: float
    cancel: threading.Event | None


def _settle(c: _Coarse, log_distance: float, zeta: np.ndarray, tol_mm: float, max_passes: int,
            history: list[dict]) -> tuple[np.ndarray, float]:
    """Alternate normals and shape with the geometric-mean depth pinned at exp(log_distance),
    from the shape `zeta` (log depth, mean zero); returns the settled shape and the rms
    photometric residual, appending one record per pass to `history`."""
    depth = np.exp(zeta + log_distance).astype(np.float32)
    rms = float("inf")
    for _ in range(max_passes):
        sol = _pass(c.stack, c.camera, c.leds, depth, c.mask, c.method, c.robust, c.d0,
                    c.shadow_fraction, c.cancel, None, release=False)
        solved = c.mask & (sol.inliers >= 3)
        if not solved.any():
            raise SolveInputError("near: no pixel could be solved")
        p, q = perspective_gradients(sol.normal, solved, c.camera)
        zeta = integrate(p, q, solved)
        new = np.where(solved, np.exp(zeta + log_distance), np.exp(log_distance))
        change = float(np.median(np.abs(new - depth)[solved]))
        depth = new.astype(np.float32)
        samples = _samples(c.stack, c.camera, solved, zeta)
        rms = float(np.sqrt(_photometric_residual(samples, c.leds, log_distance, c.d0)))
        history.append({"iteration": len(history) + 1,
                        "distance_mm": round(float(np.exp(log_distance)), 4),
                        "change_mm": round(change, 5), "rms_residual": round(rms, 8)})
        if change < tol_mm:
            break
    return zeta, rms


def solve_near(stack: Stack, camera: Camera, leds: LedModel, mask: np.ndarray,
               distance_mm: float, method: str = "robust",
               robust: RobustOptions = DEFAULT_ROBUST, shadow_fraction: float = 0.05,
               tol_mm: float = 0.02, max_iterations: int = MAX_ITERATIONS,
               fit_scale: bool = True, search_half_width: float = 0.2,
               search_precision: float = 2e-3,
               progress: Callable[[float, str], None] | None = None,
               cancel: threading.Event | None = None) -> NearResult:
    """Find the depth on a reduced copy, then solve the full-resolution normals under it.

    For a pinned geometric-mean distance the alternation normals <-> shape settles in a few
    passes; with `fit_scale` the distance itself is the one whose settled solution has the
    smallest photometric residual (golden-section search on log distance within
    +-`search_half_width`, each trial warm-started from the previous shape). `method` "ls" or
    "robust" picks the per-pixel fit; "materials" settles the depth robustly and fits the
    full-size pixels under shared lobes (material_near.py)."""
    if not distance_mm > 0:
        raise SolveInputError(f"working distance must be positive, got {distance_mm}")
    h, w = stack.shape
    factor = max(1, int(round(np.sqrt(h * w / COARSE_PIXELS))))
    coarse = downsample_stack(stack, factor) if factor > 1 else stack
    cam_c = camera.scaled(factor) if factor > 1 else camera
    mask_c = _reduce_mask(mask, coarse.shape) if factor > 1 else mask
    if not mask_c.any():
        raise SolveInputError("near: the mask is empty at the reduced size")
    d0 = float(distance_mm)
    final, method = method, "robust" if method == "materials" else method
    if method == "robust":
        robust = measured(stack, robust)  # at full resolution: what the final pass sees
    c = _Coarse(coarse, cam_c, mask_c, leds, method, robust, d0, shadow_fraction, cancel)
    history: list[dict] = []
    zeta = np.zeros(coarse.shape, np.float32)
    shapes: dict[float, tuple[np.ndarray, float]] = {}

    def trial(log_d: float, passes: int) -> float:
        nonlocal zeta
        zeta, rms = _settle(c, log_d, zeta, tol_mm, passes, history)
        shapes[log_d] = (zeta, rms)
        if progress is not None:
            progress(min(0.5, 0.02 * len(history)),
                     f"near pass {len(history)}: distance {np.exp(log_d):.1f} mm")
        return rms

    centre = float(np.log(d0))
    trial(centre, max_iterations)
    if fit_scale:
        ratio = (np.sqrt(5.0) - 1.0) / 2.0
        lo, hi = centre - search_half_width, centre + search_half_width
        x1, x2 = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        f1, f2 = trial(x1, 4), trial(x2, 4)
        while hi - lo > search_precision:
            if f1 < f2:
                hi, x2, f2 = x2, x1, f1
                x1 = hi - ratio * (hi - lo)
                f1 = trial(x1, 4)
            else:
                lo, x1, f1 = x1, x2, f2
                x2 = lo + ratio * (hi - lo)
                f2 = trial(x2, 4)
    best = min(shapes, key=lambda k: shapes[k][1])
    zeta = shapes[best][0]
    depth = np.where(mask_c, np.exp(zeta + best), np.exp(best)).astype(np.float32)
    full_depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_LINEAR) if factor > 1 \
        else depth
    stage = None if progress is None else (lambda f, m: progress(0.5 + 0.45 * f, m))
    if method == "robust":
        robust = _with_tolerance(stack, camera, leds, full_depth, d0, robust, shadow_fraction)
        robust = _with_lobe(stack, camera, leds, full_depth, d0, robust, shadow_fraction)
    if final == "materials":  # shared lobes under these lights (material_near.py)
        from smartflash.pipeline.photometry.material_near import near_materials
        solution, index, mats = near_materials(stack, camera, leds, full_depth, mask, robust,
                                               d0, shadow_fraction, stage, cancel, True)
        np.log(full_depth, out=full_depth)
        return NearResult(solution, full_depth, history, factor, float(np.exp(best)), robust,
                          tuple(mats), index)
    solution = _pass(stack, camera, leds, full_depth, mask, method, robust, d0,
                     shadow_fraction, cancel, stage, release=True)
    np.log(full_depth, out=full_depth)
    return NearResult(solution=solution, log_depth=full_depth, history=history,
                      scale_factor=factor, distance_mm=float(np.exp(best)), robust=robust)


def near_depth(p: np.ndarray, q: np.ndarray, solved: np.ndarray,
               log_depth: np.ndarray) -> np.ndarray:
    """Full-resolution depth (mm, 0 outside `solved`) from the perspective gradients p, q
    (perspective_gradients), started from and anchored (geometric mean) to the upsampled
    coarse `log_depth`; all three are used up."""
    anchor = float(np.mean(log_depth[solved])) if solved.any() else 0.0
    log_depth -= np.float32(anchor)
    zeta = integrate(p, q, solved, initial=log_depth, overwrite=True)
    zeta += np.float32(anchor)
    np.exp(zeta, out=zeta)
    zeta[~solved] = 0.0
    return zeta
