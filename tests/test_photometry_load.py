"""Decoding to linear intensities, flags, ambient subtraction, reduced decode, auto mask."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.load import (
    LUMA_BGR,
    SRGB_LUT16,
    decode_image,
    srgb_to_linear,
)
from smartflash.pipeline.photometry.mask import auto_mask, read_mask
from smartflash.pipeline.photometry.stack import Thresholds, load_stack


def test_inverse_srgb_curve_points():
    assert srgb_to_linear(np.array([0.0]))[0] == 0.0
    assert srgb_to_linear(np.array([1.0]))[0] == pytest.approx(1.0)
    assert srgb_to_linear(np.array([0.5]))[0] == pytest.approx(0.214041, abs=1e-6)
    assert srgb_to_linear(np.array([0.04]))[0] == pytest.approx(0.04 / 12.92)
    assert SRGB_LUT16[128] == round(65535 * ((128 / 255 + 0.055) / 1.055) ** 2.4)


def test_8bit_png_is_linearised_and_16bit_png_kept(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.full((4, 6, 3), 128, np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.full((4, 6), 1000, np.uint16))
    a = decode_image(tmp_path / "a.png")
    b = decode_image(tmp_path / "b.png")
    assert a.is_srgb and a.linear(a.grey)[0, 0] == SRGB_LUT16[128]
    assert a.colour.shape == (2, 3, 3)  # half size
    assert not b.is_srgb and np.all(b.linear(b.grey) == 1000) and np.all(b.colour == 1000)


def test_luma_of_srgb_codes_is_proportional_to_shading():
    """Why the solver may use the luma of gamma-encoded values: above the sRGB toe, the
    linearised luma of rho x s is s times a per-pixel constant, whatever the colour."""
    def encode(x):
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)

    rho = np.array([0.15, 0.35, 0.8])  # BGR: a saturated red
    s = np.linspace(0.05, 1.0, 12)
    luma = encode(rho[None, :] * s[:, None]) @ LUMA_BGR.ravel()
    ratio = srgb_to_linear(luma) / s
    assert np.ptp(ratio) < 1e-9 * ratio.mean()


def test_float_tiff_is_linear_and_nan_rejected(tmp_path):
    img = np.full((6, 6, 3), 0.25, np.float32)
    cv2.imwrite(str(tmp_path / "f.tif"), img)
    assert np.all(decode_image(tmp_path / "f.tif").grey == round(0.25 * 65535))
    img[1, 1, 1] = np.nan
    cv2.imwrite(str(tmp_path / "g.tif"), img)
    with pytest.raises(SolveInputError, match="g.tif: float image contains NaN"):
        decode_image(tmp_path / "g.tif")


def test_reduced_jpeg_decode_sizes(tmp_path):
    cv2.imwrite(str(tmp_path / "0.jpg"), np.full((64, 96, 3), 100, np.uint8))
    cv2.imwrite(str(tmp_path / "1.png"), np.full((64, 96, 3), 100, np.uint8))
    for scale in (1, 2, 4, 8):
        assert decode_image(tmp_path / "0.jpg", scale).shape == (64 // scale, 96 // scale)
        assert decode_image(tmp_path / "1.png", scale).shape == (64 // scale, 96 // scale)


def test_unsupported_and_missing(tmp_path):
    (tmp_path / "x.bmp").write_bytes(b"BM")
    with pytest.raises(SolveInputError, match="unsupported image type"):
        decode_image(tmp_path / "x.bmp")
    with pytest.raises(SolveInputError, match="cannot read"):
        decode_image(tmp_path / "nope.jpg")
    (tmp_path / "e.png").write_bytes(b"")
    with pytest.raises(SolveInputError, match="e.png: empty file"):
        decode_image(tmp_path / "e.png")


def test_stack_luminance_flags_and_ambient(tmp_path):
    """Luma (BT.601 weights) of linear RGB minus the ambient frame; saturated and dark samples
    are flagged per image; the mean colour is ambient-subtracted."""
    bgr = np.zeros((8, 8, 3), np.uint16)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 10000, 20000, 30000
    ambient = np.full((8, 8, 3), 2000, np.uint16)
    paths = []
    for k in range(3):
        img = bgr.copy()
        if k == 1:
            img[0, 0] = 65535  # saturated
        if k == 2:
            img[1, 1] = 2050  # nearly the ambient level: too dark after subtraction
        paths.append(tmp_path / f"{k}.png")
        cv2.imwrite(str(paths[-1]), img)
    cv2.imwrite(str(tmp_path / "ambient.png"), ambient)
    stack = load_stack(paths, tmp_path / "ambient.png", thresholds=Thresholds(0.98, 0.002))
    expected = 0.114 * 8000 + 0.587 * 18000 + 0.299 * 28000
    assert abs(int(stack.image(0)[4, 4]) - expected) <= 1
    assert stack.flags[0, 0] == 0b010 and stack.flags[1, 1] == 0b100 and stack.flags[3, 3] == 0
    assert stack.colour.shape == (4, 4, 3)
    assert np.allclose(stack.colour[2, 2], [8000, 18000, 28000], atol=2)


def test_stack_rejects_mixed_bit_depths(tmp_path):
    cv2.imwrite(str(tmp_path / "0.png"), np.full((4, 4), 100, np.uint8))
    cv2.imwrite(str(tmp_path / "1.png"), np.full((4, 4), 100, np.uint16))
    cv2.imwrite(str(tmp_path / "2.png"), np.full((4, 4), 100, np.uint8))
    with pytest.raises(SolveInputError, match="1.png: mixes 8-bit and 16-bit"):
        load_stack([tmp_path / f"{k}.png" for k in range(3)])


def test_auto_mask_finds_the_lit_disc(tmp_path):
    v, u = np.mgrid[0:400, 0:480]  # morphology disc radius 400 / 200 = 2 px
    disc = (u - 210) ** 2 + (v - 200) ** 2 < 120**2
    speck = (u - 440) ** 2 + (v - 40) ** 2 < 1.5**2
    blob = (abs(u - 430) < 15) & (abs(v - 330) < 15)
    paths = []
    for k in range(3):
        img = np.where(disc | speck | blob, 20000 + 3000 * k, 80).astype(np.uint16)
        paths.append(tmp_path / f"{k}.png")
        cv2.imwrite(str(paths[-1]), img)
    stack = load_stack(paths)
    mask = auto_mask(stack)
    assert np.mean(mask == (disc | blob)) > 0.999 and not mask[40, 440]
    largest = auto_mask(stack, "largest")
    assert np.mean(largest == disc) > 0.999 and not largest[330, 430]
    assert auto_mask(stack, "none").all()


def test_read_mask_rescales_for_previews(tmp_path):
    full = np.zeros((64, 96), np.uint8)
    full[16:48, 24:72] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), full)
    small = read_mask(tmp_path / "mask.png", (16, 24))
    assert small.shape == (16, 24) and small[8, 12] and not small[0, 0]
