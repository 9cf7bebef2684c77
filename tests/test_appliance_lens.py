"""The guided intrinsics step on the device: board views rendered by the twin, the OLED's
instructions and views to go, a view without the board retaken, intrinsics against the twin's
lens, then the mirror poses."""

from __future__ import annotations

import json

import numpy as np
import pytest
from ledcheck import all_low
from test_appliance_helpers import make_rig, pump

from smartflash.appliance.pages import CHARS, INTRINSICS_PLAN
from smartflash.core.config import load_config

PINS = [27, 17, 22, 23, 4, 14, 15, 18]
VIEWS = 8


def test_every_instruction_fits_a_row():
    assert all(len(row) <= CHARS for pair in INTRINSICS_PLAN for row in pair)
    assert len(INTRINSICS_PLAN) == 10


@pytest.mark.slow
def test_guided_intrinsics_on_the_device(tmp_path, mock_factory):
    path = tmp_path / "lens.toml"
    path.write_text(f"[calibration]\nintrinsics_views = {VIEWS}\n")
    world, appliance = make_rig(tmp_path, mock_factory, config=load_config(path),
                                size=(640, 426))
    ctl = appliance.controller
    intrinsics = world.data_root / "calibration" / "intrinsics.json"
    intrinsics.unlink()                      # a new device: no intrinsics yet
    try:
        ctl.start()
        pump(ctl)
        ctl.post("mode_hold")
        pump(ctl)
        assert ctl.state == "intrinsics_guide"
        assert ctl.last_page.lines[:3] == ["LENS view 1/8", *INTRINSICS_PLAN[0]]
        assert f"SHUTTER ({VIEWS} to go)" in ctl.last_page.lines
        # the object still in front of the camera: no board, that view is asked for again
        ctl.post("shutter")
        pump(ctl)
        assert ctl.state == "error"
        assert " ".join(ctl.last_page.lines[1:3]) == "Board not found in view 1"
        ctl.post("mode_hold")
        pump(ctl)
        assert ctl.state == "intrinsics_guide" and ctl.last_page.lines[0] == "LENS view 1/8"
        for k in range(VIEWS):
            assert ctl.last_page.lines[1:3] == list(INTRINSICS_PLAN[k])
            assert f"SHUTTER ({VIEWS - k} to go)" in ctl.last_page.lines
            world.hold_board()
            ctl.post("shutter")
            pump(ctl, timeout_s=60)
        assert ctl.state == "guiding" and ctl.last_page.lines[0] == "CALIBRATE pose 1/2"
        assert all_low(world.factory, PINS)
        saved = json.loads(intrinsics.read_text())
        true_K = world.object_camera.model.K
        sigma = saved["sigma"]
        K = np.array(saved["K"])
        for name, (row, col) in {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}.items():
            assert abs(K[row, col] - true_K[row, col]) < 3 * sigma[name], name
        assert abs(K[0, 0] / true_K[0, 0] - 1) < 2e-3
        views = sorted(p.name for p in (world.data_root / "calibration-sessions").glob("*/*"))
        assert views == sorted(["view-0", "view-0-retake1",
                                *(f"view-{k}" for k in range(1, VIEWS))])
    finally:
        ctl.shutdown()
        appliance.close()
        world.close()


def test_a_mode_press_at_the_first_pose_calibrates_the_lens_first(tmp_path, mock_factory):
    world, appliance = make_rig(tmp_path, mock_factory)
    ctl = appliance.controller
    try:
        ctl.start()
        pump(ctl)
        ctl.post("mode_hold")
        pump(ctl)
        assert ctl.state == "guiding" and "MODE: lens first" in ctl.last_page.lines
        ctl.post("mode_press")
        pump(ctl)
        assert ctl.state == "intrinsics_guide"
        assert ctl.last_page.lines[0] == "LENS view 1/10"
        ctl.post("mode_hold")
        pump(ctl)
        assert ctl.state == "idle"
    finally:
        ctl.shutdown()
        appliance.close()
        world.close()
