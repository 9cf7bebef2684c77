"""Relative LED gains from the board's white paper lit by each LED (rendered, exact truth)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from smartflash.pipeline.calibration.board import BoardSpec
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.gains import calibrate_gains
from smartflash.pipeline.calibration.intrinsics import Intrinsics
from smartflash.sim.calibration_scenes import render_gain_session


@pytest.fixture(scope="module")
def gain_session(tmp_path_factory):
    out = render_gain_session(tmp_path_factory.mktemp("gains"), size=(480, 320), seed=4)
    truth = json.loads((out / "rig.json").read_text())
    return out, truth


def _truth(truth):
    positions = np.array([led["position_mm"] for led in truth["leds"]])
    gains = np.array([led["gain"] for led in truth["leds"]])
    return positions, gains / gains.mean(), Intrinsics(np.array(truth["K"]),
                                                        np.array(truth["dist"]), (480, 320))


def test_gains_within_one_percent_with_position_errors(gain_session):
    out, truth = gain_session
    positions, gains, intr = _truth(truth)
    assert np.ptp(gains) > 0.1                        # the rig's LEDs really differ
    noisy = positions + np.random.default_rng(1).normal(0.0, 1.0, positions.shape)
    estimate = calibrate_gains(out, noisy, intr, BoardSpec())
    assert estimate.mean() == pytest.approx(1.0)
    assert np.abs(estimate / gains - 1).max() < 0.01


def test_dark_led_frame_is_named(gain_session, tmp_path):
    out, truth = gain_session
    positions, _, intr = _truth(truth)
    folder = shutil.copytree(out, tmp_path / "gains")
    shutil.copy(folder / "ambient.jpg", folder / "6.jpg")
    with pytest.raises(CalibrationError, match="LED 6: .*6.jpg is not brighter"):
        calibrate_gains(folder, positions, intr, BoardSpec())
