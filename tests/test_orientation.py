"""Every decode gives the sensor's own rows: a JPEG's EXIF Orientation tag is not applied.

A camera pointing down at an object sets the tag from its tilt sensor, at random from frame
to frame; the solvers and the calibration work in sensor rows (load.SENSOR_ROWS)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from smartflash.pipeline.calibration.response import ResponseCurve, read_bracket
from smartflash.pipeline.photometry import load
from smartflash.pipeline.photometry.load import DecodeOptions, decode_image
from smartflash.rig import light_check

H, W = 48, 64


def tagged_jpeg(path, orientation: int, value: int = 0) -> np.ndarray:
    """A JPEG of H x W sensor rows (a bright block at the top left) tagged `orientation`."""
    rgb = np.full((H, W, 3), 40 + value, np.uint8)
    rgb[:16, :24] = 230
    exif = Image.Exif()
    exif[0x0112] = orientation  # 6: shown turned 90 degrees clockwise
    Image.fromarray(rgb).save(path, quality=95, exif=exif.tobytes())
    return rgb


@pytest.mark.parametrize("turbo", [True, False], ids=["turbojpeg", "opencv"])
@pytest.mark.parametrize("scale", [1, 2, 4])
def test_the_solve_decoders_ignore_the_orientation_tag(tmp_path, monkeypatch, turbo, scale):
    if not turbo:
        monkeypatch.setattr(load, "turbo_decoder", lambda: None)
    elif load.turbo_decoder() is None:
        pytest.skip("no libturbojpeg on this machine")
    tagged_jpeg(tmp_path / "0.jpg", 6)
    decoded = decode_image(tmp_path / "0.jpg", scale)
    assert decoded.grey.shape == (H // scale, W // scale)
    top_left, bottom_right = decoded.grey[0, 0], decoded.grey[-1, -1]
    assert top_left > bottom_right + 100  # the bright block stays at the top left


def test_a_response_curve_decode_ignores_the_orientation_tag(tmp_path):
    tagged_jpeg(tmp_path / "0.jpg", 8)
    ramp = np.linspace(0.0, 1.0, 256)
    curve = ResponseCurve(channels=np.stack([ramp] * 3, axis=1), luma=ramp)
    decoded = decode_image(tmp_path / "0.jpg", 1, DecodeOptions(response=curve))
    assert decoded.grey.shape == (H, W) and decoded.grey[0, 0] > decoded.grey[-1, -1]


def test_bracket_and_light_check_frames_ignore_the_orientation_tag(tmp_path):
    """Their frames are compared pixel by pixel, whatever tag each frame got."""
    tagged_jpeg(tmp_path / "a.jpg", 1)
    tagged_jpeg(tmp_path / "b.jpg", 6, value=10)
    (tmp_path / "bracket.json").write_text(
        '{"frames": [{"file": "a.jpg", "shutter_s": 0.01}, {"file": "b.jpg", "shutter_s": 0.02}]}')
    frames, _, _ = read_bracket(tmp_path)
    assert [f.shape[:2] for f in frames] == [(H, W), (H, W)]
    lit = light_check._read(tmp_path / "b.jpg")
    assert lit.shape == (H // 4, W // 4) and lit[0, 0] > lit[-1, -1]


def test_the_viewer_shows_frames_in_sensor_rows_like_its_maps(tmp_path):
    from smartflash.pipeline.viewer.page import _frame_picture

    tagged_jpeg(tmp_path / "0.jpg", 6)
    picture = _frame_picture(tmp_path / "0.jpg")
    assert picture is not None and picture.shape[0] < picture.shape[1]
