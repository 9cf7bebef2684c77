"""Accuracy of the solvers on independent forward renders (tests/test_photometry_scenes.py)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from test_photometry_scenes import angular_error_deg, render, ring_lights, sphere, write_folder

from smartflash.core.errors import Cancelled
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.robust import RobustOptions
from smartflash.pipeline.photometry.solve import PatternSolver, fit_samples

SIZE = 160


def _solve(folder, **kwargs):
    result = solve_folder(folder, **kwargs)
    normal = np.load(result.files["normal"])
    return result, normal


@pytest.mark.parametrize("kind", ["png16", "jpg"])
def test_ls_lambertian_sphere_with_noise_under_half_a_degree(tmp_path, kind):
    normal, inside, _ = sphere(SIZE)
    lights = ring_lights(8, 40.0)
    images = render(normal, inside, lights, albedo=0.75, noise=0.003, seed=1)
    folder = write_folder(tmp_path / "in", images, lights, kind)
    result, est = _solve(folder, method="ls")
    albedo = np.load(result.files["albedo"])
    # Rim pixels see fewer than 3 lit samples; judge where at least 3 lights reach.
    valid = inside & (np.sum(normal @ lights.T > 0.05, axis=-1) >= 3)
    err = angular_error_deg(est, normal, valid)
    assert err.mean() <= 0.5, err.mean()
    assert abs(np.median(albedo[valid]) - 0.75) < 0.01
    assert np.all(est[~result_mask(result, inside)] == 0)


def result_mask(result, inside):
    inliers = np.load(result.files["inliers"])
    return inliers >= 3


def test_ls_excludes_saturated_samples(tmp_path):
    normal, inside, _ = sphere(96)
    lights = ring_lights(8, 50.0)
    images = render(normal, inside, lights, albedo=1.3)  # clipped at 1: saturated
    folder = write_folder(tmp_path / "in", images, lights)
    result, est = _solve(folder)
    inliers = np.load(result.files["inliers"])
    core = inside & (inliers >= 3)
    assert inliers[inside].min() < 8  # some samples were flagged
    assert angular_error_deg(est, normal, core).mean() < 0.3


def test_robust_halves_ls_error_with_highlights_and_cast_shadows(tmp_path):
    normal, inside, points = sphere(SIZE)
    lights = ring_lights(8, 40.0)
    occluder = (np.array([0.55 * SIZE, 0.0, 0.9 * SIZE]), 0.18 * SIZE)
    images = render(normal, inside, lights, albedo=0.5, specular=0.45, shininess=40,
                    occluder=occluder, points=points, bounce=0.15, noise=0.002, seed=3)
    folder = write_folder(tmp_path / "in", images, lights)
    _, est_ls = _solve(folder, method="ls", out_dir=tmp_path / "ls")
    res_rb, est_rb = _solve(folder, method="robust", out_dir=tmp_path / "rb")
    valid = inside & (np.sum(normal @ lights.T > 0.05, axis=-1) >= 4)
    err_ls = angular_error_deg(est_ls, normal, valid).mean()
    err_rb = angular_error_deg(est_rb, normal, valid).mean()
    assert err_ls > 1.0  # the corruption matters
    assert err_rb <= 0.5 * err_ls, (err_ls, err_rb)
    assert np.load(res_rb.files["inliers"])[valid].min() >= 3


@pytest.mark.parametrize("lobe", [[3], [2, 3, 4], [1, 2, 3]])
def test_robust_drops_a_broad_highlight_and_a_cast_shadow(lobe):
    """Up to three of eight samples raised at once (a broad lobe), and a fourth in shadow."""
    lights = ring_lights(8, 45.0)
    n = np.array([0.2, -0.1, 1.0])
    n /= np.linalg.norm(n)
    clean = 0.6 * lights @ n
    corrupted = clean.copy()
    corrupted[lobe] += np.linspace(0.4, 0.15, len(lobe))
    shadowed = corrupted.copy()
    shadowed[6] = 0.03 * clean[6]
    samples = np.stack([clean, corrupted, shadowed], axis=1)
    lum = np.round(samples * 65535).astype(np.uint16)
    codes = np.full(3, 255, np.uint8)
    g, rss, kept, _ = fit_samples(lum, codes, "robust", PatternSolver(lights),
                                  RobustOptions(), 0.05)
    dropped = sum(1 << k for k in lobe)
    assert kept.tolist() == [255, 255 & ~dropped, 255 & ~dropped & ~(1 << 6)]
    assert np.allclose(g, 0.6 * n[:, None], atol=2e-4)
    g_ls, *_ = fit_samples(lum, codes, "ls", PatternSolver(lights), RobustOptions(), 0.05)
    assert np.degrees(np.arccos(g_ls[:, 2] @ n / np.linalg.norm(g_ls[:, 2]))) > 2.0


def test_pattern_solver_matches_per_pixel_lstsq():
    rng = np.random.default_rng(0)
    lights = ring_lights(8, 35.0)
    samples = rng.uniform(0, 1, (8, 50)).astype(np.float32)
    codes = rng.integers(0, 256, 50).astype(np.uint8)
    g, rss = PatternSolver(lights).solve(samples, codes)
    for j in range(50):
        used = [k for k in range(8) if codes[j] >> k & 1]
        if len(used) < 3:
            assert np.all(g[:, j] == 0)
            continue
        ref, res, *_ = np.linalg.lstsq(lights[used], samples[used, j], rcond=None)
        assert np.allclose(g[:, j], ref, atol=1e-5)
        if len(used) > 3:
            assert np.isclose(rss[j], res[0], atol=1e-5)


def test_progress_reaches_one_and_cancel_stops(tmp_path):
    normal, inside, _ = sphere(64)
    lights = ring_lights()
    folder = write_folder(tmp_path / "in", render(normal, inside, lights), lights)
    seen = []
    solve_folder(folder, progress=lambda f, m: seen.append(f))
    assert seen[-1] == 1.0 and all(b >= a for a, b in zip(seen, seen[1:], strict=False))
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(Cancelled):
        solve_folder(folder, out_dir=tmp_path / "never", cancel=cancel)
    assert not (tmp_path / "never").exists()
