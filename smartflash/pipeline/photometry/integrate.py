"""Depth from normals by least-squares integration of the gradient field.

Energy: sum over pixel edges (both ends inside the mask) of (z_j - z_i - d_ij)^2, where d_ij is
the mean of the two pixels' gradient estimates. Its normal equations are a graph Laplacian.
- Full frame: Neumann boundaries make the 5-point Laplacian diagonal in the DCT-II basis, so one
  forward and one inverse DCT solve it exactly (Simchony, Chellappa, Shao 1990, "Direct
  analytical methods for solving Poisson equations in computer vision problems").
- Arbitrary mask: the same energy restricted to the mask, solved with scipy.sparse (direct
  factorisation) up to `direct_limit` pixels, and above it by conjugate gradients on the
  matrix-free Laplacian in float32, preconditioned by a multigrid V-cycle of 2 x 2
  aggregates (_Multigrid: 5-8 cycles where Jacobi preconditioning took hundreds of
  iterations, minutes at 18 MP), warm-started from the full-frame DCT solution with the
  gradients zeroed outside the mask or the caller's guess (bounded memory: a handful of
  H x W float32 arrays, a third more for the coarse grids).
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


def _divergence(eh: np.ndarray, ev: np.ndarray, shape: tuple[int, int],
                out: np.ndarray | None = None) -> np.ndarray:
    """D^T d for the edge incidence D (-1 at an edge's first pixel, +1 at its second): the
    right-hand side of the normal equations L z = D^T d (into `out` if given)."""
    b = np.zeros(shape, np.float32) if out is None else out
    b[...] = 0.0
    b[:, :-1] -= eh
    b[:, 1:] += eh
    b[:-1, :] -= ev
    b[1:, :] += ev
    return b


def _masked_rhs(p: np.ndarray, q: np.ndarray, mask: np.ndarray,
                out: np.ndarray | None = None) -> np.ndarray:
    """The right-hand side D^T d of the normal equations over the edges with both ends inside
    `mask` (into `out` if given: p itself may be it, the edge targets are taken first)."""
    eh, ev = _edge_targets(p, q)
    wh, wv = _mask_edges(mask)
    eh *= wh
    ev *= wv
    del wh, wv  # before the divergence's H x W array: the peak stays as it was
    return _divergence(eh, ev, mask.shape, out)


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


def _integrate_sparse(p: np.ndarray, q: np.ndarray, mask: np.ndarray) -> np.ndarray:
    import scipy.sparse
    import scipy.sparse.linalg

    rhs = _masked_rhs(p, q, mask, np.empty(mask.shape, np.float64))[mask]
    lap = _sparse_laplacian(*_mask_edges(mask), mask).tocsc()
    # A tiny ridge fixes the free constant of each connected component; the mean is removed.
    lap = lap + scipy.sparse.identity(lap.shape[0], format="csc") * 1e-8
    z = scipy.sparse.linalg.spsolve(lap, rhs)
    out = np.zeros(mask.shape, np.float32)
    out[mask] = z
    return out


BAND_ROWS = 256  # rows per band of the matrix-free Laplacian (its temporaries' size)


def _apply_laplacian(z: np.ndarray, wh: np.ndarray | None, wv: np.ndarray | None,
                     out: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Weighted graph Laplacian (degree - adjacency) times z into `out`, matrix-free, with
    edge weights wh (H, W-1) and wv (H-1, W), or, given None and a `mask`, its edges (both
    ends inside: weight 1); in bands of BAND_ROWS rows, so that the edge differences and
    weights never take more than a band's memory."""
    h = z.shape[0]
    out[...] = 0.0
    for r0 in range(0, h, BAND_ROWS):
        r1 = min(h, r0 + BAND_ROWS)
        dh = np.subtract(z[r0:r1, 1:], z[r0:r1, :-1])
        dh *= wh[r0:r1] if wh is not None else mask[r0:r1, 1:] & mask[r0:r1, :-1]
        out[r0:r1, :-1] -= dh
        out[r0:r1, 1:] += dh
        e1 = min(r1, h - 1)  # the vertical edges from rows r0 .. e1-1 down to the next row
        if e1 > r0:
            dv = np.subtract(z[r0 + 1:e1 + 1], z[r0:e1])
            dv *= wv[r0:e1] if wv is not None else mask[r0 + 1:e1 + 1] & mask[r0:e1]
            out[r0:e1] -= dv
            out[r0 + 1:e1 + 1] += dv
    return out


def _mask_edges(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The edges (H, W-1) and (H-1, W) with both ends inside `mask`."""
    return mask[:, 1:] & mask[:, :-1], mask[1:, :] & mask[:-1, :]


def _degree(wh: np.ndarray, wv: np.ndarray, dtype: type = np.float32) -> np.ndarray:
    """The Laplacian's diagonal (each pixel's summed edge weights), 1 where it has no edge
    (its residual is 0 there: a Jacobi step divides it and leaves it 0)."""
    d = np.zeros((wv.shape[0] + 1, wh.shape[1] + 1), dtype)
    d[:, :-1] += wh
    d[:, 1:] += wh
    d[:-1, :] += wv
    d[1:, :] += wv
    d[d == 0] = 1
    return d


def _sparse_laplacian(wh: np.ndarray, wv: np.ndarray, inside: np.ndarray | None = None):
    """The weighted graph Laplacian of edge weights wh (H, W-1), wv (H-1, W) as a sparse
    float64 matrix over the pixels `inside` (H, W; None: all), rows first."""
    import scipy.sparse

    h, w = wv.shape[0] + 1, wh.shape[1] + 1
    index = np.full((h, w), -1, np.int64)
    if inside is None:
        index[...] = np.arange(h * w).reshape(h, w)
    else:
        index[inside] = np.arange(int(inside.sum()))
    count = int(index.max()) + 1
    first, second, weight = [], [], []
    for a, b, edge in ((index[:, :-1], index[:, 1:], wh), (index[:-1, :], index[1:, :], wv)):
        used = (a >= 0) & (b >= 0) & (edge > 0)
        first.append(a[used])
        second.append(b[used])
        weight.append(edge[used].astype(np.float64))
    adjacency = scipy.sparse.coo_matrix(
        (np.concatenate(weight), (np.concatenate(first), np.concatenate(second))),
        shape=(count, count))
    adjacency = (adjacency + adjacency.T).tocsr()
    return scipy.sparse.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency


class _Level:
    """One grid of the multigrid hierarchy: its edge weights (on the finest grid the mask's
    edges, found from the mask as needed), its diagonal (uint8 on the finest grid, at most 4;
    1 where a pixel has no edge), its work array and, on the coarse grids, the restricted
    residual it is given and its correction x."""

    def __init__(self, wh: np.ndarray | None, wv: np.ndarray | None,
                 mask: np.ndarray | None = None) -> None:
        self.wh, self.wv, self.mask = wh, wv, mask
        fine = wh is None
        self.degree = _degree(*(_mask_edges(mask) if fine else (wh, wv)),
                              np.uint8 if fine else np.float32)
        self.shape = self.degree.shape
        self.work = np.empty(self.shape, np.float32)
        self.x: np.ndarray | None = None
        self.work_in: np.ndarray | None = None

    def weights(self) -> tuple[np.ndarray, np.ndarray]:
        return (self.wh, self.wv) if self.wh is not None else _mask_edges(self.mask)

    def apply(self, z: np.ndarray, out: np.ndarray) -> np.ndarray:
        return _apply_laplacian(z, self.wh, self.wv, out, self.mask)

    def coarser(self) -> _Level:
        """The Galerkin coarse grid of 2 x 2 aggregates (piecewise-constant prolongation P,
        A_c = P^T A P): a graph Laplacian whose edge weights sum the fine edges between two
        aggregates."""
        h, w = self.shape
        hc, wc = -(-h // 2), -(-w // 2)
        fine_h, fine_v = self.weights()
        wh = np.zeros((2 * hc, 2 * wc - 1), np.float32)
        wh[:h, : w - 1] = fine_h
        wv = np.zeros((2 * hc - 1, 2 * wc), np.float32)
        wv[: h - 1, :w] = fine_v
        del fine_h, fine_v
        level = _Level(wh[:, 1::2].reshape(hc, 2, wc - 1).sum(axis=1),
                       wv[1::2].reshape(hc - 1, wc, 2).sum(axis=2))
        level.x = np.empty(level.shape, np.float32)
        level.work_in = np.empty(level.shape, np.float32)
        return level

    def restrict(self, r: np.ndarray, out: np.ndarray) -> np.ndarray:
        """out = P^T r: the sums over the 2 x 2 aggregates (the last row or column of an odd
        grid is an aggregate of its own)."""
        out[...] = 0.0
        for i in (0, 1):
            for j in (0, 1):
                part = r[i::2, j::2]
                out[: part.shape[0], : part.shape[1]] += part
        return out

    def prolong_add(self, coarse: np.ndarray, out: np.ndarray) -> None:
        """out += P coarse (each pixel its aggregate's value)."""
        for i in (0, 1):
            for j in (0, 1):
                part = out[i::2, j::2]
                part += coarse[: part.shape[0], : part.shape[1]]


SMOOTHING = 2  # weighted-Jacobi sweeps before and after each coarse correction
JACOBI_WEIGHT = np.float32(2.0 / 3.0)
COARSEST = 4096  # pixels: the grid solved directly
# The coarse correction's over-scaling: a piecewise-constant prolongation makes the coarse grid
# too stiff for a smooth error, by about 2 in 2D (Braess 1995, "Towards algebraic multigrid
# for elliptic problems of second order", Computing 55, who uses 1.8). Measured on a masked
# 18 MP relief: 47 V-cycles at 1.0, 8 at 1.8. On one-pixel-wide parts of a mask (a chain, a
# 1D problem) it over-corrects and the V-cycle stops being positive definite: the residual
# grows again after 5 cycles; the solve then restarts with no over-scaling (SAFE_CORRECTION:
# 28 cycles there).
CORRECTION = np.float32(1.8)
SAFE_CORRECTION = np.float32(1.0)
DIVERGED = 2.0  # the residual this many times its smallest so far: the restart


class _Multigrid:
    """A symmetric V-cycle (weighted Jacobi, 2 x 2 aggregation, a direct solve on the
    coarsest grid) as the preconditioner of the masked Laplacian's conjugate gradients.
    Unsmoothed aggregation (Vanek, Mandel, Brezina 1996; Notay 2010, "An aggregation-based
    algebraic multigrid method", ETNA 37) keeps every coarse grid a graph Laplacian on the
    same regular layout, so all levels stay matrix-free numpy over H x W arrays; the V-cycle
    is only an approximate inverse, which conjugate gradients corrects."""

    def __init__(self, mask: np.ndarray) -> None:
        self.correction = CORRECTION
        self.levels = [_Level(None, None, mask)]
        while self.levels[-1].degree.size > COARSEST and min(self.levels[-1].shape) > 2:
            self.levels.append(self.levels[-1].coarser())
        import scipy.sparse.linalg

        lap = _sparse_laplacian(*self.levels[-1].weights())
        ridge = 1e-6 * max(float(lap.diagonal().max()), 1.0)  # fixes each component's offset
        self.coarsest = scipy.sparse.linalg.factorized(
            (lap + ridge * scipy.sparse.identity(lap.shape[0])).tocsc())

    def solve(self, r: np.ndarray, out: np.ndarray, depth: int = 0) -> np.ndarray:
        """out = V-cycle(r) at level `depth`."""
        level = self.levels[depth]
        if depth == len(self.levels) - 1:
            out[...] = self.coarsest(r.ravel().astype(np.float64)).reshape(level.shape)
            return out
        np.divide(r, level.degree, out=out)
        out *= JACOBI_WEIGHT
        self._sweeps(level, r, out, SMOOTHING - 1)
        level.apply(out, level.work)
        np.subtract(r, level.work, out=level.work)
        coarse = self.levels[depth + 1]
        self.solve(level.restrict(level.work, coarse.work_in), coarse.x, depth + 1)
        coarse.x *= self.correction
        level.prolong_add(coarse.x, out)
        self._sweeps(level, r, out, SMOOTHING)
        return out

    @staticmethod
    def _sweeps(level: _Level, r: np.ndarray, x: np.ndarray, count: int) -> None:
        for _ in range(count):
            level.apply(x, level.work)
            np.subtract(r, level.work, out=level.work)
            level.work /= level.degree
            level.work *= JACOBI_WEIGHT
            x += level.work


def _integrate_cg(p: np.ndarray, q: np.ndarray, mask: np.ndarray,
                  initial: np.ndarray | None = None, tol: float = 1e-5,
                  max_iter: int = 500, overwrite: bool = False) -> np.ndarray:
    """Conjugate gradients on L z = D^T d preconditioned by a multigrid V-cycle
    (_Multigrid), started from `initial` (used in place) or else the full-frame DCT solution
    of the masked gradients; with `overwrite` (float32 p, q) their memory holds the residual
    and the preconditioned residual."""
    if initial is None:
        z = integrate_dct(p * mask, q * mask)
    else:
        z = initial if initial.dtype == np.float32 else initial.astype(np.float32)
    overwrite = overwrite and p.dtype == q.dtype == np.float32
    r = _masked_rhs(p, q, mask, p if overwrite else None)
    norm_b = float(np.linalg.norm(r)) or 1.0
    z *= mask
    grid = _Multigrid(mask)
    r -= grid.levels[0].apply(z, grid.levels[0].work)
    r *= mask
    y = q if overwrite else np.empty(mask.shape, np.float32)
    direction = np.empty(mask.shape, np.float32)
    left = max_iter
    while left > 0:
        used, diverged = _pcg(grid, z, r, direction, y, tol * norm_b, left)
        left -= used
        if not diverged or grid.correction == SAFE_CORRECTION:
            break
        grid.correction = SAFE_CORRECTION
    return z


def _pcg(grid: _Multigrid, z: np.ndarray, r: np.ndarray, direction: np.ndarray,
         y: np.ndarray, tol: float, max_iter: int) -> tuple[int, bool]:
    """Preconditioned conjugate gradients from z (residual r, both updated in place) until
    |r| <= tol or max_iter steps; returns the steps taken and whether the residual grew to
    DIVERGED times its smallest (the preconditioner is not positive definite here)."""
    fine = grid.levels[0]
    a_dir = fine.work  # L times the direction; the V-cycle's scratch once it is used
    grid.solve(r, direction)
    ry = float(np.vdot(r, direction))
    least = np.inf
    for step in range(max_iter):
        norm = np.sqrt(max(float(np.vdot(r, r)), 0.0))
        if norm <= tol:
            return step, False
        if norm > DIVERGED * least:
            return step, True
        least = min(least, norm)
        fine.apply(direction, a_dir)
        curvature = float(np.vdot(direction, a_dir))
        if not curvature > 0:  # a direction in the null space: the V-cycle went astray
            return step, True
        alpha = ry / curvature
        np.multiply(direction, np.float32(alpha), out=y)
        z += y
        np.multiply(a_dir, np.float32(alpha), out=y)
        r -= y
        grid.solve(r, y)
        ry_new = float(np.vdot(r, y))
        if not ry_new > 0:  # the preconditioned residual vanished or turned: start again
            return step + 1, True
        direction *= np.float32(ry_new / ry)
        direction += y
        ry = ry_new
    return max_iter, False


def integrate(p: np.ndarray, q: np.ndarray, mask: np.ndarray,
              direct_limit: int = DIRECT_LIMIT, initial: np.ndarray | None = None,
              overwrite: bool = False) -> np.ndarray:
    """Depths from gradients over `mask` (all-true: DCT), mean zero over the mask, 0 outside;
    `initial` (a close guess, e.g. an upsampled coarse solution) starts the iterative solve.
    With `overwrite` the iterative solve may use p and q as its work space (scipy's
    overwrite_* convention): two H x W arrays less at its peak."""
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
        z = _integrate_cg(p, q, mask, initial, overwrite=overwrite)
    z = z.astype(np.float32, copy=False)
    z -= np.float32(z[mask].mean())
    z[~mask] = 0.0
    return z
