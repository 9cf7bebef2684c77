"""The simulated LED ring: geometry matching the config's conventions, gains, emission, and
its rig.json record."""

from __future__ import annotations

import numpy as np
import pytest

from smartflash.core.config import load_config
from smartflash.core.rigfile import load_rig
from smartflash.sim.camera_model import CameraModel
from smartflash.sim.simrig import SimRig


def test_ring_order_follows_the_config_convention():
    rig = SimRig.ring(count=8, radius_mm=50.0, offset_mm=30.0, working_distance_mm=330.0)
    pos = rig.positions_mm
    np.testing.assert_allclose(np.hypot(pos[:, 0], pos[:, 1]), 50.0)
    np.testing.assert_allclose(pos[:, 2], 30.0)
    # LED 0 at 12 o'clock (image up = -y); clockwise seen from the subject means LED 2 is
    # at the camera's left (-x) and LED 6 at its right.
    np.testing.assert_allclose(pos[0], [0, -50, 30], atol=1e-12)
    np.testing.assert_allclose(pos[2], [-50, 0, 30], atol=1e-12)
    np.testing.assert_allclose(pos[6], [50, 0, 30], atol=1e-12)
    # Axes are unit vectors aimed at the working distance on the optical axis.
    np.testing.assert_allclose(np.linalg.norm(rig.axes, axis=1), 1.0)
    for p, a in zip(pos, rig.axes, strict=True):
        np.testing.assert_allclose(np.cross(a, np.array([0, 0, 330.0]) - p), 0, atol=1e-9)


def test_gains_are_seeded_within_the_spread():
    a, b = SimRig.ring(gain_spread=0.1, seed=7), SimRig.ring(gain_spread=0.1, seed=7)
    assert np.array_equal(a.gains, b.gains)
    assert np.all(np.abs(a.gains - 1) <= 0.1) and np.ptp(a.gains) > 0.05
    assert not np.array_equal(a.gains, SimRig.ring(gain_spread=0.1, seed=8).gains)
    assert np.all(SimRig.ring(gain_spread=0.0).gains == 1.0)


def test_emission_is_cos_to_the_power_mu():
    rig = SimRig.ring(mu=3.0)
    axis = rig.axes[1]
    ortho = np.cross(axis, [1.0, 0, 0])
    ortho /= np.linalg.norm(ortho)
    for angle in (0.0, 20.0, 60.0):
        t = np.radians(angle)
        direction = np.cos(t) * axis + np.sin(t) * ortho
        assert rig.emission(1, direction) == pytest.approx(np.cos(t) ** 3)
    assert rig.emission(1, -axis) == 0.0          # nothing behind the LED


def test_from_config_and_rig_file_round_trip(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text("[rig]\nring_radius_mm = 52.0\nring_offset_mm = 20.0\n")
    config = load_config(path)
    rig = SimRig.from_config(config.rig, count=len(config.leds.pins), mu=1.5)
    assert rig.count == 8 and rig.mu == 1.5
    np.testing.assert_allclose(np.hypot(*rig.positions_mm[:, :2].T), 52.0)
    from_mapping = SimRig.from_config({"ring_radius_mm": 52.0, "ring_offset_mm": 20.0},
                                      mu=1.5)
    np.testing.assert_allclose(from_mapping.positions_mm, rig.positions_mm)
    camera = CameraModel.canon_1200d(k1=-0.05).scaled(648, 432)
    saved = load_rig(rig.save(tmp_path / "rig.json", camera, scene={"name": "x"}))
    np.testing.assert_allclose(saved.K, camera.K)
    np.testing.assert_allclose(saved.dist, camera.dist)
    np.testing.assert_allclose(saved.positions_mm, rig.positions_mm)
    np.testing.assert_allclose(saved.gains, rig.gains)
    assert [led.mu for led in saved.leds] == [1.5] * 8
    np.testing.assert_allclose([led.axis for led in saved.leds], rig.axes)
    assert saved.extra["scene"] == {"name": "x"}
    assert saved.extra["simulated"]["intensity_cd"] == pytest.approx(rig.intensity_cd) == 150.0


def test_bad_rigs_are_refused():
    with pytest.raises(ValueError, match="count >= 1"):
        SimRig.ring(count=0)
    with pytest.raises(ValueError, match="one entry per LED"):
        SimRig(np.zeros((2, 3)), np.ones((2, 3)), np.ones(3))
