"""Per-sample validity flags of the stack: a colour channel at full code, too-dark luma, with
and without an ambient frame."""

from __future__ import annotations

import cv2
import numpy as np

from smartflash.pipeline.photometry.stack import Thresholds, load_stack


def _write(folder, name, image):
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    assert cv2.imwrite(str(path), image)
    return path


def _images(folder, dtype, top):
    paths = []
    for k in range(3):
        img = np.full((8, 12, 3), top // 2, dtype)
        if k == 1:
            img[2:4, 4:6, 2] = top  # red channel at full code, luma well below it
        if k == 2:
            img[6:8, 0:2] = 0  # black: too dark
        paths.append(_write(folder, f"{k}.png", img))
    return paths


def test_flags_mark_saturated_colour_and_dark_samples(tmp_path):
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        paths = _images(tmp_path / str(np.dtype(dtype)), dtype, top)
        flags = load_stack(paths, thresholds=Thresholds()).flags
        expected = np.zeros((8, 12), np.uint8)
        expected[2:4, 4:6] |= 2
        expected[6:8, 0:2] |= 4
        assert np.array_equal(flags, expected), dtype


def test_flags_after_ambient_subtraction(tmp_path):
    paths = _images(tmp_path / "in", np.uint8, 255)
    ambient = np.full((8, 12, 3), 127, np.uint8)
    ambient[0, 0] = 0
    amb = _write(tmp_path / "in", "ambient.png", ambient)
    flags = load_stack(paths, amb).flags
    # Every sample equal to the ambient frame is dark after subtraction, except at (0, 0).
    assert flags[0, 0] == 0 and flags[2, 4] == 7 and flags[7, 0] == 7
    assert flags[5, 5] == 7
