"""Accuracy targets of the LED calibration on renders with exact ground truth: noise-free at a
larger size (positions within 0.5 mm) and a second-surface acrylic mirror with noise."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smartflash.pipeline.calibration.board import BoardSpec
from smartflash.pipeline.calibration.intrinsics import Intrinsics
from smartflash.pipeline.calibration.lights import calibrate_lights
from smartflash.sim.calibration_scenes import Look, Mirror, SessionSpec, render_mirror_session
from smartflash.sim.camera_model import CameraModel
from smartflash.sim.simrig import SimRig

OBJECT_CENTRE = np.array([0.0, 0.0, 400.0])


def _calibrate(out, board: BoardSpec):
    truth = json.loads((out / "rig.json").read_text())
    intr = Intrinsics(np.array(truth["K"]), np.array(truth["dist"]), tuple(truth["image_size"]))
    result = calibrate_lights(sorted(out.glob("pose-*")), intr, board)
    true_pos = np.array([led["position_mm"] for led in truth["leds"]])
    error = np.linalg.norm(result.positions_mm - true_pos, axis=1)

    def unit(v):
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    angle = np.degrees(np.arccos(np.clip(np.sum(unit(result.positions_mm - OBJECT_CENTRE)
                                                * unit(true_pos - OBJECT_CENTRE), 1), -1, 1)))
    return error, angle


@pytest.mark.slow
def test_noise_free_positions_within_half_a_millimetre(tmp_path):
    camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(1296, 864)
    spec = SessionSpec(camera=camera, rig=SimRig.ring(seed=2), noise=False,
                       look=Look(supersample=2))
    out = render_mirror_session(tmp_path, poses=6, views=0, seed=2, spec=spec,
                                image_format="linear")
    error, angle = _calibrate(out, BoardSpec())
    assert error.max() < 0.5
    assert angle.max() < 0.2


def test_second_surface_acrylic_with_noise(tmp_path):
    camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(640, 426)
    spec = SessionSpec(camera=camera, rig=SimRig.ring(seed=7),
                       mirror=Mirror(thickness_mm=3.0, index=1.49), lamp=True,
                       look=Look(glow=0.08, flicker=0.03))
    out = render_mirror_session(tmp_path, poses=6, views=0, seed=7, spec=spec)
    error, angle = _calibrate(out, BoardSpec(mirror_thickness_mm=3.0, mirror_index=1.49))
    assert error.max() < 3.0
    assert angle.max() < 0.2
