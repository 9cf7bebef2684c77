"""Each LED's beam (axis, mu) and gain from the white card lit by each LED, on twin renders
with real beams (mu from a viewing angle with a spread, axes 4 deg off their aim) and lens
vignetting, compared with the twin's exact truth."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass

import numpy as np
import pytest

from smartflash.core.rigfile import load_rig, mu_from_viewing_angle, save_rig
from smartflash.pipeline.calibration.beams import (
    assume_nominal_beams,
    calibrate_beams,
    tangent_basis,
)
from smartflash.pipeline.calibration.board import BoardSpec
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.intrinsics import Intrinsics
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.sim.calibration_scenes import SessionSpec, render_gain_session
from smartflash.sim.camera_model import CameraModel
from smartflash.sim.session import render_session
from smartflash.sim.simrig import SimRig

SIZE = (480, 320)


def _render(folder, viewing_angle_deg=70.0, distance_mm=320.0, seed=4):
    camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(*SIZE)
    spec = SessionSpec(camera=camera, rig=SimRig.ring(viewing_angle_deg=viewing_angle_deg,
                                                      axis_error_deg=4.0, seed=seed))
    out = render_gain_session(folder, size=SIZE, seed=seed, spec=spec, distance_mm=distance_mm)
    return out, json.loads((out / "rig.json").read_text())


@pytest.fixture(scope="module")
def card(tmp_path_factory):
    return _render(tmp_path_factory.mktemp("card"))


def _truth(truth):
    positions = np.array([led["position_mm"] for led in truth["leds"]])
    axes = np.array([led["axis"] for led in truth["leds"]])
    mu = np.array([led["mu"] for led in truth["leds"]])
    gains = np.array([led["gain"] for led in truth["leds"]])
    intr = Intrinsics(np.array(truth["K"]), np.array(truth["dist"]), SIZE)
    return positions, axes, mu, gains / gains.mean(), intr


def _errors(fit, axes, mu, gains):
    axis_deg = np.degrees(np.arccos(np.clip(np.sum(fit.axes * axes, axis=1), -1, 1)))
    return axis_deg, np.abs(fit.mu / mu - 1), np.abs(fit.gains / gains - 1)


def test_axes_mu_and_gains_within_the_targets_despite_vignetting(card):
    out, truth = card
    positions, axes, mu, gains, intr = _truth(truth)
    assert np.ptp(gains) > 0.1 and np.ptp(mu) > 0.2            # the LEDs really differ
    assert truth["simulated"]["vignetting"]["natural_cos4"]      # and the lens vignettes
    # positions as the mirror calibration leaves them (~0.5 mm off)
    noisy = positions + np.random.default_rng(1).normal(0.0, 0.5, positions.shape)
    fit = calibrate_beams(out, noisy, intr, BoardSpec(), mu_start=mu_from_viewing_angle(70.0))
    axis_deg, mu_err, gain_err = _errors(fit, axes, mu, gains)
    assert axis_deg.max() < 1.0, axis_deg
    assert mu_err.max() < 0.10, mu_err
    assert gain_err.max() < 0.02, gain_err
    assert fit.gains.mean() == pytest.approx(1.0)
    # the nominal aim is 4 deg off: the fit found it, and says so in its offsets
    nominal = (np.array([0.0, 0.0, 300.0]) - noisy)
    nominal /= np.linalg.norm(nominal, axis=1, keepdims=True)
    tilt = np.degrees(np.arccos(np.sum(fit.axes * nominal, axis=1)))
    np.testing.assert_allclose(np.hypot(*fit.aim_offset_deg.T), tilt, atol=0.05)
    assert np.all(np.abs(tilt - 4.0) < 1.0)
    # a good model: residual about the pixel noise, no structure, no flat field needed
    assert fit.residual.max() < 0.03 and fit.smooth_residual.max() < 0.005
    assert fit.flat_field is None and fit.coverage == 1.0
    assert np.all(fit.mu_sigma < 0.05 * fit.mu) and np.all(fit.axis_sigma_deg < 0.3)


def test_the_ring_s_common_beam_is_the_weak_direction_and_is_reported(card):
    """The ratios fix the differences between the LEDs far better than the ring's common
    tilt and mean mu (which scale all LEDs at a card point alike, as vignetting does): the
    axis errors split into a common tilt within its reported sigma and differences of a
    fraction of it; the same for mu."""
    out, truth = card
    positions, axes, mu, _, intr = _truth(truth)
    fit = calibrate_beams(out, positions, intr, BoardSpec(), mu_start=mu_from_viewing_angle(70.0))
    e1, e2 = tangent_basis(axes)
    offsets = np.degrees(np.stack([np.sum(fit.axes * e1, axis=1),
                                   np.sum(fit.axes * e2, axis=1)], axis=1))
    common = offsets.mean(axis=0)
    sigma = fit.extra["common_aim_sigma_deg"]
    assert 0.1 < sigma < 0.5 and np.hypot(*common) < 2.0 * sigma, (common, sigma)
    # measured: common 0.30 deg (sigma 0.26), differences 0.15 deg at most (0.07 when the
    # twin exposed "1/25" as 0.04 s, not its APEX 2^(-14/3) s: 1.6 % less light)
    assert np.hypot(*(offsets - common).T).max() < 0.65 * sigma
    mu_error = fit.mu / mu - 1.0
    assert abs(mu_error.mean()) < 2.0 * fit.extra["mean_mu_sigma"]
    assert np.abs(mu_error - mu_error.mean()).max() < 0.5 * fit.extra["mean_mu_sigma"]
    # the fitted common offset is the mean of the LEDs' own offsets from the nominal aim
    np.testing.assert_allclose(fit.extra["common_aim_offset_deg"],
                               fit.aim_offset_deg.mean(axis=0), atol=0.01)
    assert {"common_aim_sigma_deg", "mean_mu_sigma"} <= set(fit.summary())


def test_fit_is_written_into_the_calibration(card, tmp_path):
    out, truth = card
    positions, axes, mu, gains, intr = _truth(truth)
    fit = calibrate_beams(out, positions, intr, BoardSpec())
    rig = load_rig(out / "rig.json")
    assume_nominal_beams(rig, (0.0, 0.0, 300.0), 3.5)
    assert rig.extra["emission"]["assumed"]
    fit.apply(rig, str(out))
    assert "emission" not in rig.extra and rig.extra["gains_measured"]
    assert rig.extra["beams"]["session"] == str(out)
    for k, led in enumerate(rig.leds):
        assert led.mu == pytest.approx(fit.mu[k]) and led.gain == pytest.approx(fit.gains[k])
        np.testing.assert_allclose(led.axis, fit.axes[k])
        assert set(led.extra) >= {"aim_offset_deg", "mu_sigma", "axis_sigma_deg",
                                  "beam_residual"}


@pytest.mark.slow
def test_narrow_30_degree_leds_are_calibrated_too(tmp_path):
    out, truth = _render(tmp_path / "narrow", viewing_angle_deg=30.0, seed=5)
    positions, axes, mu, gains, intr = _truth(truth)
    assert np.all(np.abs(mu - 20.0) < 5.0)           # 27-33 deg
    # even from the 70 deg LED's mu: the card holds enough of the narrow beam
    fit = calibrate_beams(out, positions, intr, BoardSpec(), mu_start=3.5)
    axis_deg, mu_err, gain_err = _errors(fit, axes, mu, gains)
    assert axis_deg.max() < 1.0 and mu_err.max() < 0.10 and gain_err.max() < 0.02


def test_a_card_that_covers_too_little_of_the_field_is_refused(tmp_path):
    out, truth = _render(tmp_path / "far", distance_mm=650.0)
    positions, _, _, _, intr = _truth(truth)
    with pytest.raises(CalibrationError, match=r"ambient.jpg: the white card, lit by every "
                       r"LED, reaches only \d+% of the field .*fills the frame"):
        calibrate_beams(out, positions, intr, BoardSpec())


def test_dark_led_frame_is_named(card, tmp_path):
    out, truth = card
    positions, _, _, _, intr = _truth(truth)
    folder = shutil.copytree(out, tmp_path / "gains")
    shutil.copy(folder / "ambient.jpg", folder / "6.jpg")
    with pytest.raises(CalibrationError, match="LED 6: .*6.jpg is not brighter"):
        calibrate_beams(folder, positions, intr, BoardSpec())


@dataclass(frozen=True)
class LobedRig(SimRig):
    """LEDs whose beam is not cos^mu: a 15 % ring-shaped lobe 18 deg off the axis (a lens
    that concentrates light there, as some 5 mm LEDs' do)."""

    def emission(self, led, directions):
        c = np.clip(np.einsum("...i,i->...", directions, self.axes[led]), 0.0, 1.0)
        theta = np.degrees(np.arccos(c))
        return c ** self.mu[led] * (1.0 + 0.15 * np.exp(-((theta - 18.0) / 6.0) ** 2))


@pytest.mark.slow
def test_a_beam_that_is_not_cos_mu_gets_a_flat_field_the_solver_applies(tmp_path):
    rig = LobedRig.ring(seed=4)
    camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(*SIZE)
    card = render_gain_session(tmp_path / "card", size=SIZE, seed=4,
                               spec=SessionSpec(camera=camera, rig=rig))
    truth = json.loads((card / "rig.json").read_text())
    fit = calibrate_beams(card, rig.positions_mm, _truth(truth)[4], BoardSpec())
    # the residual shows structure the model cannot take: a flat field is stored
    assert fit.smooth_residual.max() > 0.01 and fit.flat_field is not None
    assert len(fit.flat_field) == 8 and np.ptp(fit.flat_field[0]["log_gain"]) > 0.02
    sphere = render_session(tmp_path / "sphere", "sphere", size=(324, 216),
                            image_format="linear", seed=4, rig=rig, noise=False)
    gt = np.load(sphere / "gt_normal.npy")
    errors = {}
    for name in ("model", "flat field"):
        calibration = load_rig(sphere / "rig.json")
        fit.apply(calibration, str(card))
        if name == "model":
            for led in calibration.leds:
                del led.extra["flat_field"]
        path = save_rig(tmp_path / f"{name}.json", calibration)
        result = solve_folder(sphere, tmp_path / name.replace(" ", "-"), method="near",
                              calibration=path)
        solved = (np.load(result.files["inliers"]) >= 3) & np.any(gt != 0, axis=2)
        normal = np.load(result.files["normal"])
        errors[name] = np.degrees(np.arccos(np.clip(np.sum(normal * gt, axis=2), -1, 1))
                                  )[solved].mean()
    # measured 5.6 deg with the fitted cos^mu alone, 3.0 deg with the flat field
    assert errors["flat field"] < 0.7 * errors["model"], errors
