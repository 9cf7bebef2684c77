"""Board definition, printable page at physical scale, legacy pattern, detection."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from PIL import Image

from smartflash.cli import main
from smartflash.pipeline.calibration.board import (
    BoardSpec,
    board_image,
    make_board,
    usable_corner_ids,
)
from smartflash.pipeline.calibration.detect import BoardDetector
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.printable import printable_page, save_printable


def test_default_board_fits_a4_with_a_centred_window():
    spec = BoardSpec()
    assert spec.size_mm == (260.0, 180.0)
    assert spec.window_mm == (80.0, 40.0, 180.0, 140.0)
    ids = usable_corner_ids(spec)
    corners = np.array(make_board(spec).getChessboardCorners())[ids]
    x0, y0, x1, y1 = spec.window_mm
    s = spec.square_mm
    # no usable corner touches a window square
    assert not np.any((corners[:, 0] > x0 - s + 1e-6) & (corners[:, 0] < x1 + s - 1e-6)
                      & (corners[:, 1] > y0 - s + 1e-6) & (corners[:, 1] < y1 + s - 1e-6))
    assert len(ids) == 12 * 8 - 6 * 6


@pytest.mark.parametrize("kwargs, message", [
    ({"marker_mm": 25.0}, "marker_mm"),
    ({"dictionary": "DICT_9X9_1"}, "dictionary"),
    ({"window_squares_x": 12}, "window_squares_x"),
    ({"window_squares_y": 4}, "window_squares_y"),
    ({"mirror_index": 0.5}, "mirror_index"),
])
def test_bad_spec_is_refused(kwargs, message):
    with pytest.raises(CalibrationError, match=message):
        BoardSpec(**kwargs)


def test_from_dict_names_unknown_keys():
    assert BoardSpec.from_dict({"square_mm": 25.0, "marker_mm": 18.0}).square_mm == 25.0
    with pytest.raises(CalibrationError, match="squares_z"):
        BoardSpec.from_dict({"squares_z": 3}, "config.toml: [calibration.board]")


def test_printed_squares_have_the_physical_size():
    spec = BoardSpec()
    dpi = 120
    page = np.array(printable_page(spec, "A4", dpi))
    assert page.shape == (round(210 / 25.4 * dpi), round(297 / 25.4 * dpi))
    det = BoardDetector(spec).detect(page)
    assert len(det) == len(usable_corner_ids(spec))
    # corner spacing in page pixels against board mm: the scale is dpi / 25.4 px per mm
    d_img = np.linalg.norm(det.image_points[:, None] - det.image_points[None], axis=2)
    d_obj = np.linalg.norm(det.object_points[:, None] - det.object_points[None], axis=2)
    far = d_obj > 100
    assert np.median(d_img[far] / d_obj[far]) == pytest.approx(dpi / 25.4, rel=2e-3)


def test_pdf_page_has_paper_size_in_points(tmp_path):
    path = save_printable(tmp_path / "board.pdf", BoardSpec(), "A3", dpi=100)
    data = path.read_bytes()
    assert data.startswith(b"%PDF")
    box = [float(v) for v in re.search(rb"/MediaBox \[ ?([\d. ]+)\]", data).group(1).split()]
    assert box[2] == pytest.approx(420 / 25.4 * 72, abs=1.0)
    assert box[3] == pytest.approx(297 / 25.4 * 72, abs=1.0)


def test_board_that_does_not_fit_is_refused():
    with pytest.raises(CalibrationError, match="does not fit"):
        printable_page(BoardSpec(squares_x=15), "A4", 100)


def test_board_cli_writes_png_and_refuses_other_suffix(tmp_path, capsys):
    out = tmp_path / "board.png"
    assert main(["board", "--out", str(out), "--paper", "letter", "--dpi", "100"]) == 0
    with Image.open(out) as image:
        assert image.size == (round(279.4 / 25.4 * 100), round(215.9 / 25.4 * 100))
        assert image.info["dpi"][0] == pytest.approx(100, abs=0.01)
    assert main(["board", "--out", str(tmp_path / "board.svg")]) == 1
    assert "board.svg" in capsys.readouterr().err


def test_legacy_pattern_needed_for_old_boards_with_even_rows():
    old = BoardSpec(squares_x=11, squares_y=8, window_squares_y=4, legacy_pattern=True)
    image = board_image(old, 6.0)
    image = cv2.copyMakeBorder(image, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
    assert len(BoardDetector(old).detect(image)) > 20
    new = BoardSpec(squares_x=11, squares_y=8, window_squares_y=4, legacy_pattern=False)
    assert len(BoardDetector(new).detect(image)) == 0
