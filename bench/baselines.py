"""Published robust photometric-stereo baselines, written from their papers, for the benches.

All take intensities I (N, P) in linear units, a usable-sample mask (N, P) and distant unit
lights L (N, 3), and return unit normals (3, P) (zeros where unsolved):
- `l1`: min |I - L g|_1 per pixel by iteratively reweighted least squares (weights
  1 / max(|e|, eps); Ikehata et al. 2012 compare against this L1 residual minimisation);
- `sbl`: sparse Bayesian learning of the sparse error e in I = L g + e (Ikehata, Wipf,
  Matsushita & Aizawa, CVPR 2012, "Robust photometric stereo using sparse regression",
  eqs. 8-11: gamma_k <- e_k^2 + gamma_k - gamma_k^2 [Sigma_y^-1 - Sigma_y^-1 L (L^T
  Sigma_y^-1 L)^-1 L^T Sigma_y^-1]_kk, Sigma_y = lambda I + Gamma);
- `rpca`: low rank plus sparse over the whole stack (Wu, Ganesh, Shi, Matsushita, Wang & Ma,
  ACCV 2010, "Robust photometric stereo via low-rank matrix completion and recovery"), by
  the inexact augmented Lagrange multiplier method (Lin, Chen & Ma 2010, algorithm 5) with
  lambda = 1 / sqrt(max(N, P)); the unusable samples (shadows, clipped) are the missing
  entries of the completion (their error term is left free), then least squares on the
  recovered matrix's best rank-3 approximation (the Lambertian rank).
"""

from __future__ import annotations

import numpy as np


def _unit(g: np.ndarray) -> np.ndarray:
    rho = np.linalg.norm(g, axis=0)
    return np.where(rho > 0, g / np.maximum(rho, 1e-12), 0.0)


def weighted_ls(intensities: np.ndarray, weights: np.ndarray, lights: np.ndarray
                ) -> np.ndarray:
    """g (3, P) of the per-pixel weighted least squares."""
    a = np.einsum("kp,ki,kj->pij", weights, lights, lights)
    a += (1e-9 * np.trace(a, axis1=1, axis2=2)[:, None, None] + 1e-12) * np.eye(3)
    b = np.einsum("kp,ki,kp->pi", weights, lights, intensities)
    return np.linalg.solve(a, b[..., None])[..., 0].T


def l1(intensities: np.ndarray, usable: np.ndarray, lights: np.ndarray,
       iterations: int = 30) -> np.ndarray:
    w = usable.astype(float)
    g = weighted_ls(intensities, w, lights)
    for _ in range(iterations):
        e = np.abs(intensities - lights @ g)
        g = weighted_ls(intensities, usable / np.maximum(e, 1e-6), lights)
    return _unit(g) * (usable.sum(axis=0) >= 3)


def sbl(intensities: np.ndarray, usable: np.ndarray, lights: np.ndarray,
        lam: float = 1e-6, iterations: int = 50) -> np.ndarray:
    n, p = intensities.shape
    gamma = np.ones((p, n))
    big = 1e6  # an unusable sample: a huge variance, so it carries no weight
    y = intensities.T[..., None]  # (P, N, 1)
    for _ in range(iterations):
        var = lam + np.where(usable.T, gamma, big)
        inv = 1.0 / var  # Sigma_y^-1 is diagonal
        lt = lights.T[None] * inv[:, None, :]  # L^T Sigma^-1  (P, 3, N)
        a = lt @ lights[None]  # (P, 3, 3)
        a_inv = np.linalg.inv(a + (1e-9 * np.trace(a, axis1=1, axis2=2)[:, None, None]
                                   + 1e-12) * np.eye(3))
        g = a_inv @ (lt @ y)  # (P, 3, 1)
        e = (y - lights[None] @ g)[..., 0]  # (P, N)
        # diag of Sigma^-1 - Sigma^-1 L A^-1 L^T Sigma^-1
        proj = np.einsum("pin,pij,pjn->pn", lt, a_inv, lt)
        diag = inv - proj
        gamma = np.maximum(e * e + gamma - gamma * gamma * diag, 1e-12)
    return _unit(g[..., 0].T) * (usable.sum(axis=0) >= 3)


def rpca(intensities: np.ndarray, usable: np.ndarray, lights: np.ndarray,
         iterations: int = 500, tol: float = 1e-7) -> np.ndarray:
    d = np.where(usable, intensities, 0.0)
    n, p = d.shape
    lam = 1.0 / np.sqrt(max(n, p))
    norm2 = np.linalg.norm(d, 2)
    y = d / max(norm2, np.abs(d).max() / lam)
    mu = 1.25 / norm2
    rho = 1.5
    a = np.zeros_like(d)
    e = np.zeros_like(d)
    for _ in range(iterations):
        u, s, vt = np.linalg.svd(d - e + y / mu, full_matrices=False)
        s = np.maximum(s - 1.0 / mu, 0.0)
        a = (u * s) @ vt
        t = d - a + y / mu
        e = np.sign(t) * np.maximum(np.abs(t) - lam / mu, 0.0)
        e = np.where(usable, e, t)  # missing entries: free
        z = d - a - e
        y += mu * z
        mu = min(mu * rho, 1e10)
        if np.linalg.norm(z) < tol * np.linalg.norm(d):
            break
    u, s, vt = np.linalg.svd(a, full_matrices=False)  # Lambertian: rank 3
    a = (u[:, :3] * s[:3]) @ vt[:3]
    g = np.linalg.lstsq(lights, a, rcond=None)[0]
    return _unit(g) * (usable.sum(axis=0) >= 3)
