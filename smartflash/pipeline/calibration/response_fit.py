"""The inverse response curve of one channel from a bracket: log exposure per code, smooth.

Debevec & Malik ("Recovering high dynamic range radiance maps from photographs", SIGGRAPH
1997) fit x(z) = ln g(z), the log exposure of code z, to samples z_ij of pixel i in frame j by
least squares on x(z_ij) = ln E_i + ln t_j, weighted by a hat over the codes, with a
second-difference smoothness prior on x. The prior is what makes the curve unique: with every
exposure ratio equal and frames whose code bands do not overlap, the samples fix x only up to
a function periodic in ln E with the bracket's step (Grossberg & Nayar, "What can be known
about the radiometric response from images?", ECCV 2002); the prior picks the smooth member,
which a tone curve is. The card's own spread of irradiance (the beam's falloff, the lens's
vignetting, the board's paper and ink around it) gives overlap between the frames' bands.

Here every sampled pixel enters (not 50 picked ones as in the paper): the per-pixel unknowns
ln E_i are eliminated in closed form (E_i's weighted mean of x(z_ij) - ln t_j), which leaves a
256 x 256 system per channel, summed over pixels; the uncertainty is a bootstrap over groups
of pixels (`FitResult.spread`). The curve is defined at every code (the prior carries it over
codes no frame shows), so nothing depends on one code being sampled and no NaN can leave it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg, sparse

SMOOTHNESS = 10.0      # prior weight per code, x the mean data weight of a code
BOOTSTRAP_GROUPS = 16
BOOTSTRAP_ROUNDS = 24
_CODES = 256


@dataclass(frozen=True)
class FitResult:
    """x (256,) = ln g(code) up to a constant; `spread` (256,) its bootstrap standard
    deviation (natural log, i.e. relative error); `residual_stops` the samples' weighted rms
    misfit in stops; `seen` (256,) how many samples read each code."""

    x: np.ndarray
    spread: np.ndarray
    residual_stops: float
    seen: np.ndarray


def hat_weights(low: int, top: int) -> np.ndarray:
    """Debevec & Malik's hat over the usable codes [low, top): 0 outside, rising from each
    end (a floor of 1 inside, so a code near an end still counts)."""
    z = np.arange(_CODES, dtype=np.float64)
    mid = 0.5 * (low + top - 1)
    w = np.where(z <= mid, z - low + 1.0, top - z)
    w[(z < low) | (z >= top)] = 0.0
    return np.maximum(w, 0.0)


def _normal_equations(codes: np.ndarray, log_t: np.ndarray, weights: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, r, counts) of the eliminated least squares for samples `codes` (frames x pixels)."""
    w = weights[codes]                                   # (F, N)
    n_pixels = codes.shape[1]
    total = w.sum(axis=0)                                # W_i
    keep = (w > 0).sum(axis=0) >= 2                      # a pixel needs two usable frames
    w = w * keep
    total = np.where(keep, total, 1.0)
    rows = np.broadcast_to(np.arange(n_pixels), codes.shape)
    S = sparse.csr_matrix((w.ravel(), (rows.ravel(), codes.ravel())),
                          shape=(n_pixels, _CODES))
    per_code = np.bincount(codes.ravel(), w.ravel(), minlength=_CODES)
    M = np.diag(per_code) - (S.T @ sparse.diags(1.0 / total) @ S).toarray()
    wl = (w * log_t[:, None])
    r = np.bincount(codes.ravel(), wl.ravel(), minlength=_CODES) \
        - S.T @ (wl.sum(axis=0) / total)
    counts = np.bincount(codes.ravel(), (w > 0).ravel().astype(float), minlength=_CODES)
    return M, np.asarray(r).ravel(), counts


def _prior(weights: np.ndarray) -> np.ndarray:
    """D^T diag(w) D for the second differences of x, weighted as the data (floor 1)."""
    D = np.zeros((_CODES - 2, _CODES))
    k = np.arange(_CODES - 2)
    D[k, k], D[k, k + 1], D[k, k + 2] = 1.0, -2.0, 1.0
    return D.T @ (np.maximum(weights[1:-1], 1.0)[:, None] * D)


def _system(M: np.ndarray, prior: np.ndarray, scale: float) -> np.ndarray:
    """M + scale prior + 1 1^T: the 1 1^T fixes the free constant of x (its mean, 0)."""
    return M + scale * prior + np.ones((_CODES, _CODES))


def fit_channel(codes: np.ndarray, times_s: np.ndarray, low: int, top: int,
                seed: int = 0) -> FitResult:
    """ln g of the samples `codes` (frames x pixels, uint8) exposed for `times_s`.

    The bootstrap resamples the pixel groups and takes one Newton step from the fit,
    x_b = x + A^-1 (r_b - A_b x) (exact to first order in the resampling, and one matrix
    factorisation for all rounds)."""
    codes = np.asarray(codes, dtype=np.intp)
    log_t = np.log(np.asarray(times_s, dtype=np.float64))
    weights = hat_weights(low, top)
    prior = _prior(weights)
    rng = np.random.default_rng(seed)
    groups = rng.integers(0, BOOTSTRAP_GROUPS, codes.shape[1])
    parts = [_normal_equations(codes[:, groups == g], log_t, weights)
             for g in range(BOOTSTRAP_GROUPS)]
    M = sum(p[0] for p in parts)
    r = sum(p[1] for p in parts)
    counts = sum(p[2] for p in parts)
    usable = counts > 0
    scale = SMOOTHNESS * float(np.mean((np.diag(M) / np.maximum(weights, 1.0))[usable])) \
        if usable.any() else SMOOTHNESS
    factor = linalg.cho_factor(_system(M, prior, scale))
    x = linalg.cho_solve(factor, r)
    steps = []
    for _ in range(BOOTSTRAP_ROUNDS):
        pick = rng.multinomial(BOOTSTRAP_GROUPS, np.full(BOOTSTRAP_GROUPS, 1 / BOOTSTRAP_GROUPS))
        Mb = sum(c * p[0] for c, p in zip(pick, parts, strict=True))
        rb = sum(c * p[1] for c, p in zip(pick, parts, strict=True))
        steps.append(rb - _system(Mb, prior, scale) @ x)
    draws = linalg.cho_solve(factor, np.stack(steps, axis=1)).T       # x_b - x
    draws -= np.average(draws, axis=1, weights=np.maximum(counts, 1e-9))[:, None]
    spread = np.std(draws, axis=0)
    return FitResult(x, spread, _residual(codes, log_t, weights, x), counts)


def _residual(codes: np.ndarray, log_t: np.ndarray, weights: np.ndarray,
              x: np.ndarray) -> float:
    """Weighted rms of x(z_ij) - ln E_i - ln t_j in stops."""
    w = weights[codes]
    total = w.sum(axis=0)
    ok = (w > 0).sum(axis=0) >= 2
    w, total = w[:, ok], total[ok]
    d = x[codes[:, ok]] - log_t[:, None]
    log_e = (w * d).sum(axis=0) / total
    res = d - log_e
    return float(np.sqrt((w * res * res).sum() / max(w.sum(), 1e-30)) / np.log(2.0))
