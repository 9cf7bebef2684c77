"""Per-sample validity flags of the stack: a colour channel at full code, too-dark luma, with
and without an ambient frame."""

from __future__ import annotations

import cv2
import numpy as np

from smartflash.pipeline.photometry.stack import Thresholds, flagged_shares, load_stack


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


def test_flagged_shares_count_each_image_inside_the_mask_only():
    rng = np.random.default_rng(3)
    for count, dtype in ((3, np.uint8), (12, np.uint16), (20, np.uint32)):
        flags = rng.integers(0, 1 << count, (40, 30), dtype=np.uint64).astype(dtype)
        mask = rng.random((40, 30)) < 0.4
        expected = [((flags[mask] >> k) & 1).sum() / mask.sum() for k in range(count)]
        assert np.allclose(flagged_shares(flags, mask, count), expected, atol=1e-6), dtype
    assert flagged_shares(np.full((4, 4), 7, np.uint8), np.zeros((4, 4), bool), 3) == [0.0] * 3


def test_result_json_records_the_flagged_share(tmp_path):
    from smartflash.pipeline.photometry.api import solve_folder

    folder = tmp_path / "in"
    for k in range(3):
        img = np.full((16, 16, 3), 120, np.uint8)
        img[:4 * (k + 1), :8] = 255  # image k: its top 4(k+1) rows of the left half saturated
        _write(folder, f"{k}.png", img)
    (folder / "lights.txt").write_text("0 0 1\n0.5 0 0.866\n0 0.5 0.866\n")
    meta = solve_folder(folder, method="ls", auto_mask_mode="none").meta
    assert meta["flagged_share_per_image"] == [0.125, 0.25, 0.375]
    assert meta["flagged_share"] == 0.25
