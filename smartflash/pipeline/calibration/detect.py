"""ChArUco corner detection with OpenCV's CharucoDetector (OpenCV >= 4.7 API).

Corners next to the mirror window are dropped (see board.usable_corner_ids).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from smartflash.pipeline.calibration.board import BoardSpec, make_board, usable_corner_ids


@dataclass
class BoardDetection:
    """Matched corners of one view: ids, board points (N, 3) mm and image points (N, 2) px."""

    ids: np.ndarray
    object_points: np.ndarray
    image_points: np.ndarray
    image_size: tuple[int, int]

    def __len__(self) -> int:
        return len(self.ids)


class BoardDetector:
    """Reusable detector for one board spec."""

    def __init__(self, spec: BoardSpec) -> None:
        self.spec = spec
        self.board = make_board(spec)
        params = cv2.aruco.CharucoParameters()
        params.minMarkers = 2
        detector_params = cv2.aruco.DetectorParameters()
        self.detector = cv2.aruco.CharucoDetector(self.board, params, detector_params)
        self._usable = usable_corner_ids(spec)

    def detect(self, grey: np.ndarray) -> BoardDetection:
        """Detect corners in an 8-bit grey image; an empty detection when there is no board."""
        height, width = grey.shape[:2]
        corners, ids, _, _ = self.detector.detectBoard(grey)
        if ids is None or len(ids) == 0:
            empty = np.zeros((0, 3))
            return BoardDetection(np.zeros(0, int), empty, empty[:, :2], (width, height))
        ids = ids.ravel().astype(int)
        keep = np.isin(ids, self._usable)
        if not keep.any():
            empty = np.zeros((0, 3))
            return BoardDetection(np.zeros(0, int), empty, empty[:, :2], (width, height))
        corners, ids = corners[keep], ids[keep]
        obj, img = self.board.matchImagePoints(corners, ids)
        return BoardDetection(ids=ids, object_points=obj.reshape(-1, 3).astype(float),
                              image_points=img.reshape(-1, 2).astype(float),
                              image_size=(width, height))
