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
    rig = SimRig.ring(count=8, radius_mm=50.0, offset_mm=30.0, working_distance_mm=330.0,
                      axis_error_deg=0.0)
    pos = rig.positions_mm
    np.testing.assert_allclose(np.hypot(pos[:, 0], pos[:, 1]), 50.0)
    np.testing.assert_allclose(pos[:, 2], 30.0)
    # LED 0 at 12 o'clock (image up = -y); clockwise seen from the subject means LED 2 is
    # at the camera's left (-x) and LED 6 at its right.
    np.testing.assert_allclose(pos[0], [0, -50, 30], atol=1e-12)
    np.testing.assert_allclose(pos[2], [-50, 0, 30], atol=1e-12)
    np.testing.assert_allclose(pos[6], [50, 0, 30], atol=1e-12)
    # Nominal axes are unit vectors aimed at the working distance on the optical axis.
    np.testing.assert_allclose(np.linalg.norm(rig.axes, axis=1), 1.0)
    for p, a in zip(pos, rig.axes, strict=True):
        np.testing.assert_allclose(np.cross(a, np.array([0, 0, 330.0]) - p), 0, atol=1e-9)


def test_gains_are_seeded_within_the_spread():
    a, b = SimRig.ring(gain_spread=0.1, seed=7), SimRig.ring(gain_spread=0.1, seed=7)
    assert np.array_equal(a.gains, b.gains)
    assert np.all(np.abs(a.gains - 1) <= 0.1) and np.ptp(a.gains) > 0.05
    assert not np.array_equal(a.gains, SimRig.ring(gain_spread=0.1, seed=8).gains)
    assert np.all(SimRig.ring(gain_spread=0.0).gains == 1.0)


def test_axes_are_off_their_nominal_aim_by_the_axis_error():
    nominal = SimRig.ring(axis_error_deg=0.0).axes
    rig = SimRig.ring(axis_error_deg=4.0, seed=5)
    np.testing.assert_allclose(np.linalg.norm(rig.axes, axis=1), 1.0)
    off = np.degrees(np.arccos(np.clip(np.sum(rig.axes * nominal, axis=1), -1, 1)))
    np.testing.assert_allclose(off, 4.0, atol=1e-9)
    # in directions drawn from the seed: not all the same way, and repeatable
    directions = rig.axes - nominal
    assert np.min(directions @ directions.T) < 0
    np.testing.assert_array_equal(rig.axes, SimRig.ring(axis_error_deg=4.0, seed=5).axes)
    assert not np.allclose(rig.axes, SimRig.ring(axis_error_deg=4.0, seed=6).axes)


def test_mu_follows_the_viewing_angle_with_a_spread():
    # half intensity at half the viewing angle: cos^mu(35 deg) = 0.5 for 70 deg
    rig = SimRig.ring(viewing_angle_deg=70.0, viewing_angle_spread_deg=0.0)
    np.testing.assert_allclose(rig.mu, np.log(0.5) / np.log(np.cos(np.radians(35.0))))
    assert rig.mu[0] == pytest.approx(3.47, abs=0.01)
    spread = SimRig.ring(viewing_angle_deg=70.0, viewing_angle_spread_deg=3.0, seed=2)
    half = np.degrees(np.arccos(0.5 ** (1 / spread.mu)))
    assert np.all(np.abs(2 * half - 70.0) <= 3.0 + 1e-9) and np.ptp(half) > 0.5
    narrow = SimRig.ring(viewing_angle_deg=30.0, viewing_angle_spread_deg=0.0)
    assert narrow.mu[0] == pytest.approx(20.0, abs=0.05)
    assert np.all(SimRig.ring(mu=2.0).mu == 2.0)            # one exact mu for all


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
    assert rig.count == 8 and np.all(rig.mu == 1.5)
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
    assert saved.extra["simulated"]["axis_error_deg"] == 4.0
    assert saved.extra["simulated"]["vignetting"]["k1"] == camera.vignetting.k1
    beams = SimRig.ring(seed=3)
    truth = load_rig(beams.save(tmp_path / "beams.json", camera))
    np.testing.assert_allclose([led.mu for led in truth.leds], beams.mu)
    assert np.ptp(beams.mu) > 0


def test_bad_rigs_are_refused():
    with pytest.raises(ValueError, match="count >= 1"):
        SimRig.ring(count=0)
    with pytest.raises(ValueError, match="one entry per LED"):
        SimRig(np.zeros((2, 3)), np.ones((2, 3)), np.ones(3))
