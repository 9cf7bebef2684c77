"""Relative LED gains from a matte white plane (the board's white paper) lit by each LED.

A Lambertian patch at x lit by LED i reads rho * I * g_i * e_i(x) * cos(theta_i) / r_i^2
(inverse-square and Lambert's cosine law; e_i the cos^mu emission pattern about the LED's
axis). With the board pose from the ambient frame and the calibrated LED positions, dividing
each white pixel of (LED - ambient) by the known geometric factor leaves rho * I * g_i; the
median over the paper, normalised to a mean of 1 over the LEDs, is the gain.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from smartflash.core.errors import CancelFlag, check_cancel
from smartflash.pipeline.calibration.board import BoardSpec, board_image
from smartflash.pipeline.calibration.detect import BoardDetector
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.geometry import board_pose, pixel_rays
from smartflash.pipeline.calibration.images import find_frame, read_grey8, read_linear
from smartflash.pipeline.calibration.intrinsics import Intrinsics

WHITE_MARGIN_MM = 0.8
MIN_WHITE_PIXELS = 500


def _white_paper(board: BoardSpec, points_board: np.ndarray) -> np.ndarray:
    """True for board-frame points on printed white paper at least WHITE_MARGIN_MM from ink."""
    ppm = 8.0
    white = (board_image(board, ppm) > 127).astype(np.uint8)
    x0, y0, x1, y1 = (int(round(v * ppm)) for v in board.window_mm)
    white[y0:y1, x0:x1] = 0                         # mirror or card: not the printed paper
    k = 2 * int(np.ceil(WHITE_MARGIN_MM * ppm)) + 1
    white = cv2.erode(white, np.ones((k, k), np.uint8))
    col = np.floor(points_board[:, 0] * ppm).astype(int)
    row = np.floor(points_board[:, 1] * ppm).astype(int)
    inside = (col >= 0) & (row >= 0) & (col < white.shape[1]) & (row < white.shape[0])
    out = np.zeros(len(points_board), bool)
    out[inside] = white[row[inside], col[inside]] > 0
    return out


def calibrate_gains(folder: str | os.PathLike[str], positions_mm: np.ndarray,
                    intrinsics: Intrinsics, board: BoardSpec, *,
                    axes: np.ndarray | None = None, mu: float = 1.0,
                    aim_mm: Sequence[float] = (0.0, 0.0, 300.0),
                    cancel: CancelFlag | None = None,
                    lut: np.ndarray | None = None) -> np.ndarray:
    """Relative gains (N,), mean 1, from `folder` (ambient.* and one image per LED by index).

    `axes` (N, 3) are the LEDs' emission axes; by default each LED is taken to aim at
    `aim_mm`, with a cos^`mu` pattern. A set `cancel` raises Cancelled between LEDs. `lut`
    is the camera's measured response (the luma table of response.ResponseCurve) for 8-bit
    frames: the same curve the solver inverts.
    """
    check_cancel(cancel, "gain measurement")
    folder = Path(folder)
    positions = np.asarray(positions_mm, float)
    K, dist = np.asarray(intrinsics.K, float), np.asarray(intrinsics.dist, float)
    ambient_path = find_frame(folder, "ambient")
    pose = board_pose(BoardDetector(board).detect(read_grey8(ambient_path)), K, dist,
                      str(ambient_path))
    ambient = read_linear(ambient_path, lut)
    h, w = ambient.shape
    v, u = np.mgrid[0:h:2, 0:w:2]
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).astype(float)
    rays = pixel_rays(pixels, K, dist)
    n = pose.normal
    points = rays * ((pose.tvec @ n) / (rays @ n))[:, None]
    white = _white_paper(board, (points - pose.tvec) @ pose.R)
    if white.sum() < MIN_WHITE_PIXELS:
        raise CalibrationError(f"{ambient_path}: too little white paper of the board in view")
    points, pixels = points[white], pixels[white].astype(int)
    if axes is None:
        axes = np.asarray(aim_mm, float) - positions
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    gains = []
    for led, position in enumerate(positions):
        check_cancel(cancel, "gain measurement")
        path = find_frame(folder, str(led))
        frame = read_linear(path, lut)
        if frame.shape != ambient.shape:
            raise CalibrationError(f"{path}: size differs from the ambient frame's")
        value = frame[pixels[:, 1], pixels[:, 0]]
        usable = value < 0.98
        if usable.mean() < 0.5:
            raise CalibrationError(f"{path}: the white paper is saturated; lower the exposure")
        to_led = position - points[usable]
        r2 = np.sum(to_led ** 2, axis=1)
        ldir = to_led / np.sqrt(r2)[:, None]
        factor = (np.clip(-(ldir @ n), 0, None) * np.clip(-(ldir @ axes[led]), 0, None) ** mu
                  / r2)
        diff = value[usable] - ambient[pixels[usable, 1], pixels[usable, 0]]
        if np.median(diff) <= 0:
            raise CalibrationError(f"LED {led}: {path} is not brighter than the ambient frame")
        gains.append(float(np.median(diff / factor)))
    gains_arr = np.array(gains)
    return gains_arr / gains_arr.mean()
