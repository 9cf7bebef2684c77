"""The twin's calibration scenes against geometry worked out here by hand (no pipeline code)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from smartflash.core.exposure import saturation_luminance
from smartflash.sim.calibration_scenes import (
    BoardPose,
    CalibrationScene,
    Lamp,
    Look,
    Mirror,
    PrintedBoard,
    mirror_poses,
)
from smartflash.sim.camera_model import NO_VIGNETTING, CameraModel, Exposure
from smartflash.sim.simrig import SimRig

SIZE = (640, 426)
# Scenes render luminance; Look's levels are fractions of this (the shipped exposure's full scale).
SHIPPED = Exposure.shipped()
FULL_SCALE = saturation_luminance(SHIPPED.aperture, SHIPPED.iso, SHIPPED.shutter_s)


@pytest.fixture(scope="module")
def setup():
    camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(*SIZE)
    rig = SimRig.ring(seed=3)
    board = PrintedBoard()
    pose = mirror_poses(camera, rig, board, 3, seed=5)[1]
    return camera, rig, board, pose


def _centroid(diff: np.ndarray) -> np.ndarray:
    """Centre of gravity above half the peak, around the brightest pixel."""
    y, x = np.unravel_index(np.argmax(diff), diff.shape)
    win = diff[y - 8:y + 9, x - 8:x + 9]
    w = np.clip(win - 0.5 * win.max(), 0, None)
    yy, xx = np.mgrid[y - 8:y + 9, x - 8:x + 9]
    return np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])


def _mirrored_pixel(camera, led, normal, plane_point):
    """Project the LED reflected in the plane (n, p): x' = x - 2((x - p).n) n."""
    virtual = led - 2.0 * np.dot(led - plane_point, normal) * normal
    return camera.project(virtual)


def test_first_surface_spot_at_projection_of_mirrored_led(setup):
    camera, rig, board, pose = setup
    scene = CalibrationScene(camera, board, pose, rig, Mirror(), look=Look(blur_px=0.0))
    ambient = scene.render()
    for led in (0, 3, 6):
        diff = scene.render(led) - ambient
        expected = _mirrored_pixel(camera, rig.positions_mm[led], pose.R[:, 2], pose.t)
        assert np.linalg.norm(_centroid(diff) - expected) < 0.15
        assert diff.max() / FULL_SCALE > 0.5 * Look().led_value


def test_second_surface_spot_shift(setup):
    """A slab mirror (thickness t, index n) images like a mirror t/n behind its front."""
    camera, rig, board, pose = setup
    t, n = 8.0, 1.5
    thick = CalibrationScene(camera, board, pose, rig, Mirror(thickness_mm=t, index=n),
                             look=Look(blur_px=0.0))
    normal = pose.R[:, 2]
    led = 2
    spot = _centroid(thick.render(led) - thick.render())
    front = _mirrored_pixel(camera, rig.positions_mm[led], normal, pose.t)
    apparent = _mirrored_pixel(camera, rig.positions_mm[led], normal, pose.t + t / n * normal)
    shift = np.linalg.norm(apparent - front)
    assert shift > 0.5                                     # measurable at this size
    assert np.linalg.norm(spot - apparent) < 0.2 * shift
    assert np.linalg.norm(spot - front) > 0.8 * shift


def test_spot_only_in_its_own_led_frame(setup):
    camera, rig, board, pose = setup
    scene = CalibrationScene(camera, board, pose, rig, Mirror(), look=Look(glow=0.1))
    ambient = scene.render()
    spot = np.round(_mirrored_pixel(camera, rig.positions_mm[4], pose.R[:, 2], pose.t))
    x, y = int(spot[0]), int(spot[1])
    own = scene.render(4) - ambient
    other = scene.render(5) - ambient
    assert own[y, x] > 0.5
    assert abs(other[y, x]) < 0.01


def test_board_corners_where_the_pose_puts_them(setup):
    camera, rig, board, _ = setup
    pose = BoardPose(np.eye(3), np.array([-130.0, -90.0, 520.0]))
    image = CalibrationScene(camera, board, pose, rig).render()
    grey = np.round(np.clip(image / image.max(), 0, 1) * 255).astype(np.uint8)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100)
    cv_board = cv2.aruco.CharucoBoard((13, 9), 20.0, 15.0, dictionary)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(cv_board).detectBoard(grey)
    assert ids is not None and len(ids) > 40
    # frontal board at z = 520: a corner at board (X, Y) is at camera (X - 130, Y - 90, 520)
    obj = np.array(cv_board.getChessboardCorners())[ids.ravel()] + pose.t
    err = corners.reshape(-1, 2) - camera.project(obj)
    assert np.sqrt(np.mean(np.sum(err ** 2, axis=1))) < 0.2


def test_lens_vignetting_darkens_toward_the_corners(setup):
    # The same scene through an ideal lens and through the twin's: every pixel differs by the
    # lens's relative illumination, cos^4 of the field angle times the lens's own falloff.
    camera, rig, board, _ = setup
    pose = BoardPose(np.eye(3), np.array([-130.0, -90.0, 250.0]))
    look = Look(blur_px=0.0)
    image = CalibrationScene(camera, board, pose, rig, Mirror(), look=look).render(2)
    ideal = CalibrationScene(replace(camera, vignetting=NO_VIGNETTING), board, pose, rig,
                             Mirror(), look=look).render(2)
    factor = camera.relative_illumination()
    np.testing.assert_allclose(image, ideal * factor, rtol=1e-5, atol=1e-7)
    assert factor[int(camera.cy), int(camera.cx)] == pytest.approx(1.0, abs=1e-4)
    # 35 mm lens on APS-C: the corner sees 21 deg off axis, cos^4 = 0.76, times the lens's 0.8
    # (the distortion moves the corner's field angle a little)
    assert factor[0, 0] == pytest.approx(0.8 * np.cos(np.arctan(np.hypot(
        camera.cx / camera.fx, camera.cy / camera.fy))) ** 4, rel=0.03)
    assert factor.min() == factor[0, 0]


def test_lamp_reflection_in_every_frame(setup):
    camera, rig, board, pose = setup
    x0, y0, _, _ = board.window_mm
    point = pose.R @ np.array([x0 + 15.0, y0 + 15.0, 0.0]) + pose.t   # clear of the camera
    d = point / np.linalg.norm(point)
    n = pose.R[:, 2]
    lamp_at = point + 1200.0 * (d - 2 * (d @ n) * n)
    scene = CalibrationScene(camera, board, pose, rig, Mirror(), Lamp(lamp_at, 30.0, 0.5))
    px = np.round(camera.project(point)).astype(int)
    vignetting = camera.relative_illumination()[px[1], px[0]]
    for led in (None, 1):
        assert scene.render(led)[px[1], px[0]] / FULL_SCALE == pytest.approx(
            0.5 * 0.9 * vignetting, rel=0.02)


def test_window_shows_the_room_and_the_paper_the_ambient_light(setup):
    camera, rig, board, _ = setup
    pose = BoardPose(np.eye(3), np.array([-130.0, -90.0, 520.0]))
    look = Look(blur_px=0.0)
    image = CalibrationScene(camera, board, pose, rig, Mirror(), look=look).render() / FULL_SCALE
    assert image.max() <= look.paper * look.ambient + 1e-6
    centre = camera.project(pose.t + board.window_centre_mm + [40.0, 0.0, 0.0])
    vignetting = camera.relative_illumination()
    at = int(centre[1]), int(centre[0])
    assert image[at] == pytest.approx(look.room * 0.9 * vignetting[at], abs=1e-4)
    corner = pose.R @ np.array([10.0, 10.0, 0.0]) + pose.t      # inside the black corner square
    px = np.round(camera.project(corner)).astype(int)
    assert image[px[1], px[0]] == pytest.approx(look.ink * look.ambient
                                                * vignetting[px[1], px[0]], abs=1e-3)


def test_chrome_ball_highlight_where_the_reflection_law_holds(setup):
    """The highlight sits at the ball point whose normal halves the angle between the camera
    and the LED (found here by a direct search over the sphere)."""
    from scipy.optimize import minimize

    from smartflash.sim.calibration_scenes import ChromeBall, ChromeSphereScene

    camera, rig, _, _ = setup
    centre, radius = np.array([20.0, -10.0, 250.0]), 40.0
    scene = ChromeSphereScene(camera, rig, ChromeBall(centre, radius), Look(blur_px=0.7))
    led = 1
    diff = scene.render(led) - scene.render()
    P = rig.positions_mm[led]

    def misfit(angles):
        theta, phi = angles
        n = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta)])
        x = centre + radius * n
        half = x / np.linalg.norm(x) * -1 + (P - x) / np.linalg.norm(P - x)
        return 1.0 - (half / np.linalg.norm(half)) @ n

    start = -(centre / np.linalg.norm(centre))
    best = minimize(misfit, [np.arccos(-start[2]), np.arctan2(start[1], start[0])],
                    method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-14})
    theta, phi = best.x
    n = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta)])
    expected = camera.project(centre + radius * n)
    y, x = np.unravel_index(np.argmax(diff), diff.shape)
    win = np.clip(diff[y - 4:y + 5, x - 4:x + 5], 0, None)
    yy, xx = np.mgrid[y - 4:y + 5, x - 4:x + 5]
    found = np.array([(win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()])
    assert np.linalg.norm(found - expected) < 0.25
