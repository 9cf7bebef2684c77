"""Each mirror pose checked as it is taken, so a bad pose is retaken at once, not found after
the whole calibration.

On the pose's first frame (the ambient one) the board must be found with enough corners for
its pose, the mirror window must be in the image, and the mirror must be tilted differently
from every pose kept so far (two poses alike give the LED fit nothing new: calibrate_lights
needs the reflected rays of each LED to spread by MIN_RAY_SPREAD_DEG). As each LED frame
arrives its spot must show inside the mirror window, not clipped. The first failure stops the
capture (a pose without the board stops after its first frame) and comes back as a
`PoseRefused` whose rows say, in plain words, what is wrong and what to do; the guide then
asks for the same pose again.

The checks work on a reduced copy (at most PREVIEW_LONG_SIDE px on the long side), with the
pipeline's own detector and spot finder, so a verdict takes a fraction of a second: the
nominal LED positions (config [rig]) say where each spot should be, which turns "no spot"
into "tilt left" or "hidden" (the spot's place is inside the window, yet it is dark).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from smartflash.core.errors import ApplianceError
from smartflash.core.rigfile import nominal_positions
from smartflash.core.safe_read import read_regular
from smartflash.pipeline.decode_guard import header_size
from smartflash.pipeline.image_read import read_image

log = logging.getLogger(__name__)

PREVIEW_LONG_SIDE = 1296
MIN_CORNERS = 6                 # geometry.board_pose's need
MIN_TILT_DEG = 2.0              # between mirror normals (lights.MIN_RAY_SPREAD_DEG)
CLIPPED = 0.98
MIN_SNR = 8.0


class PoseRefused(ApplianceError):
    """A pose that fails its check: `rows` for the guide page (what, then what to do)."""

    def __init__(self, message: str, rows: list[str]) -> None:
        super().__init__(message, oled=" ".join(rows), fix="SHUTTER: take it again")
        self.rows = rows


@dataclass
class PoseVerdict:
    """A checked pose: the mirror's normal (camera frame) and when the verdict was given."""

    normal: np.ndarray | None
    seconds_after_last_frame: float = 0.0
    corners: int = 0
    spots: dict[int, tuple[float, float]] = field(default_factory=dict)


def _reduced(path: Path, scale: int) -> np.ndarray:
    """The frame as linear-ish grey (0-1) at 1/scale (JPEG decoded reduced)."""
    flags = {1: cv2.IMREAD_GRAYSCALE, 2: cv2.IMREAD_REDUCED_GRAYSCALE_2,
             4: cv2.IMREAD_REDUCED_GRAYSCALE_4}[scale] | cv2.IMREAD_IGNORE_ORIENTATION
    return read_image(path, flags, ApplianceError, "pose frame")


def _side(xy: np.ndarray, polygon: np.ndarray) -> str:
    """Which way a point lies from a polygon, in the image: left, right, up or down."""
    (x0, y0), (x1, y1) = polygon.min(axis=0), polygon.max(axis=0)
    dx = (x0 - xy[0]) if xy[0] < x0 else (xy[0] - x1) if xy[0] > x1 else 0.0
    dy = (y0 - xy[1]) if xy[1] < y0 else (xy[1] - y1) if xy[1] > y1 else 0.0
    if dx >= dy:
        return "left" if xy[0] < x0 else "right"
    return "up" if xy[1] < y0 else "down"


class PoseChecker:
    """The checks of one pose, fed frame by frame (`ambient`, then `led` for each LED)."""

    def __init__(self, board: object, K: np.ndarray | None, dist: np.ndarray | None,
                 rig: object, leds: int, earlier: list[np.ndarray], pose: int,
                 led_radius_mm: float = 2.5) -> None:
        from smartflash.pipeline.calibration.detect import BoardDetector

        self.board, self.K, self.dist = board, K, dist
        self.detector = BoardDetector(board)
        self.nominal = nominal_positions(rig, leds)
        self.earlier, self.pose_number = earlier, pose + 1
        self.led_radius_mm = led_radius_mm
        self.scale = 1
        self.verdict = PoseVerdict(None)
        self._ambient: np.ndarray | None = None
        self._window: np.ndarray | None = None
        self._pose = None

    def _refuse(self, path: Path, problem: str, rows: list[str]) -> None:
        raise PoseRefused(f"{path}: pose {self.pose_number}: {problem}", rows)

    def ambient(self, path: Path) -> None:
        """The pose's first frame: the board, its corners, the window, the tilt."""
        from smartflash.pipeline.calibration.geometry import board_pose

        size = header_size(read_regular(path, ApplianceError, "pose frame"))  # no decode
        long_side = max(size) if size is not None else 0
        self.scale = 4 if long_side > 4 * PREVIEW_LONG_SIDE else (
            2 if long_side > PREVIEW_LONG_SIDE else 1)
        grey = _reduced(path, self.scale)
        found = self.detector.detect(grey)
        self.verdict.corners = len(found)
        if len(found) < MIN_CORNERS:
            self._refuse(path, f"board not found ({len(found)} corners, need {MIN_CORNERS})",
                         ["Board not found:" if not len(found) else
                          f"Board: {len(found)} corners only:",
                          "move it closer, whole", "board in view"])
        if self.K is None:
            return
        K = self.K.copy()
        K[:2] /= self.scale
        pose = board_pose(found, K, self.dist, str(path))
        corners = np.array([[x, y, 0.0] for x, y in (
            (self.board.window_mm[0], self.board.window_mm[1]),
            (self.board.window_mm[2], self.board.window_mm[1]),
            (self.board.window_mm[2], self.board.window_mm[3]),
            (self.board.window_mm[0], self.board.window_mm[3]))])
        window, _ = cv2.projectPoints(corners, pose.rvec, pose.tvec, K, self.dist)
        window = window.reshape(-1, 2)
        h, w = grey.shape
        inside = (window[:, 0] >= 0) & (window[:, 0] < w) & (window[:, 1] >= 0) & \
            (window[:, 1] < h)
        if not inside.all():
            self._refuse(path, "mirror window not wholly in the image",
                         ["Mirror not all in", "view: move it to the", "middle of the frame"])
        for normal in self.earlier:
            if normal is None:
                continue
            angle = np.degrees(np.arccos(np.clip(abs(float(normal @ pose.normal)), -1, 1)))
            if angle < MIN_TILT_DEG:
                self._refuse(path, f"tilted {angle:.1f} deg from an earlier pose, need "
                             f"{MIN_TILT_DEG:g}", ["Same tilt as an", "earlier pose: tilt",
                                                   "the mirror 5-15 deg"])
        self.verdict.normal = pose.normal
        self._pose, self._K, self._window = pose, K, window
        self._ambient = grey.astype(np.float32) / 255.0

    def _predicted(self, led: int) -> np.ndarray | None:
        """Where the nominal LED's reflection lands in the reduced image."""
        from smartflash.pipeline.calibration.geometry import mirror_point

        virtual = mirror_point(self.nominal[led], self._pose.normal, self._pose.tvec)
        if virtual[2] <= 0:
            return None
        proj, _ = cv2.projectPoints(virtual.reshape(1, 3), np.zeros(3), np.zeros(3), self._K,
                                    self.dist)
        return proj.reshape(2)

    def led(self, led: int, path: Path) -> None:
        """One LED's frame: its spot inside the mirror window, not clipped."""
        from smartflash.pipeline.calibration.spots import find_candidates, window_mask

        if self._ambient is None:
            return
        frame = _reduced(path, self.scale).astype(np.float32) / 255.0
        mask = window_mask(frame.shape, self._window)
        centre = np.linalg.norm(self._pose.tvec)
        radius = max(0.8, float(self._K[0, 0] * self.led_radius_mm / (2.0 * centre)))
        spots = [c for c in find_candidates(frame - self._ambient, mask, radius, min_snr=MIN_SNR)
                 if c.snr > 10]
        if not spots:
            where = self._predicted(led)
            if where is not None and cv2.pointPolygonTest(
                    self._window.astype(np.float32), (float(where[0]), float(where[1])),
                    False) >= 0:
                self._refuse(path, f"LED {led}: no spot where the mirror should show it",
                             [f"LED {led} hidden:", "nothing may cover", "the LED or mirror"])
            side = _side(where, self._window) if where is not None else "toward the LED"
            self._refuse(path, f"LED {led}: its spot is not in the mirror window",
                         [f"LED {led} not in the", f"mirror: tilt {side}"])
        best = spots[0]
        y, x = int(round(best.xy[1])), int(round(best.xy[0]))
        if best.clipped or frame[y, x] >= CLIPPED:
            self._refuse(path, f"LED {led}: its spot is clipped", [
                f"LED {led} spot too", "bright: shorter", "exposure or dim LEDs"])
        self.verdict.spots[led] = (float(best.xy[0] * self.scale),
                                   float(best.xy[1] * self.scale))

    def done(self, last_frame_at: float) -> PoseVerdict:
        self.verdict.seconds_after_last_frame = time.monotonic() - last_frame_at
        return self.verdict


class Unchecked:
    """Every pose passes (a locator whose calibration double reads no frames)."""

    def ambient(self, path: Path) -> None:
        """Nothing to check."""

    def led(self, led: int, path: Path) -> None:
        """Nothing to check."""

    def done(self, last_frame_at: float) -> PoseVerdict:
        return PoseVerdict(None, time.monotonic() - last_frame_at)


def wait_for_frame(folder: Path, stem: str, timeout_s: float = 10.0) -> Path:
    """The stored JPEG (else any image) of frame `stem` in `folder`, once it is in place."""
    deadline = time.monotonic() + timeout_s
    while True:
        found = sorted(p for p in folder.glob(f"{stem}.*")
                       if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".tif", ".tiff"))
        if found:
            return found[0]
        if time.monotonic() > deadline:
            raise ApplianceError(f"{folder}: frame {stem} was not stored in {timeout_s:g} s")
        time.sleep(0.01)
