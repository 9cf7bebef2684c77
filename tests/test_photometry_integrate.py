"""Depth from normals: DCT over the full frame, sparse and conjugate-gradient solves on masks."""

from __future__ import annotations

import numpy as np
import pytest

from smartflash.pipeline.photometry.integrate import (
    _apply_laplacian,
    _integrate_cg,
    _Level,
    _sparse_laplacian,
    integrate,
    normals_to_gradients,
)


def _surface(h: int, w: int):
    """z (depth, forward) = smooth bumps; its unit normals in the photometric frame."""
    v, u = np.mgrid[0:h, 0:w].astype(float)
    z = 8 * np.exp(-((u - 0.4 * w) ** 2 + (v - 0.5 * h) ** 2) / (2 * (0.15 * w) ** 2)) \
        - 5 * np.exp(-((u - 0.75 * w) ** 2 + (v - 0.3 * h) ** 2) / (2 * (0.1 * w) ** 2))
    dz_du = np.gradient(z, axis=1)
    dz_dv = np.gradient(z, axis=0)
    # Height toward the camera is -z; rows go down while y goes up.
    n = np.dstack([dz_du, -dz_dv, np.ones_like(z)])
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return z, n


def _rms_error(est, truth, mask):
    t = truth[mask] - truth[mask].mean()
    return float(np.sqrt(np.mean((est[mask] - t) ** 2)))


def test_gradients_follow_the_frame_conventions():
    n = np.zeros((1, 1, 3))
    n[0, 0] = [0.6, 0.0, 0.8]  # faces right: depth grows to the right
    p, q = normals_to_gradients(n, np.ones((1, 1), bool))
    assert p[0, 0] == pytest.approx(0.75) and q[0, 0] == 0
    n[0, 0] = [0.0, 0.6, 0.8]  # faces up: depth grows downward in the image
    p, q = normals_to_gradients(n, np.ones((1, 1), bool))
    assert q[0, 0] == pytest.approx(-0.75)


def test_dct_recovers_a_full_frame_surface():
    z, n = _surface(90, 120)
    full = np.ones(z.shape, bool)
    p, q = normals_to_gradients(n.astype(np.float32), full)
    est = integrate(p, q, full)
    assert abs(est.mean()) < 1e-3
    assert _rms_error(est, z, full) < 0.02 * np.ptp(z)


@pytest.mark.parametrize("direct_limit", [10**9, 0])  # sparse direct, then float32 CG
def test_masked_solves_recover_the_surface(direct_limit):
    z, n = _surface(90, 120)
    v, u = np.mgrid[0:90, 0:120]
    mask = ((u - 60) ** 2 / 50**2 + (v - 45) ** 2 / 38**2) < 1
    mask[40:50, 20:40] = False  # a hole
    p, q = normals_to_gradients(n.astype(np.float32), mask)
    est = integrate(p, q, mask, direct_limit=direct_limit)
    assert np.all(est[~mask] == 0)
    assert _rms_error(est, z, mask) < 0.02 * np.ptp(z)


def test_two_components_each_get_their_own_offset():
    z, n = _surface(60, 80)
    mask = np.zeros(z.shape, bool)
    mask[5:55, 5:35] = True
    mask[5:55, 45:75] = True
    p, q = normals_to_gradients(n.astype(np.float32), mask)
    est = integrate(p, q, mask)
    for part in (np.s_[5:55, 5:35], np.s_[5:55, 45:75]):
        e, t = est[part], z[part]
        assert np.allclose(e - e.mean(), t - t.mean(), atol=0.05 * np.ptp(z))


def _masked_problem(h: int, w: int):
    z, n = _surface(h, w)
    v, u = np.mgrid[0:h, 0:w]
    mask = ((u - w / 2) ** 2 / (0.42 * w) ** 2 + (v - h / 2) ** 2 / (0.42 * h) ** 2) < 1
    mask[h // 3: h // 2, w // 5: w // 3] = False  # a hole
    mask[: h // 6, : w // 6] = True  # a second component
    p, q = normals_to_gradients(n.astype(np.float32), mask)
    return p, q, mask


def test_the_banded_laplacian_is_the_sparse_one():
    rng = np.random.default_rng(1)
    h, w = 300, 70  # more rows than a band, not a multiple of it
    wh = rng.integers(0, 5, (h, w - 1)).astype(np.float32)
    wv = rng.integers(0, 5, (h - 1, w)).astype(np.float32)
    z = rng.normal(size=(h, w)).astype(np.float32)
    out = _apply_laplacian(z, wh, wv, np.empty((h, w), np.float32))
    reference = (_sparse_laplacian(wh, wv) @ z.ravel().astype(np.float64)).reshape(h, w)
    assert np.allclose(out, reference, atol=1e-4)


@pytest.mark.parametrize("shape", [(7, 9), (8, 6)])
def test_restriction_is_the_prolongations_adjoint(shape):
    rng = np.random.default_rng(2)
    level = _Level(np.ones((shape[0], shape[1] - 1), np.float32),
                   np.ones((shape[0] - 1, shape[1]), np.float32))
    coarse = level.coarser()
    r = rng.normal(size=shape).astype(np.float32)
    c = rng.normal(size=coarse.shape).astype(np.float32)
    pc = np.zeros(shape, np.float32)
    level.prolong_add(c, pc)
    restricted = level.restrict(r, np.empty(coarse.shape, np.float32))
    assert np.vdot(restricted, c) == pytest.approx(np.vdot(r, pc), rel=1e-5)
    # the Galerkin coarse grid: P^T L P equals the coarse Laplacian
    lp = _apply_laplacian(pc, level.wh, level.wv, np.empty(shape, np.float32))
    galerkin = level.restrict(lp, np.empty(coarse.shape, np.float32))
    assert np.allclose(galerkin, coarse.apply(c, np.empty(coarse.shape, np.float32)),
                       atol=1e-4)


def test_multigrid_conjugate_gradients_converge_in_a_few_cycles():
    """The V-cycle preconditioner: 8 cycles reach the sparse direct solution (Jacobi
    preconditioning needed 251 iterations for a 1 MP disc, minutes at 18 MP)."""
    from scipy.ndimage import label

    p, q, mask = _masked_problem(301, 447)
    direct = integrate(p, q, mask)
    z = _integrate_cg(p, q, mask, max_iter=8)
    parts, count = label(mask)
    assert count == 2
    for k in (1, 2):  # each component has an offset of its own
        part = parts == k
        e = z[part] - z[part].mean() - (direct[part] - direct[part].mean())
        assert np.sqrt(np.mean(e ** 2)) < 1e-3 * np.ptp(direct[mask])


def test_overwriting_the_gradients_gives_the_same_depth():
    p, q, mask = _masked_problem(120, 160)
    kept = integrate(p, q, mask, direct_limit=0)
    assert np.array_equal(integrate(p.copy(), q.copy(), mask, direct_limit=0, overwrite=True),
                          kept)


def test_a_one_pixel_wide_mask_converges_too():
    """On a chain of pixels the over-scaled coarse correction is not positive definite (the
    residual grew again after 5 cycles; here a zero curvature stopped the solve with a
    ZeroDivisionError): the solve restarts without it and converges (20 cycles measured)."""
    rng = np.random.default_rng(4)
    p = rng.normal(0, 0.3, (900, 1300)).astype(np.float32)
    q = rng.normal(0, 0.3, (900, 1300)).astype(np.float32)
    mask = np.zeros(p.shape, bool)
    mask[450, 1:-1] = True
    mask[10:30, 10:40] = True  # and a patch
    direct = integrate(p, q, mask)
    z = integrate(p, q, mask, direct_limit=0)
    line = np.s_[450, 1:-1]
    e = z[line] - z[line].mean() - (direct[line] - direct[line].mean())
    assert np.sqrt(np.mean(e ** 2)) < 1e-3 * np.ptp(direct[line])
