"""A robust Lambertian fit for glossy and shadowed pixels: one-sided trimming, a sign-aware
reweighted polish, an inlier refit, then inliers judged on residuals pooled over neighbours.

Model: I_k = l_k . g + s_k + noise, g = albedo x normal, with the specular part s_k >= 0 (a
highlight only ever adds light; broad lobes raise several samples at once) and cast shadows
reading far below l_k . g. Highlights are one-sided outliers: a symmetric robust loss lets the
fit sit in the middle of the lobe, and the leave-one-out trimming this replaced dropped the
clean samples on the far side of a tilted fit as readily as the highlight. The error model is
the sparse non-negative one of Ikehata, Wipf, Matsushita & Aizawa (CVPR 2012, "Robust
photometric stereo using sparse regression"); the estimator is an M-estimator solved by
iteratively reweighted least squares (Holland & Welsch 1977; Huber 1981, "Robust
Statistics"), started from a trimmed fit so that the one-sided loss cannot fall onto three
samples lying below the others (a plane through three samples fits them exactly):

1. residual e_k = I_k - l_k . g, noise scale sigma = 2 sqrt(read + shot x |g|) + rel_tol x |g|
   (linear units): two standard deviations of the images' own noise, measured from them
   (noise.py; the shot variance at the albedo bounds that of every sample), plus a model
   tolerance (light directions and gains known to a fraction of a degree and a per cent, a
   diffuse reflectance close to Lambertian); abs_tol + rel_tol x |g| where the noise could
   not be measured; a sample scores
   e_k / sigma if above the fit, |e_k| / sigma if it reads under `shadow` x its prediction
   (a cast shadow), 0 otherwise: a sample below the fit but not dark is what the fit's tilt
   does to a clean sample, not an outlier. A sample the fit predicts at or below 0 scores
   like any other above it: a dark one (an attached shadow) was left out before the fit
   (solve.shadow_codes), and a lit one is what a highlight's pull does to the opposite
   light's prediction (scoring it first dropped the clean side of such a pixel);
2. trimming: while a pixel's top score exceeds `final` and it keeps more than `min_inliers`
   samples, drop its worst-scoring sample (the n / 16 worst for many lights) and refit;
3. polish: `polish` reweighted solves with the Cauchy weight 1 / (1 + (e_k / sigma)^2) on
   samples above the fit and 1 below (noise is symmetric, specular light is not), on the
   samples the trimming kept: a broad lobe's tails lose their pull;
4. the kept samples within `final` x sigma of the polished fit (without highlights: all kept
   samples) are the inliers, and g is their ordinary least-squares fit (unbiased, and what
   residual.npy and inliers.npy report);
   with fewer than `min_inliers` of them the pixel keeps its trimmed fit's samples;
5. pooling (every pixel, given the pixels' layout in their band): a highlight lobe and a
   shadow are smooth across the image, noise is not. Each sample's residual about its own
   pixel's fit is averaged over the `pool` x `pool` neighbourhood (box mean over the masked
   pixels, each residual clipped to the pixel's band `final` x sigma so that a failed fit
   next door cannot outvote it), which divides the noise's standard deviation by `pool` but
   not a lobe's tail nor the model error; the inliers are the usable samples whose pooled
   residual is at most `final` x (noise term / pool + model term) and their own at most
   `final` x sigma (with highlights expected), not reading under `shadow` x their prediction,
   g is refitted where they changed, twice. The lobe tails of 1-3 % that a sensor's noise
   hides from one pixel (the crossed ring's depolarised residue, a broad lobe's flanks) are
   found this way. Where the noise is correlated from pixel to pixel (JPEG, demosaicing) the
   box mean is less quiet than that and the band drops a few clean samples, which costs a
   little noise, not a highlight in the fit.

6. lobe (with a lobe exponent, estimated from sample pixels of the image by lobe_exponent
   before the solve): a broad lobe raises 4-5 of 8 samples smoothly, and on a close camera's
   flat patch it does so by a few per cent everywhere, below every band above; no sample is
   an outlier, yet least squares tilts the normal. The pixels whose fit over their inliers
   (cast shadows out) leaves more residual than noise could are refitted with a
   Lambertian-plus-lobe model (lobe.py: dichromatic, Shafer 1985; a Torrance-Sparrow-type
   lobe in photometric stereo, Georghiades 2003, with Blinn's 1977 cosine-power
   distribution) under the pixels' view directions, and keep it where it removes more than
   (`final` x the noise term)^2 of the residual with a non-negative lobe (with the model
   term too where the images show a model error of their own, noise.model_tolerance). Where
   a glossy patch keeps a highlight spike, the trimming has taken it out first.

`highlights` False (crossed polarisers, capture.cross_polarised): a sample above the fit is
neither trimmed nor down-weighted pixel by pixel, so noise peaks are kept; shadows are trimmed
as before and the pooled test still removes the depolarised residue where it is coherent;
the lobe step runs as with highlights (the residue keeps its lobe's shape, a few per cent
of it, and the noise test keeps noise out of it).

Only pixels that fail the consistency test (a sample more than `final` x sigma from the plain
least-squares fit) are refitted pixel by pixel, a matte pixel's pooled residuals are
within the band and its plain fit leaves less residual than a lobe must remove, so it keeps
its least-squares result exactly. Every
step is a few array operations over all flagged pixels of a band at once (per-pixel 3 x 3
normal equations solved in closed form), for any number of lights and for per-pixel light
vectors (the near-light model) alike.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from smartflash.pipeline.photometry.lobe import (
    EXPONENTS,
    Design,
    Pinhole,
    best_exponent,
    lobe_fit,
    strength_spread,
)

MODEL_TOL = 0.005  # a-priori model tolerance, x the albedo (RobustOptions.rel_tol)
LOBE_SPREAD = 30.0  # the most the kept lobe strengths' quartiles may differ (lobe_exponent)


@dataclass(frozen=True)
class RobustOptions:
    """The noise scale sigma (module docstring, linear [0, 1] units): the measured `noise`
    (read, shot) variances, None until measured (noise.py), then abs_tol stands in for the
    noise term; `min_abs` is its floor (one code of a 12-bit raw: a noise-free render still
    has its quantisation), rel_tol the model tolerance; the inlier band `final` x sigma, the
    cast-shadow ratio, the number of reweighted polish solves, the fewest samples a
    refitted pixel keeps (at least 4: with 3 every fit is exact), the pooling box (odd; 1:
    none), whether highlights are expected (module docstring), the specular lobe's exponent
    (step 6; None until estimated from the images, lobe_exponent; 0: no lobe fit) and the
    camera's pinhole intrinsics (fx, fy, cx, cy) at the solve size for the pixels' view
    directions (None: an orthographic view)."""

    abs_tol: float = 0.003
    rel_tol: float = MODEL_TOL
    final: float = 2.0
    shadow: float = 0.5
    polish: int = 3
    min_inliers: int = 4
    pool: int = 5
    highlights: bool = True
    noise: tuple[float, float] | None = None
    min_abs: float = 1.0 / 4095
    lobe: float | None = None
    view: Pinhole | None = None

    def __post_init__(self) -> None:
        if not (self.abs_tol > 0 and self.rel_tol >= 0 and self.final > 0
                and self.min_abs > 0):
            raise ValueError("robust tolerances must be positive")
        if self.noise is not None and not (self.noise[0] >= 0 and self.noise[1] >= 0):
            raise ValueError(f"noise variances must be >= 0, got {self.noise}")
        if not 0.0 <= self.shadow < 1.0:
            raise ValueError(f"shadow ratio must be within [0, 1), got {self.shadow}")
        if self.polish < 0 or self.min_inliers < 4:
            raise ValueError("need polish >= 0 and at least 4 inliers")
        if self.pool < 1 or self.pool % 2 == 0:
            raise ValueError(f"pool must be an odd size >= 1, got {self.pool}")
        if self.lobe is not None and self.lobe < 0:
            raise ValueError(f"lobe exponent must be >= 0, got {self.lobe}")


DEFAULT_ROBUST = RobustOptions()
POOLED_PASSES = 2


PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def solve3(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched symmetric 3 x 3 solve by the adjugate; a = (6, M) [xx, yy, zz, xy, xz, yz],
    b = (3, M). Returns g (3, M) and a mask of well-conditioned pixels."""
    xx, yy, zz, xy, xz, yz = a
    c0 = yy * zz - yz * yz
    c1 = xz * yz - xy * zz
    c2 = xy * yz - xz * yy
    det = xx * c0 + xy * c1 + xz * c2
    scale = (xx + yy + zz) ** 3
    ok = np.abs(det) > 1e-6 * np.maximum(scale, 1e-30)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    c3 = xx * zz - xz * xz
    c4 = xy * xz - xx * yz
    c5 = xx * yy - xy * xy
    g = np.stack([c0 * b[0] + c1 * b[1] + c2 * b[2],
                  c1 * b[0] + c3 * b[1] + c4 * b[2],
                  c2 * b[0] + c4 * b[1] + c5 * b[2]]) * inv
    return g, ok


class DistantDesign:
    """Every pixel sees the same unit lights L (N, 3)."""

    def __init__(self, lights: np.ndarray) -> None:
        self.lights = np.asarray(lights, np.float32)
        self.outer = np.stack([self.lights[:, i] * self.lights[:, j] for i, j in PAIRS])

    def predict(self, g: np.ndarray, which: np.ndarray | slice) -> np.ndarray:
        return np.matmul(self.lights, g)

    def directions(self, which: np.ndarray | slice) -> tuple[np.ndarray, np.ndarray]:
        scale = np.linalg.norm(self.lights, axis=1, keepdims=True)
        return (self.lights / scale)[:, :, None], scale

    def fit(self, intensities: np.ndarray, weights: np.ndarray, which: np.ndarray | slice
            ) -> np.ndarray:
        a = np.matmul(self.outer, weights)
        b = np.matmul(self.lights.T, weights * intensities)
        g, ok = solve3(a, b)
        g *= ok
        return g.astype(np.float32, copy=False)


def scale_terms(g: np.ndarray, options: RobustOptions) -> tuple[np.ndarray, np.ndarray]:
    """The noise and the model-tolerance parts (m,) of sigma of pixels with fits g (3, m)."""
    rho = np.sqrt(np.einsum("ij,ij->j", g, g))
    model = np.float32(options.rel_tol) * rho
    if options.noise is None:
        return np.full_like(rho, np.float32(options.abs_tol)), model
    read, shot = options.noise
    sd = np.sqrt(np.float32(read) + np.float32(shot) * rho)
    sd *= np.float32(2.0)
    np.maximum(sd, np.float32(options.min_abs), out=sd)
    return sd, model


def residual_scale(g: np.ndarray, options: RobustOptions) -> np.ndarray:
    """sigma (m,) of pixels with fits g (3, m)."""
    noise, model = scale_terms(g, options)
    noise += model
    return noise


def inconsistent(intensities: np.ndarray, valid: np.ndarray, g: np.ndarray, design: Design,
                 options: RobustOptions) -> np.ndarray:
    """Pixels (m,) with a used sample more than `final` x sigma from their fit g."""
    e = intensities - design.predict(g, slice(None))
    np.abs(e, out=e)
    e *= valid
    return e.max(axis=0) > np.float32(options.final) * residual_scale(g, options)


def _scores(intensities: np.ndarray, p: np.ndarray, keep: np.ndarray, sigma: np.ndarray,
            shadow: np.float32, highlights: bool = True) -> np.ndarray:
    """Outlier score of each kept sample (step 1 of the module docstring); 0 if not kept,
    and 0 above the fit where no highlights are expected."""
    e = intensities - p
    dark = np.where(intensities < shadow * p, -e, 0.0)
    score = np.where(e > 0, e, dark) if highlights else dark
    score /= sigma
    score *= keep
    return score


def refit(intensities: np.ndarray, valid: np.ndarray, g: np.ndarray, design: Design,
          options: RobustOptions, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The robust fit (module docstring) of the pixels `which`, started from their plain fit
    g (3, m); intensities and valid (N, m) are theirs. Returns g (3, m) and the inliers
    (N, m) bool."""
    n, m = intensities.shape
    shadow, final = np.float32(options.shadow), np.float32(options.final)
    keep = valid.astype(np.float32)
    g = g.copy()
    per_step = max(1, n // 16)
    active = np.arange(m)
    for _ in range(-(-(n - options.min_inliers) // per_step)):
        sub = which[active]
        ka, ga = keep[:, active], g[:, active]
        score = _scores(intensities[:, active], design.predict(ga, sub), ka,
                        residual_scale(ga, options), shadow, options.highlights)
        worst = (np.argmax(score, axis=0)[None] if per_step == 1 else
                 np.argpartition(-score, per_step - 1, axis=0)[:per_step])
        top = np.take_along_axis(score, worst, axis=0)
        drop = (top > final) & (ka.sum(axis=0) - np.arange(1, worst.shape[0] + 1)[:, None]
                                >= options.min_inliers)
        go = drop[0]
        if not go.any():
            break
        cols = np.broadcast_to(active, worst.shape)
        keep[worst[drop], cols[drop]] = 0.0
        active = active[go]
        g[:, active] = design.fit(intensities[:, active], keep[:, active], which[active])
    for _ in range(options.polish if options.highlights else 0):
        e = intensities - design.predict(g, which)
        ratio = e / residual_scale(g, options)
        weights = np.where(e > 0, 1.0 / (1.0 + ratio * ratio), 1.0).astype(np.float32)
        weights *= keep
        g = design.fit(intensities, weights, which)
    p = design.predict(g, which)
    inliers = p > 0
    if options.highlights:  # else every sample the shadow trimming kept
        inliers &= np.abs(intensities - p) <= final * residual_scale(g, options)
    inliers &= keep > 0
    enough = inliers.sum(axis=0) >= options.min_inliers
    inliers[:, ~enough] = keep[:, ~enough] > 0
    return design.fit(intensities, inliers.astype(np.float32), which), inliers


def box_mean(values: np.ndarray, layout: tuple[int, int, np.ndarray | slice], k: int
             ) -> np.ndarray:
    """The k x k box sums / k^2 (zeros outside the band and off the pixels `sel`) of rows
    (N, m) of values at the m pixels of a band `layout` (rows, width, sel): one OpenCV box
    filter over the N planes stacked with k // 2 zero rows between them (so none leaks
    into the next)."""
    rows, width, sel = layout
    n = values.shape[0]
    pad = k // 2
    canvas = np.zeros((n, rows + 2 * pad, width), np.float32)
    inner = canvas[:, pad:pad + rows]
    if isinstance(sel, slice):
        inner[:] = values.reshape(n, rows, width)
    else:
        flat = np.zeros((n, rows * width), np.float32)
        flat[:, sel] = values
        inner[:] = flat.reshape(n, rows, width)
    out = cv2.blur(canvas.reshape(-1, width), (k, k), borderType=cv2.BORDER_CONSTANT)
    out = out.reshape(n, rows + 2 * pad, width)[:, pad:pad + rows].reshape(n, -1)
    return np.ascontiguousarray(out[:, sel])


def pooled_refit(intensities: np.ndarray, usable: np.ndarray, g: np.ndarray,
                 inliers: np.ndarray, design: Design, options: RobustOptions,
                 layout: tuple[int, int, np.ndarray | slice]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 5 (module docstring): the inliers judged on the residuals pooled over each
    pixel's `pool` x `pool` neighbourhood. `layout` (rows, width, sel) places the m pixels in
    their band (sel picks them out of its rows x width pixels); `usable` (N, m) are the
    samples the fit may use, `inliers` those it used for g. Returns g, the inliers and the
    pixels (indices) whose inliers changed. After the first pass only the pixels whose fit
    changed and their neighbours are judged again: nobody else's pooled residuals moved."""
    k = options.pool
    m = intensities.shape[1]
    shadow, final = np.float32(options.shadow), np.float32(options.final)
    weight = np.maximum(box_mean(np.ones((1, m), np.float32), layout, k)[0],
                        np.float32(1e-6))
    g = g.copy()
    inliers = inliers.copy()
    clipped = np.empty_like(intensities)
    ok = np.empty(intensities.shape, bool)
    threshold = np.empty(m, np.float32)
    changed = np.zeros(0, np.intp)
    judge: np.ndarray | slice = slice(None)
    redo: np.ndarray | slice = slice(None)   # the pixels whose fit (so residuals) changed
    for _ in range(POOLED_PASSES):
        sub_i, sub_g = intensities[:, redo], g[:, redo]
        p = design.predict(sub_g, redo if isinstance(redo, np.ndarray) else slice(None))
        e = sub_i - p
        noise, model = scale_terms(sub_g, options)
        band = noise + model
        band *= final
        own = usable[:, redo] & (p > 0) & (sub_i >= shadow * p)
        if options.highlights:
            own &= e <= band  # what the pixel alone sees stays out
        ok[:, redo] = own
        # A neighbour's residual counts up to the band: a failed fit next door must not
        # outvote a pixel's own evidence (nor cancel a highlight's excess).
        np.minimum(e, band, out=e)
        np.maximum(e, -band, out=e)
        clipped[:, redo] = e
        noise *= np.float32(1.0 / k)
        noise += model
        noise *= final
        threshold[redo] = noise
        pooled = box_mean(clipped, layout, k)[:, judge]
        pooled /= weight[judge]
        new = ok[:, judge] & (pooled <= threshold[judge])
        enough = new.sum(axis=0) >= options.min_inliers
        before = inliers[:, judge]
        new[:, ~enough] = before[:, ~enough]
        moved_local = np.flatnonzero(np.any(new != before, axis=0))
        if moved_local.size == 0:
            break
        moved = moved_local if isinstance(judge, slice) else judge[moved_local]
        inliers[:, moved] = new[:, moved_local]
        g[:, moved] = design.fit(intensities[:, moved], inliers[:, moved].astype(np.float32),
                                 moved)
        changed = np.union1d(changed, moved)
        mark = np.zeros((1, m), np.float32)
        mark[0, moved] = 1.0
        judge = np.flatnonzero(box_mean(mark, layout, k)[0] > 0)
        redo = moved
    return g, inliers, changed


def lobe_weights(intensities: np.ndarray, usable: np.ndarray, g: np.ndarray, design: Design,
                 which: np.ndarray | slice, options: RobustOptions) -> np.ndarray:
    """0/1 weights (N, m) of step 6: the `usable` samples (the robust fit's inliers: a
    trimmed highlight spike stays out) that the fit g lights and does not find under
    `shadow` x their prediction (cast shadows)."""
    p = design.predict(g, which)
    return (usable & (p > 0) & (intensities >= np.float32(options.shadow) * p)).astype(
        np.float32)


def _payoff(g: np.ndarray, options: RobustOptions) -> np.ndarray:
    """The residual (m,) a lobe fit must remove to be kept: (`final` x the noise term of
    sigma)^2, and, where the images show a model error of their own (noise.model_tolerance
    raised rel_tol past its a-priori MODEL_TOL: light directions off by a degree, which is
    smooth across the lights too and a lobe would partly absorb), with the model term."""
    band, model = scale_terms(g, options)
    if options.rel_tol > MODEL_TOL:
        band += model
    band *= np.float32(options.final)
    band *= band
    return band


def lobe_refit(intensities: np.ndarray, usable: np.ndarray, g: np.ndarray, rss: np.ndarray,
               design: Design, views: np.ndarray | None, options: RobustOptions
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step 6 (module docstring): the pixels whose robust fit g (3, m) over their `usable`
    samples leaves more residual (rss, m) than a lobe fit must remove refitted with a lobe
    of exponent `options.lobe` (lobe.py), kept where it pays. Returns the indices of the
    pixels kept, their g (3, k), the samples (N, k) they used and their residual sums of
    squares about the lobe model."""
    worth = np.flatnonzero((rss > _payoff(g, options))
                           & (usable.sum(axis=0) >= options.min_inliers))
    sub, start = intensities[:, worth], g[:, worth]
    weights = lobe_weights(sub, usable[:, worth], start, design, worth, options)
    # g is the least-squares fit over the usable samples: refit where the shadow test
    # left some out
    plain = start.copy()
    other = np.flatnonzero(np.any((weights > 0) != usable[:, worth], axis=0))
    if other.size:
        plain[:, other] = design.fit(sub[:, other], weights[:, other], worth[other])
    payoff = _payoff(start, options)
    gl, c, rss_lobe, rss0 = lobe_fit(sub, weights, start, design, worth,
                                     None if views is None else views[:, worth],
                                     float(options.lobe or 0.0), payoff, plain)
    keep = (c > 0) & (rss0 - rss_lobe > payoff)
    return worth[keep], gl[:, keep], weights[:, keep] > 0, rss_lobe[keep]


def lobe_exponent(intensities: np.ndarray, valid: np.ndarray, design: Design,
                  views: Sequence[tuple[Pinhole | None, np.ndarray | None]],
                  options: RobustOptions) -> RobustOptions:
    """`options` with `lobe` set from sample pixels (N, m; valid samples `valid`) spread over
    the image: the exponent whose lobe fits, from the pixels' robust fits (refit) and kept
    where they pay (step 6), leave the least residual (lobe.best_exponent). `views` are the
    cameras the lobe may be seen from, each with the pixels' view directions (3, m; None:
    orthographic): one where the camera is known, lobe.candidate_views where not; `view` is
    set to the one whose lobe leaves the least residual (a close camera's views differ by
    10-20 deg over the frame, and the highlights fall where they say).

    0 (no lobe, `view` unchanged) where the broadest lobe of the grid (m = 6.25, nearly a
    cosine) fits best: the search did not bracket a lobe, and what the broadest one takes
    up is a smooth model error (a demosaiced raw's), not gloss (a broad Beckmann lobe, rms
    slope 0.3, finds its minimum inside the grid). 0 too where the strengths c of the fits
    kept disagree, their quartiles more than LOBE_SPREAD apart, or fewer than
    lobe.MIN_KEPT pixels keep one: gloss is a property of the surface, so a highlight's
    fits agree on c (quartiles 1.0-2.9 apart on one material under Cook-Torrance, Ward
    and GGX lobes, bench_glossy_brdfs.py and the twin; 4-24 on stripes of two materials,
    one a fifth as glossy), while fits to noise or to a model error take whatever strength
    the residual asks for (200-10^8 apart on matte spheres and plates under JPEG, raw and
    near-light model errors, where the lobe cost 0.03-0.06 deg; 10^5 on the twin's glossy
    plate seen as orthographic from 200 mm).
    Unchanged where `lobe` is already set."""
    if options.lobe is not None:
        return options
    if intensities.shape[1] == 0:
        return dataclasses.replace(options, lobe=0.0)
    g = design.fit(intensities, valid.astype(np.float32), slice(None))
    bad = np.flatnonzero(inconsistent(intensities, valid, g, design, options))
    inliers = valid.copy()
    if bad.size:
        g[:, bad], inliers[:, bad] = refit(intensities[:, bad], valid[:, bad], g[:, bad],
                                           design, options, bad)
    weights = lobe_weights(intensities, inliers, g, design, slice(None), options)
    payoff = _payoff(g, options)
    found = dataclasses.replace(options, lobe=0.0)
    least = np.inf
    for camera, directions in views:
        exponent, strengths, score = best_exponent(intensities, weights, g, design,
                                                   directions, payoff)
        if (score < least and exponent > EXPONENTS[0]
                and strength_spread(strengths) <= LOBE_SPREAD):
            found, least = dataclasses.replace(options, lobe=exponent, view=camera), score
    return found


def robust_fit(intensities: np.ndarray, valid: np.ndarray, g: np.ndarray, rss: np.ndarray,
               design: Design, options: RobustOptions,
               layout: tuple[int, int, np.ndarray | slice] | None = None,
               views: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray]:
    """Steps 1-6 for pixels with samples `intensities` and `valid` (N, m) and plain fits g
    (3, m), rss (m,), both updated in place: the pixels the plain fit does not explain are
    refitted (refit), then, given their `layout` in the band, every pixel's inliers are
    judged on pooled residuals (pooled_refit), then, with a lobe exponent in `options`, the
    pixels a lobe explains better are refitted with it (lobe_refit; `views` (3, m) their
    view directions, None: (0, 0, 1)). Returns the inliers (N, m), None where no
    pixel changed, and the indices of the pixels that changed."""
    inliers = None
    changed = np.flatnonzero(inconsistent(intensities, valid, g, design, options))
    if changed.size:
        g[:, changed], sub = refit(intensities[:, changed], valid[:, changed],
                                   g[:, changed], design, options, changed)
        inliers = valid.copy()
        inliers[:, changed] = sub
    if layout is not None and options.pool > 1:
        g_new, pooled, moved = pooled_refit(intensities, valid, g,
                                            valid if inliers is None else inliers, design,
                                            options, layout)
        if moved.size:
            g[:, moved] = g_new[:, moved]
            inliers = pooled
            changed = np.union1d(changed, moved)
    if changed.size:
        e = intensities[:, changed] - design.predict(g[:, changed], changed)
        e *= inliers[:, changed]
        rss[changed] = np.einsum("km,km->m", e, e)
    if options.lobe:
        picked, g_lobe, used, lobe_rss = lobe_refit(intensities,
                                                    valid if inliers is None else inliers,
                                                    g, rss, design, views, options)
        if picked.size:
            g[:, picked] = g_lobe
            inliers = valid.copy() if inliers is None else inliers
            inliers[:, picked] = used
            rss[picked] = lobe_rss
            changed = np.union1d(changed, picked)
    return inliers, changed
