"""Depth from normals by least-squares integration of the gradient field.

Energy: sum over pixel edges (both ends inside the mask) of (z_j - z_i - d_ij)^2, where d_ij is
the mean of the two pixels' gradient estimates. Its normal equations are a graph Laplacian.
- Full frame: Neumann boundaries make the 5-point Laplacian diagonal in the DCT-II basis, so one
  forward and one inverse DCT solve it exactly (Simchony, Chellappa, Shao 1990, "Direct
  analytical methods for solving Poisson equations in computer vision problems").
- Arbitrary mask: the same energy restricted to the mask, solved with scipy.sparse (direct
  factorisation) up to `direct_limit` pixels, and above it by conjugate gradients on the
  matrix-free Laplacian in float32, warm-started from the full-frame DCT solution with the
  gradients zeroed outside the mask (bounded memory: a handful of H x W float32 arrays).
See Queau, Durou, Aujol 2018, "Normal integration: a survey", for the survey of these methods.
Heights are returned relative (mean zero over the mask), in the gradients' units.
"""

from __future__ import annotations

import numpy as np

from smartflash.pipeline.photometry.errors import SolveInputError

DIRECT_LIMIT = 1_000_000
MAX_SLOPE = 20.0


def normals_to_gradients(normal: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """dz/du and dz/dv (z = depth along the optical axis, u right, v down, per pixel) from unit
    normals in the photometric frame (orthographic camera); zero outside `mask`. Computed in
    row bands to keep the temporaries small."""
    h, w = mask.shape
    p = np.zeros((h, w), np.float32)
    q = np.zeros((h, w), np.float32)
    for r0 in range(0, h, 256):
        band = normal[r0:r0 + 256]
        nz = band[..., 2]
        ok = mask[r0:r0 + 256] & (nz > 1.0 / MAX_SLOPE)
        inv = np.where(ok, 1.0 / np.where(ok, nz, 1.0), 0.0).astype(np.float32)
        p[r0:r0 + 256] = np.clip(band[..., 0] * inv, -MAX_SLOPE, MAX_SLOPE)
        q[r0:r0 + 256] = np.clip(-band[..., 1] * inv, -MAX_SLOPE, MAX_SLOPE)
    return p, q


def _edge_targets(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean gradient on horizontal edges (H, W-1) and vertical edges (H-1, W)."""
    return 0.5 * (p[:, 1:] + p[:, :-1]), 0.5 * (q[1:, :] + q[:-1, :])


def _divergence(eh: np.ndarray, ev: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """D^T d for the edge incidence D (-1 at an edge's first pixel, +1 at its second): the
    right-hand side of the normal equations L z = D^T d."""
    b = np.zeros(shape, np.float32)
    b[:, :-1] -= eh
    b[:, 1:] += eh
    b[:-1, :] -= ev
    b[1:, :] += ev
    return b


def integrate_dct(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Full-frame least-squares integration (Neumann boundaries) by DCT; float32, mean zero."""
    import scipy.fft  # imported here: 0.4 s of start-up that only depth needs

    h, w = p.shape
    eh, ev = _edge_targets(p, q)
    b = _divergence(eh, ev, (h, w))
    del eh, ev
    spectrum = scipy.fft.dctn(b, type=2, norm="ortho", workers=2)
    del b
    # Eigenvalues of the Neumann graph Laplacian (degree - adjacency) in the DCT-II basis.
    lam_u = (2.0 - 2.0 * np.cos(np.pi * np.arange(w) / w)).astype(np.float32)
    lam_v = (2.0 - 2.0 * np.cos(np.pi * np.arange(h) / h)).astype(np.float32)
    for r0 in range(0, h, 512):
        denom = lam_v[r0:r0 + 512, None] + lam_u[None, :]
        if r0 == 0:
            denom[0, 0] = 1.0
        spectrum[r0:r0 + 512] /= denom
    spectrum[0, 0] = 0.0
    return scipy.fft.idctn(spectrum, type=2, norm="ortho", workers=2, overwrite_x=True)


def _masked_system(p: np.ndarray, q: np.ndarray, mask: np.ndarray):
    import scipy.sparse

    h, w = mask.shape
    index = -np.ones((h, w), np.int64)
    index[mask] = np.arange(int(mask.sum()))
    eh, ev = _edge_targets(p, q)
    rows, cols, targets = [], [], []
    for a, b, t in ((index[:, :-1], index[:, 1:], eh), (index[:-1, :], index[1:, :], ev)):
        both = (a >= 0) & (b >= 0)
        rows.append(a[both])
        cols.append(b[both])
        targets.append(t[both])
    i, j, d = np.concatenate(rows), np.concatenate(cols), np.concatenate(targets)
    m = int(mask.sum())
    e = np.arange(i.size)
    incidence = scipy.sparse.csr_matrix(
        (np.concatenate([-np.ones(i.size), np.ones(i.size)]),
         (np.concatenate([e, e]), np.concatenate([i, j]))), shape=(i.size, m))
    return incidence, d.astype(np.float64)


def _integrate_sparse(p: np.ndarray, q: np.ndarray, mask: np.ndarray) -> np.ndarray:
    import scipy.sparse
    import scipy.sparse.linalg

    incidence, d = _masked_system(p, q, mask)
    lap = (incidence.T @ incidence).tocsc()
    rhs = incidence.T @ d
    # A tiny ridge fixes the free constant of each connected component; the mean is removed.
    lap = lap + scipy.sparse.identity(lap.shape[0], format="csc") * 1e-8
    z = scipy.sparse.linalg.spsolve(lap, rhs)
    out = np.zeros(mask.shape, np.float32)
    out[mask] = z
    return out


def _apply_laplacian(z: np.ndarray, wh: np.ndarray, wv: np.ndarray, out: np.ndarray,
                     dh: np.ndarray, dv: np.ndarray) -> np.ndarray:
    """Masked graph Laplacian (degree - adjacency) times z into `out`, matrix-free, with the
    edge differences in the preallocated `dh` (H, W-1) and `dv` (H-1, W)."""
    out[...] = 0.0
    np.subtract(z[:, 1:], z[:, :-1], out=dh)
    dh *= wh
    np.subtract(z[1:, :], z[:-1, :], out=dv)
    dv *= wv
    out[:, :-1] -= dh
    out[:, 1:] += dh
    out[:-1, :] -= dv
    out[1:, :] += dv
    return out


def _integrate_cg(p: np.ndarray, q: np.ndarray, mask: np.ndarray,
                  initial: np.ndarray | None = None, tol: float = 1e-5,
                  max_iter: int = 2000) -> np.ndarray:
    """Jacobi-preconditioned conjugate gradients on L z = D^T d with eight H x W float32
    buffers, started from `initial` (used in place) or else the full-frame DCT solution of the
    masked gradients."""
    h, w = mask.shape
    wh = mask[:, 1:] & mask[:, :-1]
    wv = mask[1:, :] & mask[:-1, :]
    eh, ev = _edge_targets(p, q)
    eh *= wh
    ev *= wv
    r = _divergence(eh, ev, mask.shape)
    del eh, ev
    norm_b = float(np.linalg.norm(r)) or 1.0
    if initial is None:
        z = integrate_dct(p * mask, q * mask)
    else:
        z = initial if initial.dtype == np.float32 else initial.astype(np.float32)
    z *= mask
    dh = np.empty((h, w - 1), np.float32)
    dv = np.empty((h - 1, w), np.float32)
    a_dir = np.empty((h, w), np.float32)
    r -= _apply_laplacian(z, wh, wv, a_dir, dh, dv)
    r *= mask
    inv_d = np.zeros((h, w), np.float32)
    inv_d[:, :-1] += wh
    inv_d[:, 1:] += wh
    inv_d[:-1, :] += wv
    inv_d[1:, :] += wv
    np.divide(1.0, inv_d, out=inv_d, where=inv_d > 0)
    direction = r * inv_d
    y = np.empty((h, w), np.float32)
    ry = float(np.vdot(r, direction))
    for _ in range(max_iter):
        if np.sqrt(max(float(np.vdot(r, r)), 0.0)) <= tol * norm_b:
            break
        _apply_laplacian(direction, wh, wv, a_dir, dh, dv)
        alpha = ry / float(np.vdot(direction, a_dir))
        np.multiply(direction, np.float32(alpha), out=y)
        z += y
        np.multiply(a_dir, np.float32(alpha), out=y)
        r -= y
        np.multiply(r, inv_d, out=y)
        ry_new = float(np.vdot(r, y))
        direction *= np.float32(ry_new / ry)
        direction += y
        ry = ry_new
    return z


def integrate(p: np.ndarray, q: np.ndarray, mask: np.ndarray,
              direct_limit: int = DIRECT_LIMIT, initial: np.ndarray | None = None) -> np.ndarray:
    """Depths from gradients over `mask` (all-true: DCT), mean zero over the mask, 0 outside;
    `initial` (a close guess, e.g. an upsampled coarse solution) starts the iterative solve."""
    if p.shape != q.shape or p.shape != mask.shape:
        raise ValueError("gradients and mask must have the same shape")
    count = int(mask.sum())
    if count == 0:
        raise SolveInputError("depth: the mask is empty")
    if count == mask.size:
        z = integrate_dct(p, q)
    elif count <= direct_limit:
        z = _integrate_sparse(p, q, mask)
    else:
        z = _integrate_cg(p, q, mask, initial)
    z = z.astype(np.float32, copy=False)
    z -= np.float32(z[mask].mean())
    z[~mask] = 0.0
    return z
