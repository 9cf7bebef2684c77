"""The ChArUco board with a free window in the middle for the mirror.

The board is OpenCV's own ChArUco layout (cv2.aruco.CharucoBoard, OpenCV >= 4.7 API); the
squares inside the window are left unprinted and the mirror shows through there. Board frame:
origin at the outer top-left corner of the printed grid, x along the columns, y along the rows,
z into the board (away from a camera that sees the print), millimetres. The front surface of
the mirror lies in the board plane z = 0; a second-surface mirror reflects at z = thickness.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, is_dataclass
from typing import Any

import cv2
import numpy as np

from smartflash.pipeline.calibration.errors import CalibrationError


@dataclass(frozen=True)
class BoardSpec:
    """Geometry of the printed board and of the mirror under its window.

    Defaults fit a landscape A4 sheet: 13 x 9 squares of 20 mm (260 x 180 mm), 15 mm markers
    from DICT_5X5_100, a 5 x 5 square (100 x 100 mm) window in the middle over a mirror of at
    least that size. `mirror_thickness_mm` = 0 means a first-surface mirror; otherwise the
    reflecting layer lies that far behind the front surface, inside a medium of index
    `mirror_index` (acrylic: 1.49).
    """

    squares_x: int = 13
    squares_y: int = 9
    square_mm: float = 20.0
    marker_mm: float = 15.0
    dictionary: str = "DICT_5X5_100"
    legacy_pattern: bool = False
    window_squares_x: int = 5
    window_squares_y: int = 5
    mirror_thickness_mm: float = 0.0
    mirror_index: float = 1.49

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3:
            raise CalibrationError(f"board: needs at least 3 x 3 squares, got "
                                   f"{self.squares_x} x {self.squares_y}")
        if not 0 < self.marker_mm < self.square_mm:
            raise CalibrationError(f"board: marker_mm ({self.marker_mm}) must be between 0 and "
                                   f"square_mm ({self.square_mm})")
        if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
            raise CalibrationError(f"board: unknown ArUco dictionary {self.dictionary!r} "
                                   "(e.g. DICT_5X5_100, DICT_6X6_250)")
        markers = self.squares_x * self.squares_y // 2
        available = cv2.aruco.getPredefinedDictionary(
            getattr(cv2.aruco, self.dictionary)).bytesList.shape[0]
        if markers > available:
            raise CalibrationError(f"board: {self.squares_x} x {self.squares_y} squares need "
                                   f"{markers} markers, {self.dictionary} has {available}; "
                                   "choose a larger dictionary (e.g. DICT_5X5_250)")
        for name, win, full in (("x", self.window_squares_x, self.squares_x),
                                ("y", self.window_squares_y, self.squares_y)):
            if win < 0 or win > full - 2 or (full - win) % 2:
                raise CalibrationError(
                    f"board: window_squares_{name} = {win} must leave a border of at least one "
                    f"square and be centred (squares_{name} - window_squares_{name} even)")
        if self.mirror_thickness_mm < 0 or self.mirror_index < 1:
            raise CalibrationError("board: mirror_thickness_mm must be >= 0 and mirror_index >= 1")

    @classmethod
    def from_dict(cls, table: dict[str, Any], source: str = "[calibration.board]") -> BoardSpec:
        """Build from a config table with the same field names; unknown keys are an error."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(table) - names)
        if unknown:
            raise CalibrationError(f"{source}: unknown key(s) {', '.join(unknown)}")
        return cls(**table)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def size_mm(self) -> tuple[float, float]:
        """Printed grid width and height in mm."""
        return self.squares_x * self.square_mm, self.squares_y * self.square_mm

    @property
    def window_squares(self) -> tuple[int, int, int, int]:
        """Window as (first column, first row, columns, rows) in squares."""
        c0 = (self.squares_x - self.window_squares_x) // 2
        r0 = (self.squares_y - self.window_squares_y) // 2
        return c0, r0, self.window_squares_x, self.window_squares_y

    @property
    def window_mm(self) -> tuple[float, float, float, float]:
        """Window as (x0, y0, x1, y1) in board mm."""
        c0, r0, w, h = self.window_squares
        s = self.square_mm
        return c0 * s, r0 * s, (c0 + w) * s, (r0 + h) * s

    @property
    def window_centre_mm(self) -> np.ndarray:
        x0, y0, x1, y1 = self.window_mm
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])


def spec_from_config(config: Any) -> BoardSpec:
    """BoardSpec from a loaded config's `[calibration.board]` table; defaults when it has none."""
    section = getattr(getattr(config, "calibration", None), "board", None)
    if section is None:
        return BoardSpec()
    table = asdict(section) if is_dataclass(section) else dict(section)
    return BoardSpec.from_dict(table, f"{getattr(config, 'source', 'config')}: "
                                      "[calibration.board]")


def make_board(spec: BoardSpec) -> cv2.aruco.CharucoBoard:
    """OpenCV's board object for `spec` (legacy pattern flag applied)."""
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    board = cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), spec.square_mm,
                                   spec.marker_mm, dictionary)
    board.setLegacyPattern(spec.legacy_pattern)
    return board


def usable_corner_ids(spec: BoardSpec) -> np.ndarray:
    """ChArUco corner ids whose four surrounding squares are all printed (not in the window).

    Corners on the window's edge have no chessboard around them, so their sub-pixel position
    is biased; they are dropped from every detection.
    """
    c0, r0, w, h = spec.window_squares
    ids = []
    for k in range((spec.squares_x - 1) * (spec.squares_y - 1)):
        col, row = k % (spec.squares_x - 1) + 1, k // (spec.squares_x - 1) + 1
        touches = (c0 - 1 < col < c0 + w + 1) and (r0 - 1 < row < r0 + h + 1)
        if not touches:
            ids.append(k)
    return np.array(ids, dtype=int)


def board_image(spec: BoardSpec, px_per_mm: float) -> np.ndarray:
    """The printed pattern as uint8 grey at `px_per_mm`, window squares white (unprinted).

    Pixel (i, j) covers board mm [j, j+1) / px_per_mm by [i, i+1) / px_per_mm, so the image
    maps linearly onto the board frame without margins. OpenCV draws it with a whole number of
    pixels per square (some other sizes trip an assertion in generateImage); it is then resized
    to the exact physical size.
    """
    width_mm, height_mm = spec.size_mm
    size = (int(round(width_mm * px_per_mm)), int(round(height_mm * px_per_mm)))
    square_px = max(1, int(round(spec.square_mm * px_per_mm)))
    drawn = make_board(spec).generateImage((square_px * spec.squares_x,
                                            square_px * spec.squares_y),
                                           marginSize=0, borderBits=1)
    image = drawn if drawn.shape[::-1] == size else cv2.resize(drawn, size,
                                                               interpolation=cv2.INTER_AREA)
    x0, y0, x1, y1 = (int(round(v * px_per_mm)) for v in spec.window_mm)
    image[y0:y1, x0:x1] = 255
    return image

