"""An LED hidden in one pose (its reflection under the print) and another cut by the window
edge in a second pose, rendered by the twin: both are triangulated from the poses that show
them; an LED left with one usable pose names the pose to retake."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smartflash.pipeline.calibration.board import BoardSpec
from smartflash.pipeline.calibration.errors import LedNotSeenError
from smartflash.pipeline.calibration.intrinsics import Intrinsics
from smartflash.pipeline.calibration.lights import calibrate_lights
from smartflash.sim.calibration_scenes import (
    Look,
    SessionSpec,
    mirror_poses,
    reflections_on_board,
    render_mirror_session,
    slide_board,
)
from smartflash.sim.camera_model import CameraModel
from smartflash.sim.simrig import SimRig

SEED = 11


def _reflections(rig, pose) -> np.ndarray:
    return reflections_on_board(rig, pose)[:, :2]


def _inset(xy: np.ndarray, board) -> np.ndarray:
    """How far (mm) each board point lies inside the window (negative: outside)."""
    x0, y0, x1, y1 = board.window_mm
    return np.min([xy[:, 0] - x0, x1 - xy[:, 0], xy[:, 1] - y0, y1 - xy[:, 1]], axis=0)


def _visible(camera, board, pose) -> float:
    """Fraction of the board's usable corners inside the image."""
    px = camera.project(board.inner_corners_mm() @ pose.R.T + pose.t)
    return float(np.mean((px[:, 0] > 4) & (px[:, 0] < camera.width - 5) & (px[:, 1] > 4)
                         & (px[:, 1] < camera.height - 5)))


def _slide_one_out(camera, rig, pose, board, depth_mm: float, others_mm: float = 3.0,
                   skip=()):
    """The pose slid in its plane so that exactly one LED's reflection lies `depth_mm` beyond a
    window edge (0: centred on it), every other one at least `others_mm` inside and most of
    the board in view, and the LED; None where no such slide exists."""
    xy = _reflections(rig, pose)
    x0, y0, x1, y1 = board.window_mm
    for led in (i for i in range(rig.count) if i not in skip):
        rel = xy - xy[led]
        for along in np.linspace(0.0, 1.0, 51):
            for target in ((x0 - depth_mm, y0 + along * (y1 - y0)),
                           (x1 + depth_mm, y0 + along * (y1 - y0)),
                           (x0 + along * (x1 - x0), y0 - depth_mm),
                           (x0 + along * (x1 - x0), y1 + depth_mm)):
                inset = _inset(rel + target, board)
                if np.all(np.delete(inset, led) > others_mm):
                    slid = slide_board(rig, pose, led, target)
                    if _visible(camera, board, slid) > 0.7:
                        return slid, led
    return None


@pytest.fixture(scope="module")
def partial(tmp_path_factory):
    camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(640, 426)
    spec = SessionSpec(camera=camera, rig=SimRig.ring(seed=SEED), lamp=True,
                       look=Look(glow=0.08, flicker=0.03, supersample=2))
    rig, board = spec.rig, spec.board
    found = mirror_poses(camera, rig, board, 8, SEED)
    hides = [_slide_one_out(camera, rig, p, board, 2.5) for p in found]     # under the print
    kh = next(k for k, h in enumerate(hides) if h is not None)
    hide_pose, hidden = hides[kh]
    cuts = [_slide_one_out(camera, rig, p, board, 0.0, skip={hidden})   # across the edge
            for p in found]
    kc = next(k for k, c in enumerate(cuts) if c is not None and k != kh)
    cut_pose, cut = cuts[kc]
    plain = [p for k, p in enumerate(found) if k not in (kh, kc)]
    poses = [plain[0], hide_pose, cut_pose, plain[1]]
    assert hidden != cut
    out = render_mirror_session(tmp_path_factory.mktemp("partial"), views=0, seed=SEED,
                                spec=spec, mirror_list=poses)
    truth = json.loads((out / "rig.json").read_text())
    intrinsics = Intrinsics(np.array(truth["K"]), np.array(truth["dist"]),
                            tuple(truth["image_size"]))
    return out, truth, intrinsics, hidden, cut


def test_hidden_and_cut_leds_come_from_the_other_poses(partial):
    out, truth, intrinsics, hidden, cut = partial
    result = calibrate_lights(sorted(out.glob("pose-*")), intrinsics, BoardSpec())
    assert str(hidden) not in result.poses[1]["spots_px"]
    assert result.poses[1]["unused"][str(hidden)].startswith("no spot")
    assert str(cut) not in result.poses[2]["spots_px"]
    assert str(cut) in result.poses[2]["unused"]
    used = sum(len(p["spots_px"]) for p in result.poses)
    assert used == 4 * 8 - 2                       # every other spot of every pose used
    for k, pose in enumerate(result.poses):        # and each the right blob
        expected = np.array(truth["mirror_poses"][k]["spots_px_first_surface"])
        for led, xy in pose["spots_px"].items():
            assert np.linalg.norm(np.asarray(xy) - expected[int(led)]) < 0.6
    true_pos = np.array([led["position_mm"] for led in truth["leds"]])
    error = np.linalg.norm(result.positions_mm - true_pos, axis=1)
    assert error.max() < 1.5, error


def test_led_left_with_one_pose_names_the_pose_to_retake(partial):
    out, _, intrinsics, hidden, _ = partial
    with pytest.raises(LedNotSeenError, match=rf"LED {hidden}: usable in 1 of 2 pose\(s\).*"
                       r"pose-1.\d\.jpg: no spot.*retake pose 2$") as caught:
        calibrate_lights([out / "pose-0", out / "pose-1"], intrinsics, BoardSpec())
    assert caught.value.led == hidden and caught.value.retake == [1]
