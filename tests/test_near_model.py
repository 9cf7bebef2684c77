"""The near-light image model and its pieces, checked against hand computations."""

from __future__ import annotations

import numpy as np
import pytest

from smartflash.core.rigfile import Led, Rig
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.integrate import integrate
from smartflash.pipeline.photometry.near import (
    Camera,
    LedModel,
    light_vectors,
    near_fit,
    perspective_gradients,
)
from smartflash.pipeline.photometry.robust import RobustOptions, solve3


def _leds(mu=0.0):
    positions = np.array([[30.0, 0.0, 0.0], [0.0, -30.0, 0.0], [-30.0, 0.0, 0.0],
                          [0.0, 30.0, 0.0], [21.0, 21.0, -10.0]])
    axes = np.tile([0.0, 0.0, 1.0], (5, 1))
    return LedModel(positions, np.array([1.0, 1.1, 0.9, 1.0, 1.2]), axes, np.full(5, mu))


def test_light_vector_is_gain_falloff_and_direction_in_the_photometric_frame():
    leds = _leds(mu=2.0)
    point = np.array([[10.0], [5.0], [200.0]], np.float32)
    s = light_vectors(point, leds, d0=200.0)
    for k in range(5):
        d = leds.positions[k] - point[:, 0]
        r = np.linalg.norm(d)
        cos_axis = -(d / r) @ leds.axes[k]
        expected = leds.gains[k] * cos_axis**2 * (200.0 / r) ** 2 * (d / r) * [1, -1, -1]
        assert np.allclose(s[k, :, 0], expected, rtol=1e-5)


def test_batched_3x3_solve_matches_numpy():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(20, 3, 3))
    a = m @ m.transpose(0, 2, 1) + 0.1 * np.eye(3)
    b = rng.normal(size=(20, 3))
    packed = np.stack([a[:, 0, 0], a[:, 1, 1], a[:, 2, 2], a[:, 0, 1], a[:, 0, 2], a[:, 1, 2]])
    g, ok = solve3(packed, b.T)
    assert ok.all()
    assert np.allclose(g.T, np.linalg.solve(a, b[..., None])[..., 0], atol=1e-8)


def test_near_fit_recovers_g_and_drops_a_highlight():
    leds = _leds()
    rng = np.random.default_rng(1)
    points = np.stack([rng.uniform(-20, 20, 50), rng.uniform(-20, 20, 50),
                       rng.uniform(180, 220, 50)]).astype(np.float32)
    s = light_vectors(points, leds, 200.0)
    n = np.array([0.1, 0.2, 1.0]) / np.linalg.norm([0.1, 0.2, 1.0])
    g_true = 0.5 * n
    intensities = np.einsum("kim,i->km", s, g_true).astype(np.float32)
    codes = np.full(50, 0b11111, np.uint8)
    g, rss, kept = near_fit(intensities, codes, s, "ls", RobustOptions())
    assert np.allclose(g, g_true[:, None], atol=1e-5) and np.all(rss < 1e-6)
    corrupted = intensities.copy()
    corrupted[2, :10] += 0.3
    g, _, kept = near_fit(corrupted, codes, s, "robust", RobustOptions())
    assert np.all(kept[:10] == 0b11011) and np.all(kept[10:] == 0b11111)
    assert np.allclose(g, g_true[:, None], atol=1e-4)


def test_perspective_gradients_integrate_to_a_tilted_plane():
    K = np.array([[400.0, 0, 79.5], [0, 400.0, 59.5], [0, 0, 1]])
    cam = Camera(K, np.zeros(5))
    h, w = 120, 160
    # Plane z = 300 + 0.2 X - 0.1 Y (camera frame): normal (-0.2, 0.1, 1) up to sign.
    n_cv = np.array([0.2, -0.1, -1.0])
    n_cv /= np.linalg.norm(n_cv)
    normal = np.broadcast_to(n_cv * [1, -1, -1], (h, w, 3)).astype(np.float32)
    mask = np.ones((h, w), bool)
    p, q = perspective_gradients(normal, mask, cam)
    zeta = integrate(p, q, mask)
    rays = np.stack([cam.rays(r, r + 1, w)[:, :] for r in range(h)], axis=1)  # (3, h, w)
    true = 300.0 / (1 - 0.2 * rays[0] + 0.1 * rays[1])
    log_true = np.log(true)
    assert np.allclose(zeta, log_true - log_true.mean(), atol=2e-4)


def test_led_model_from_rig_checks_indices_and_defaults_axes():
    rig = Rig(K=np.eye(3), dist=np.zeros(5),
              leds=[Led(np.array([10.0, 0, 0])), Led(np.array([0, 10.0, 0]), gain=1.5)])
    model = LedModel.from_rig(rig, [1, 0], "rig.json")
    assert np.allclose(model.gains, [1.5, 1.0]) and np.all(model.mu == 0)
    assert np.allclose(model.axes[0], [0, 0, 1])
    with pytest.raises(SolveInputError, match="rig.json: has 2 LEDs but the images use LED 2"):
        LedModel.from_rig(rig, [0, 1, 2], "rig.json")
