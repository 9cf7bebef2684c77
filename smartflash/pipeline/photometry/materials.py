"""Shared-material reflectance: a few lobes shared by the whole object, per-pixel normals.

With 8 lights a pixel cannot find a highlight's shape on its own: near the view axis every
light's highlight lands on the same pixels and no per-pixel outlier test has enough clean
samples. An object is made of a few materials, though, so the lobe's shape is shared by
thousands of pixels and each pixel has only its normal and two weights to find (Goldman,
Curless, Hertzmann & Seitz 2005/2010, "Shape and spatially-varying BRDFs from photometric
stereo"; the non-parametric lobe of Alldrin, Zickler & Kriegman 2008, "Photometric stereo
with non-parametric and spatially-varying reflectance", reduced to its half-angle axis: under
a ring of distant lights and a far camera the difference angle is the same for every light).

Model per pixel and light k (dichromatic, Shafer 1985):

    I_k = d * max(0, n . s_k) + w * |s_k| * B_m(n . h_k) * [n . s_k > 0]

s_k the light vector (unit for distant lights; near.py's per-pixel vector, with its fall-off,
for near ones), h_k the half vector of the light and the pixel's view direction, d the diffuse
albedo, w the pixel's weight of its material m and B_m the material's lobe, a non-negative
mixture of fixed lobes exp(-tan^2(theta_h) / tau_j) (half-widths 2-40 deg), normalised to
B_m(1) = 1. A positive mixture of exponentials in u = tan^2 covers Beckmann's and Ward's
exponential tails and GGX's and Blinn-Phong's heavier ones (both completely monotone in u); in
1 - cos or in theta^2 it could not follow a Beckmann tail. The microfacet models' radiance
D G F / (4 n.v) carries no n.l factor, so none multiplies the lobe; what the mixture cannot
shape (shadowing, Fresnel over the ring) is the same for all lights of a ring and goes into w.

Given the lobes, a pixel's (n, d, w) is a 4-parameter Levenberg-Marquardt fit over its
usable samples, from several starts (the robust solver's normal, the intensity-weighted mean
of the half vectors, the brightest light's half vector, and the previous round's normal), the
best kept. Each residual is scaled by twice the noise floor plus RELATIVE of its level and the
loss is truncated at TRUNCATE scales (cast shadows, spikes). Clipped samples are lower bounds
(a one-sided penalty where the model predicts less than the clip).
Given the normals, each lobe's mixture is a non-negative least-squares fit over its pixels.
`fit_materials` alternates the two on a subsample of pixels; `fit_pixels` then solves every
pixel under the fitted materials, each pixel taking the material that explains it best.

The robust fit stays where it is the better evidence (fit_pixels): where Lambert's law over
the usable samples leaves less than GATE squared scales, where the robust fit keeps KEEP or
more inliers and explains them within GATE x (inliers - 3)^2, or where the lobe does not cut
the Lambertian cost to SWITCH of it; and a diffuse-dominated pixel that robust fitted on LOCAL
inliers may not have its normal turned by more than LOCAL_DEG (a broad lobe trades with the
diffuse term there: a glaze's rough plate went from 0.31 to 0.53 deg without it).

A sample is informative where it is usable, unclipped, explained within TRUNCATE scales and
predicted above the noise floor; a pixel with fewer than MIN_INFORMATIVE (a bare metal's
pixel whose half vectors all miss its lobe) is unsolved, never guessed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import nnls

TAUS = tuple(float(t) for t in np.geomspace(1e-3, 0.7, 8))  # tan^2: 2 - 40 deg lobes
MIN_COS = 0.05
MIN_INFORMATIVE = 3
ITERATIONS = 10
EPS = 1e-12
W_CAP = 100.0  # the most a lobe's peak may exceed the pixel's brightest sample
MIN_LOBE_SAMPLES = 5  # a 4-parameter fit needs more samples than 4 to be tested
TRUNCATE = 3.0  # residuals beyond this many scales are outliers (cast shadows, spikes)
RELATIVE = 0.03  # of a sample's level: its residual scale's model part
LOCAL = 5  # robust inliers of a diffuse-dominated pixel whose normal a lobe may not turn far
KEEP = 4  # robust inliers of a pixel whose robust fit is kept when it explains them
GATE = 2.0  # Lambertian cost (squared scales) above which a lobe is tried
HELD = 0.25  # of robust's albedo that a diffuse-dominated pixel's lobe fit keeps
LOCAL_DEG = 1.5  # where robust kept LOCAL inliers, the most a lobe may turn its normal
SWITCH = 0.1  # a lobe must leave at most this share of the Lambertian fit's cost


@dataclass
class Material:
    """One shared lobe: mixture weights over TAUS (B(1) = 1), the pixel share and the mean
    linear RGB colour of its pixels (where known)."""

    weights: np.ndarray
    share: float = 1.0
    colour: tuple[float, float, float] | None = None

    def values(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """B(c) and dB/dc for cosines c (any shape)."""
        c = np.clip(c, MIN_COS, 1.0)
        u = (1.0 - c * c) / (c * c)
        du = 2.0 / (c * c * c)  # -du/dc
        b = np.zeros_like(c)
        db = np.zeros_like(c)
        for a, tau in zip(self.weights, TAUS, strict=True):
            if a > 0:
                e = np.exp(-u / np.float32(tau))
                b += np.float32(a) * e
                db += np.float32(a / tau) * e
        db *= du
        return b, db

    def half_width_deg(self) -> float:
        """The half angle where B falls to 1/2 (a one-number summary for result.json)."""
        theta = np.radians(np.linspace(0.0, 60.0, 601)).astype(np.float32)
        b, _ = self.values(np.cos(theta))
        return float(np.degrees(theta[np.argmax(b < 0.5)])) if (b < 0.5).any() else 60.0

    def record(self) -> dict:
        """result.json's entry for this material."""
        return {"lobe": "mixture of exp(-tan^2(theta_h) / tau)",
                "taus": [round(t, 6) for t in TAUS],
                "weights": [round(float(a), 5) for a in self.weights],
                "half_width_deg": round(self.half_width_deg(), 2),
                "share": round(self.share, 4),
                "colour": None if self.colour is None else [round(c, 4) for c in self.colour]}


@dataclass
class Geometry:
    """Unit light directions l, light magnitudes |s_k| and half vectors h: per pixel (N, 3,
    M), (N, M), (N, 3, M), or, for distant lights seen orthographically, shared by all
    pixels (N, 3), (N, 1), (N, 3), where a product with the normals is one matrix product."""

    l: np.ndarray  # noqa: E741 (the literature's name)
    mag: np.ndarray
    h: np.ndarray

    @property
    def shared(self) -> bool:
        return self.l.ndim == 2

    def dot(self, field: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(N, M) products of the directions `field` (self.l or self.h) with v (3, M)."""
        return field @ v if field.ndim == 2 else np.einsum("kim,im->km", field, v)

    def weighted_sum(self, field: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """(3, M): sum over k of weights (N, M) x field_k."""
        return field.T @ weights if field.ndim == 2 else np.einsum("km,kim->im", weights, field)

    def pick(self, field: np.ndarray, k: np.ndarray) -> np.ndarray:
        """(3, M): field_k(m) for each pixel m's light k[m]."""
        return field[k].T if field.ndim == 2 else field[k, :, np.arange(k.size)].T

    @classmethod
    def build(cls, lights: np.ndarray, m: int, views: np.ndarray | None = None) -> Geometry:
        """From distant unit `lights` (N, 3) or per-pixel light vectors (N, 3, M), and view
        directions (3, M) (None: (0, 0, 1), an orthographic camera)."""
        s = np.asarray(lights, np.float32)
        if s.ndim == 2 and views is None:
            mag = np.linalg.norm(s, axis=1, keepdims=True)
            unit = s / np.maximum(mag, EPS)
            h = unit + np.array([0, 0, 1], np.float32)
            h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), EPS)
            return cls(unit.astype(np.float32), mag.astype(np.float32), h.astype(np.float32))
        if s.ndim == 2:
            s = np.broadcast_to(s[:, :, None], (*s.shape, m))
        mag = np.sqrt(np.einsum("kim,kim->km", s, s))
        unit = s / np.maximum(mag, EPS)[:, None, :]
        v = np.array([0, 0, 1], np.float32)[None, :, None] if views is None \
            else np.asarray(views, np.float32)[None]
        h = unit + v
        h = h / np.maximum(np.sqrt(np.einsum("kim,kim->km", h, h)), EPS)[:, None, :]
        return cls(unit.astype(np.float32), mag.astype(np.float32), h.astype(np.float32))

    def take(self, which: np.ndarray) -> Geometry:
        if self.shared:
            return self
        return Geometry(self.l[:, :, which], self.mag[:, which], self.h[:, :, which])


@dataclass
class PixelFit:
    """Per-pixel results: unit normals (3, M; zero where unsolved), diffuse albedo d, lobe
    weight w, weighted residual cost, informative samples, the material index (-1: unsolved)
    and the final sample weights (N, M)."""

    normal: np.ndarray
    d: np.ndarray
    w: np.ndarray
    cost: np.ndarray
    informative: np.ndarray
    material: np.ndarray
    weights: np.ndarray = field(repr=False)


def _terms(n: np.ndarray, geo: Geometry, mat: Material):
    cl = geo.dot(geo.l, n)
    ch = geo.dot(geo.h, n)
    lit = (cl > 0).astype(np.float32)
    b, db = mat.values(ch)
    a1 = geo.mag * np.maximum(cl, 0.0)
    a2 = geo.mag * b * lit
    return cl, lit, a1, a2, db


def _two_weights(intensities, wts, a1, a2, lower, cw):
    """Non-negative (d, w) minimising the weighted squares over the samples, with clipped
    samples (lower bounds) counted as ordinary samples at their clip where the model falls
    under them (a first pass; the LM loop takes the one-sided penalty exactly)."""
    p11 = np.einsum("km,km,km->m", wts, a1, a1) + EPS
    p12 = np.einsum("km,km,km->m", wts, a1, a2)
    p22 = np.einsum("km,km,km->m", wts, a2, a2) + EPS
    q1 = np.einsum("km,km,km->m", wts, a1, intensities)
    q2 = np.einsum("km,km,km->m", wts, a2, intensities)
    if lower is not None:
        p11 += np.einsum("km,km,km->m", cw, a1, a1)
        p12 += np.einsum("km,km,km->m", cw, a1, a2)
        p22 += np.einsum("km,km,km->m", cw, a2, a2)
        q1 += np.einsum("km,km,km->m", cw, a1, lower)
        q2 += np.einsum("km,km,km->m", cw, a2, lower)
    det = p11 * p22 - p12 * p12
    d = (q1 * p22 - q2 * p12) / np.maximum(det, EPS)
    w = (q2 * p11 - q1 * p12) / np.maximum(det, EPS)
    d_only = np.maximum(q1 / p11, 0.0)
    w_only = np.maximum(q2 / p22, 0.0)
    bad = (d < 0) | (w < 0)
    cost_d = -q1 * d_only  # relative costs of the two one-parameter fits
    cost_w = -q2 * w_only
    d = np.where(bad, np.where(cost_d <= cost_w, d_only, 0.0), d)
    w = np.where(bad, np.where(cost_d <= cost_w, 0.0, w_only), w)
    return d.astype(np.float32), w.astype(np.float32)


def _cost(intensities, base, pred, lower, cw, sig):
    """Truncated squares of the residuals in units of each sample's scale `sig` (Blake &
    Zisserman's weak string loss): a sample further than TRUNCATE x sig from the model costs
    TRUNCATE^2, so no fit gains more than that from leaving one out."""
    e = (intensities - pred) / sig
    cost = np.einsum("km,km->m", base, np.minimum(e * e, TRUNCATE * TRUNCATE))
    if lower is not None:
        short = np.maximum(lower - pred, 0.0) / sig
        cost += np.einsum("km,km->m", cw, np.minimum(short * short, TRUNCATE * TRUNCATE))
    return cost


def sample_scale(intensities: np.ndarray, lower: np.ndarray | None, floor: float
                 ) -> np.ndarray:
    """Each sample's residual scale: twice the noise floor plus RELATIVE of its level (shot
    noise and the lobe model's error both grow with the signal; without it the clipped
    peaks' neighbours outweigh the tails and the diffuse part that place the normal)."""
    level = intensities if lower is None else np.maximum(intensities, lower)
    return (np.float32(2.0 * floor) + np.float32(RELATIVE) * level).astype(np.float32)


def _tangent(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ref = np.where(np.abs(n[2:3]) < 0.9, np.array([[0], [0], [1]], np.float32),
                   np.array([[1], [0], [0]], np.float32))
    t1 = np.cross(ref.T, n.T).T
    t1 /= np.maximum(np.linalg.norm(t1, axis=0), EPS)
    t2 = np.cross(n.T, t1.T).T
    return t1, t2


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.sqrt(np.einsum("im,im->m", v, v)), EPS)


def solve_spd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x (K, M) with a[m] x[:, m] = b[m] for symmetric positive definite a (M, K, K), by a
    Cholesky factorisation written out over the pixels (numpy's batched solve pays a LAPACK
    call per 4 x 4 system: several times slower)."""
    k = a.shape[1]
    low = [[None] * k for _ in range(k)]
    for j in range(k):
        acc = a[:, j, j].astype(np.float64)
        for p in range(j):
            acc = acc - low[j][p] ** 2
        low[j][j] = np.sqrt(np.maximum(acc, 1e-30))
        for i in range(j + 1, k):
            acc = a[:, i, j].astype(np.float64)
            for p in range(j):
                acc = acc - low[i][p] * low[j][p]
            low[i][j] = acc / low[j][j]
    y = []
    for i in range(k):
        acc = b[:, i].astype(np.float64)
        for p in range(i):
            acc = acc - low[i][p] * y[p]
        y.append(acc / low[i][i])
    x = [None] * k
    for i in reversed(range(k)):
        acc = y[i]
        for p in range(i + 1, k):
            acc = acc - low[p][i] * x[p]
        x[i] = acc / low[i][i]
    return np.stack(x).astype(np.float32)


def refine(intensities: np.ndarray, usable: np.ndarray, lower: np.ndarray | None,
           geo: Geometry, mat: Material, n0: np.ndarray, sig: np.ndarray,
           iterations: int = ITERATIONS) -> tuple[np.ndarray, ...]:
    """Levenberg-Marquardt on (n, d, w) per pixel from normals n0 (3, M) under material
    `mat`: `usable` (N, M) the samples fitted, `lower` (N, M) the clip levels of clipped
    samples (0 elsewhere; None: none clipped), `sig` (N, M) the samples' scales.
    Returns n, d, w, cost and the sample weights."""
    base = usable.astype(np.float32)
    cw = None if lower is None else (lower > 0).astype(np.float32)
    inv2 = 1.0 / (sig * sig)
    n = _unit(n0.astype(np.float32))
    _, _, a1, a2, _ = _terms(n, geo, mat)
    wts = base * inv2
    d, w = _two_weights(intensities, wts, a1, a2, lower, None if cw is None else cw * inv2)
    lam = np.full(n.shape[1], 1e-2, np.float32)
    cap = np.float32(W_CAP) * np.where(usable, intensities, 0.0).max(axis=0)
    if lower is not None:
        cap = np.maximum(cap, np.float32(W_CAP) * lower.max(axis=0))
    w = np.minimum(w, cap)
    cl, lit, a1, a2, db = _terms(n, geo, mat)
    cost = _cost(intensities, base, d * a1 + w * a2, lower, cw, sig)
    pairs = [(i, j) for i in range(4) for j in range(i, 4)]
    for it in range(iterations):
        pred = d * a1 + w * a2
        if it >= 2:  # the truncated loss's weights: a cast shadow, an unmodelled spike
            e2 = (intensities - pred) ** 2 * inv2
            limit = TRUNCATE * TRUNCATE
            wts = base * inv2 * np.where(e2 > limit, limit / np.maximum(e2, EPS),
                                         1.0).astype(np.float32)
        # d pred / d n projected on the tangent plane (t1, t2), then d and w
        t1, t2 = _tangent(n)
        gl = d * geo.mag * lit
        gh = w * geo.mag * db * lit
        jac = (gl * geo.dot(geo.l, t1) + gh * geo.dot(geo.h, t1),
               gl * geo.dot(geo.l, t2) + gh * geo.dot(geo.h, t2), a1, a2)
        e = intensities - pred
        ww = wts
        if lower is not None:
            short = (lower - pred > 0) & (cw > 0)
            ww = wts + cw * short * inv2
            e = np.where(short, lower - pred, e)
        weighted = [ww * j for j in jac]
        jtj = np.empty((n.shape[1], 4, 4), np.float32)
        for i, j in pairs:
            jtj[:, i, j] = jtj[:, j, i] = np.einsum("km,km->m", weighted[i], jac[j])
        jte = np.stack([np.einsum("km,km->m", wj, e) for wj in weighted], axis=1)
        diag = np.einsum("maa->ma", jtj)
        jtj[:, range(4), range(4)] += lam[:, None] * diag + 1e-9
        step = solve_spd(jtj, jte)  # (4, M)
        n_new = _unit(n + step[0] * t1 + step[1] * t2)
        cl_n, lit_n, a1n, a2n, db_n = _terms(n_new, geo, mat)
        d_new = np.maximum(d + step[2], 0.0)
        w_new = np.clip(w + step[3], 0.0, cap)
        cost_new = _cost(intensities, base, d_new * a1n + w_new * a2n, lower, cw, sig)
        better = cost_new < cost
        n = np.where(better, n_new, n)
        d = np.where(better, d_new, d)
        w = np.where(better, w_new, w)
        cost = np.where(better, cost_new, cost)
        lit, a1, a2, db = (np.where(better, new, old) for new, old in
                           ((lit_n, lit), (a1n, a1), (a2n, a2), (db_n, db)))
        lam = np.where(better, lam * 0.3, lam * 10.0).clip(1e-6, 1e6).astype(np.float32)
    return n, d, w, cost, wts


def starts(intensities: np.ndarray, usable: np.ndarray, geo: Geometry,
           n0: np.ndarray) -> list[np.ndarray]:
    """Start normals: the given ones, the half vectors' mean weighted by each sample's
    excess over the pixel's darkest squared (where a lobe is, the normal is near its
    brightest half vectors), and the brightest sample's half vector."""
    lit = np.where(usable, intensities, 0.0)
    excess = np.maximum(lit - lit.min(axis=0), 0.0) ** 2
    centroid = _unit(geo.weighted_sum(geo.h, excess) + EPS * n0)
    top = np.argmax(lit, axis=0)
    brightest = geo.pick(geo.h, top)
    return [n0, centroid, np.ascontiguousarray(brightest)]


def fit_pixels(intensities: np.ndarray, usable: np.ndarray, lower: np.ndarray | None,
               geo: Geometry, materials: list[Material], n0: np.ndarray, rho0: np.ndarray,
               floor: float, iterations: int = ITERATIONS, switch: float = SWITCH,
               extra: np.ndarray | None = None, kept: np.ndarray | None = None
               ) -> PixelFit:
    """Every pixel under every material from every start (starts), the lowest cost kept,
    against the Lambertian fit (n0, albedo rho0: the robust solver's); a lobe is taken where
    the pixel has MIN_LOBE_SAMPLES usable or clipped samples and the lobe leaves at most
    SWITCH of the Lambertian cost (material index 0: no lobe, i + 1: materials[i]). Pixels
    with fewer than MIN_INFORMATIVE informative samples (usable, unclipped, predicted above
    `floor`) are unsolved (normal 0, material -1). `extra` (3, M): one more start. `kept`
    (N, M): the robust fit's inliers; a pixel whose robust fit keeps KEEP of them and
    explains them within GATE x (inliers - 3)^2 squared scales keeps it (the more inliers,
    the more of a lobe's tail they may carry without tilting the fit): a glaze's highlight
    trimmed, the diffuse samples left are better evidence than any lobe model."""
    m = intensities.shape[1]
    sig = sample_scale(intensities, lower, floor)
    cw = None if lower is None else (lower > 0).astype(np.float32)
    base = usable.astype(np.float32)
    n0 = _unit(n0.astype(np.float32))
    cl = geo.dot(geo.l, n0)
    a1 = geo.mag * np.maximum(cl, 0.0)
    lam_cost = _cost(intensities, base, rho0 * a1, lower, cw, sig)
    best = PixelFit(n0.copy(), rho0.astype(np.float32), np.zeros(m, np.float32),
                    lam_cost.copy(), np.zeros(m, np.uint8), np.zeros(m, np.int16), base.copy())
    enough = usable.sum(axis=0) + (0 if cw is None else cw.sum(axis=0)) >= MIN_LOBE_SAMPLES
    # Only where Lambert's law leaves more than the samples' scales can a lobe pay: a matte
    # pixel keeps its robust fit, at no cost.
    trusted = np.zeros(m, bool)
    local = np.zeros(m, bool)  # robust kept enough inliers: refine its normal, no far starts
    if kept is not None:
        kept_cost = _cost(intensities, base * kept, rho0 * a1, None, None, sig)
        spare = kept.sum(axis=0).astype(np.float32) - 3.0  # the robust fit's redundancy
        local = spare >= LOCAL - 3
        trusted = local & (kept_cost <= GATE * spare * spare)
    todo = np.flatnonzero(enough & (lam_cost > GATE) & ~trusted)
    if materials and todo.size:
        sub = (intensities[:, todo], usable[:, todo], None if lower is None
               else lower[:, todo], geo.take(todo))
        lobe = _best_lobe(*sub, materials, n0[:, todo], sig[:, todo], iterations,
                          None if extra is None else extra[:, todo])
        near = np.einsum("im,im->m", lobe.normal, n0[:, todo]) >= np.cos(
            np.radians(LOCAL_DEG))
        # a diffuse-dominated pixel (its lobe fit keeps HELD of robust's albedo) that robust
        # fitted on LOCAL inliers keeps its normal within LOCAL_DEG: there a broad lobe trades
        # with the diffuse term; on a metal robust's albedo is the lobe's and nothing holds
        held = local[todo] & (lobe.d >= HELD * rho0[todo])
        take = (lobe.cost <= switch * lam_cost[todo]) & (lobe.w > 0) & (near | ~held)
        pick = todo[take]
        best.normal[:, pick] = lobe.normal[:, take]
        best.d[pick] = lobe.d[take]
        best.w[pick] = lobe.w[take]
        best.cost[pick] = lobe.cost[take]
        best.material[pick] = lobe.material[take]
        best.weights[:, pick] = lobe.weights[:, take]
    pred = best.d * np.maximum(geo.dot(geo.l, best.normal), 0.0) * geo.mag
    for index, mat in enumerate(materials):
        pick = best.material == index + 1
        if pick.any():
            _, _, a1, a2, _ = _terms(best.normal, geo, mat)
            pred = np.where(pick, best.d * a1 + best.w * a2, pred)
    e = intensities - pred
    clipped = cw > 0 if cw is not None else np.zeros_like(usable)
    info = usable & ~clipped & (pred > floor) & (np.abs(e) <= TRUNCATE * sig)
    best.informative = info.sum(axis=0).astype(np.uint8)
    unsolved = best.informative < MIN_INFORMATIVE
    best.normal = best.normal * ~unsolved
    best.material = np.where(unsolved, -1, best.material).astype(np.int16)
    return best


def _best_lobe(intensities, usable, lower, geo, materials, n0, sig, iterations, extra
               ) -> PixelFit:
    """The lowest-cost lobe fit of each pixel over materials and starts."""
    m = intensities.shape[1]
    lobe: PixelFit | None = None
    for index, mat in enumerate(materials):
        tries = starts(intensities, usable, geo, n0)
        if extra is not None:
            tries.append(_unit(extra + EPS * n0))
        for start in tries:
            n, d, w, cost, wts = refine(intensities, usable, lower, geo, mat, start, sig,
                                        iterations)
            if lobe is None:
                lobe = PixelFit(n, d, w, cost, np.zeros(m, np.uint8),
                                np.full(m, index + 1, np.int16), wts)
                continue
            take = cost < lobe.cost
            lobe.normal = np.where(take, n, lobe.normal)
            lobe.d = np.where(take, d, lobe.d)
            lobe.w = np.where(take, w, lobe.w)
            lobe.cost = np.where(take, cost, lobe.cost)
            lobe.material = np.where(take, index + 1, lobe.material).astype(np.int16)
            lobe.weights = np.where(take, wts, lobe.weights)
    assert lobe is not None
    return lobe


def fit_lobe(intensities: np.ndarray, usable: np.ndarray, geo: Geometry, normal: np.ndarray,
             d: np.ndarray, w: np.ndarray, wts: np.ndarray) -> np.ndarray:
    """The mixture weights (over TAUS) that best explain what the diffuse term leaves of
    the pixels' samples, given their normals, d and w: one non-negative least squares over
    every sample of every pixel (a square root of its 8 x 8 normal equations stands in for
    the tall system)."""
    cl = geo.dot(geo.l, normal)
    ch = np.clip(geo.dot(geo.h, normal), MIN_COS, 1.0)
    u = (1.0 - ch * ch) / (ch * ch)
    lit = cl > 0
    rest = intensities - d * geo.mag * np.maximum(cl, 0.0)
    use = (usable & lit & (w > 0)).astype(np.float32) * wts
    basis = np.stack([w * geo.mag * np.exp(-u / tau) for tau in TAUS])  # (J, N, M)
    gram = np.einsum("jkm,km,ikm->ji", basis, use, basis).astype(np.float64)
    rhs = np.einsum("jkm,km,km->j", basis, use, rest).astype(np.float64)
    if not np.isfinite(gram).all() or np.trace(gram) <= 0:
        return np.eye(len(TAUS))[len(TAUS) // 2]
    # the tall system's equivalent: gram = A^T A, rhs = A^T b with A = sqrt(vals) vecs^T
    vals, vecs = np.linalg.eigh(gram)
    keep = vals > 1e-12 * vals.max()
    root = np.sqrt(vals[keep])
    a, _ = nnls(root[:, None] * vecs[:, keep].T, (vecs[:, keep].T @ rhs) / root)
    total = a.sum()
    return a / total if total > 0 else np.eye(len(TAUS))[len(TAUS) // 2]


def _assign_fit(intensities, usable, lower, geo, materials, normal, d, w, material, wts):
    """Refit each material's lobe on the pixels that chose it (at least 20 of them)."""
    out = []
    for index, mat in enumerate(materials):
        pick = np.flatnonzero((material == index + 1) & (w > 0))
        if pick.size < 20:
            out.append(mat)
            continue
        a = fit_lobe(intensities[:, pick], usable[:, pick], geo.take(pick), normal[:, pick],
                     d[pick], w[pick], wts[:, pick])
        out.append(Material(a))
    return out


def fit_materials(intensities: np.ndarray, usable: np.ndarray, lower: np.ndarray | None,
                  geo: Geometry, n0: np.ndarray, rho0: np.ndarray, floor: float,
                  most: int = 3, rounds: int = 3) -> tuple[list[Material], PixelFit]:
    """The materials of a subsample of pixels (robust normals n0, albedos rho0): one lobe
    first (start: the middle width), alternating lobe given normals and normals given lobe
    `rounds` times (every pixel a lobe explains better than Lambert's law feeding the lobe);
    then up to `most` lobes, split by the width each specular pixel's lobe fits best alone,
    kept where they lower the total cost by a fifth. Returns the materials (with their
    pixel shares among the solved pixels) and the subsample's last fit."""

    def alternate(mats: list[Material]) -> tuple[list[Material], PixelFit]:
        fit = fit_pixels(intensities, usable, lower, geo, mats, n0, rho0, floor, 6, 1.0)
        for _ in range(rounds):
            mats = _assign_fit(intensities, usable, lower, geo, mats, fit.normal, fit.d,
                               fit.w, fit.material, fit.weights)
            fit = fit_pixels(intensities, usable, lower, geo, mats, n0, rho0, floor, 6, 1.0,
                             extra=fit.normal)
        return mats, fit

    mats, fit = alternate([Material(np.eye(len(TAUS))[len(TAUS) // 2])])
    solved_cost = float(fit.cost[fit.material >= 0].sum())
    widths = _best_widths(intensities, usable, geo, fit)
    for count in range(2, most + 1):
        if widths.size < 40 * count:
            break
        edges = np.quantile(widths, np.linspace(0, 1, count + 1)[1:-1])
        groups = np.digitize(widths, edges)
        if len(np.unique(groups)) < count:
            break
        trial = []
        for g in range(count):
            a = np.zeros(len(TAUS))
            a[int(round(np.median(widths[groups == g])))] = 1.0
            trial.append(Material(a))
        trial, tfit = alternate(trial)
        lobed = tfit.material[tfit.material > 0]
        shares = np.bincount(lobed - 1, minlength=count)
        cost = float(tfit.cost[tfit.material >= 0].sum())
        if cost < 0.8 * solved_cost and shares.min() >= 0.05 * max(shares.sum(), 1):
            mats, fit, solved_cost = trial, tfit, cost
        else:
            break
    solved = max(int((fit.material >= 0).sum()), 1)
    for index, mat in enumerate(mats):
        mat.share = float((fit.material == index + 1).sum()) / solved
    return mats, fit


def _best_widths(intensities, usable, geo, fit: PixelFit) -> np.ndarray:
    """For the pixels with a lobe, the index into TAUS of the one exponential lobe that
    alone best explains what their diffuse term leaves."""
    spec = np.flatnonzero((fit.w > 0) & (fit.material > 0))
    if spec.size == 0:
        return np.zeros(0)
    n = fit.normal[:, spec]
    g = geo.take(spec)
    cl = g.dot(g.l, n)
    ch = np.clip(g.dot(g.h, n), MIN_COS, 1.0)
    u = (1.0 - ch * ch) / (ch * ch)
    rest = intensities[:, spec] - fit.d[spec] * g.mag * np.maximum(cl, 0.0)
    use = (usable[:, spec] & (cl > 0)).astype(np.float32)
    costs = []
    for tau in TAUS:
        e = g.mag * np.exp(-u / tau)
        scale = np.einsum("km,km,km->m", use, e, rest) / (
            np.einsum("km,km,km->m", use, e, e) + EPS)
        scale = np.maximum(scale, 0.0)
        r = rest - scale * e
        costs.append(np.einsum("km,km,km->m", use, r, r))
    return np.argmin(np.stack(costs), axis=0).astype(float)
