"""Decoding to linear intensities, flags, ambient subtraction, reduced decode, auto mask."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from smartflash.pipeline.photometry import load
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.load import (
    LUMA_BGR,
    SRGB_LUT16,
    decode_image,
    srgb_to_linear,
)
from smartflash.pipeline.photometry.mask import auto_mask, decode_mask, fit_mask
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


def test_float_values_above_one_clip_unless_the_set_is_unnormalised(tmp_path):
    """A few values above 1 are clipped highlights (saturated samples); an image whose values
    mostly exceed 1 (an HDR merge, a radiance map) is refused rather than flattened."""
    img = np.full((20, 20, 3), 0.5, np.float32)
    img[:4, :4] = 3.0  # 4 % of the pixels
    cv2.imwrite(str(tmp_path / "h.tif"), img)
    decoded = decode_image(tmp_path / "h.tif")
    assert decoded.grey[0, 0] == 65535 and decoded.grey[10, 10] == round(0.5 * 65535)
    cv2.imwrite(str(tmp_path / "r.tif"), img * 8)
    with pytest.raises(SolveInputError, match=r"r.tif: 100 % of the float values exceed 1 "
                                              r"\(up to 24\); float images must be linear"):
        decode_image(tmp_path / "r.tif")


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
    with pytest.raises(SolveInputError, match="image not found"):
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


def test_a_full_size_mask_is_reduced_for_previews(tmp_path):
    full = np.zeros((64, 96), np.uint8)
    full[16:48, 24:72] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), full)
    small = fit_mask(decode_mask(tmp_path / "mask.png"), tmp_path / "mask.png", (16, 24))
    assert small.shape == (16, 24) and small[8, 12] and not small[0, 0]
    with pytest.raises(SolveInputError, match="mask size 96x64 does not match the images' 40x16"):
        fit_mask(decode_mask(tmp_path / "mask.png"), tmp_path / "mask.png", (16, 40))


def _jpeg(tmp_path, image, sampling=None, name="c.jpg"):
    params = [cv2.IMWRITE_JPEG_QUALITY, 92]
    if sampling is not None:
        params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sampling]
    assert cv2.imwrite(str(tmp_path / name), image, params)
    return tmp_path / name


def _opencv_decode(path, monkeypatch):
    with monkeypatch.context() as patch:
        patch.setattr(load, "turbo_decoder", lambda: None)
        return decode_image(path)


@pytest.mark.skipif(load.turbo_decoder() is None, reason="libturbojpeg not installed")
@pytest.mark.parametrize("sampling", [cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
                                      cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
                                      cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
                                      cv2.IMWRITE_JPEG_SAMPLING_FACTOR_411])
@pytest.mark.parametrize("size,worst,mean", [((96, 64), 6, 1.0), ((101, 67), 60, 6.0)])
def test_planar_jpeg_decode_matches_opencv(tmp_path, monkeypatch, sampling, size, worst, mean):
    """TurboJPEG's planes give OpenCV's luma exactly and a half-size colour as close to the
    full colour decode reduced by area as OpenCV's own reduced decode is, for every chroma
    subsampling (odd sizes: the last half pixel covers one pixel, hence the looser bound)."""
    w, h = size
    rng = np.random.default_rng(3)
    image = cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3)).astype(np.uint8), (0, 0), 6)
    image = cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX)
    path = _jpeg(tmp_path, image, sampling)
    planar, fallback = decode_image(path), _opencv_decode(path, monkeypatch)
    assert planar.grey.shape == (h, w) and planar.colour.shape == fallback.colour.shape
    assert np.array_equal(planar.grey, fallback.grey)
    full = cv2.imread(str(path), cv2.IMREAD_COLOR)
    reference = cv2.resize(full, planar.colour.shape[1::-1], interpolation=cv2.INTER_AREA)
    error = np.abs(planar.colour.astype(int) - reference)
    assert error.max() <= worst and error.mean() < mean


@pytest.mark.skipif(load.turbo_decoder() is None, reason="libturbojpeg not installed")
def test_planar_decode_of_grey_jpeg_and_corrupt_file(tmp_path, monkeypatch):
    grey = np.tile(np.arange(0, 250, 5, dtype=np.uint8), (40, 1))
    decoded = decode_image(_jpeg(tmp_path, grey, name="g.jpg"))
    assert decoded.colour.shape == (20, 25, 3)
    assert np.array_equal(decoded.grey, _opencv_decode(tmp_path / "g.jpg", monkeypatch).grey)
    data = bytearray((_jpeg(tmp_path, np.full((64, 64, 3), 90, np.uint8))).read_bytes())
    data[200:600] = bytes(400)  # entropy-coded data destroyed, end marker kept
    (tmp_path / "bad.jpg").write_bytes(bytes(data))
    try:
        result = decode_image(tmp_path / "bad.jpg")
    except SolveInputError as err:
        assert "bad.jpg" in str(err)
    else:  # libjpeg may decode garbage without an error; it must still be a whole image
        assert result.grey.shape == (64, 64)


def test_without_turbojpeg_opencv_decodes(tmp_path, monkeypatch):
    image = np.full((48, 64, 3), (40, 120, 200), np.uint8)
    decoded = _opencv_decode(_jpeg(tmp_path, image), monkeypatch)
    assert decoded.grey.shape == (48, 64) and decoded.colour.shape == (24, 32, 3)
    assert np.allclose(decoded.colour[12, 16], (40, 120, 200), atol=3)


@pytest.mark.parametrize("kind", ["grey", "rgb", "rgba-opaque", "rgba-cut-out"])
def test_a_mask_marks_what_its_editor_meant(tmp_path, kind):
    """White on black, in grey, RGB or RGBA with an opaque alpha (which says nothing), or a
    cut-out whose transparent pixels are outside whatever colour they keep."""
    inside = np.zeros((16, 24), bool)
    inside[4:12, 6:18] = True
    grey = inside.astype(np.uint8) * 255
    image = {"grey": grey, "rgb": np.dstack([grey] * 3),
             "rgba-opaque": np.dstack([grey] * 3 + [np.full_like(grey, 255)]),
             "rgba-cut-out": np.dstack([np.full_like(grey, 200)] * 3 + [grey])}[kind]
    cv2.imwrite(str(tmp_path / "mask.png"), image)
    assert np.array_equal(decode_mask(tmp_path / "mask.png"), inside)


def test_a_jpeg_mask_is_cut_at_half_its_code(tmp_path):
    """JPEG keeps no exact zero: its black background rings by a few codes around edges."""
    v, u = np.mgrid[0:48, 0:64]
    inside = (u - 31.5) ** 2 + (v - 23.5) ** 2 < 15.3 ** 2  # a disc: edges across the blocks
    cv2.imwrite(str(tmp_path / "mask.jpg"), inside.astype(np.uint8) * 255,
                [cv2.IMWRITE_JPEG_QUALITY, 75])
    codes = cv2.imread(str(tmp_path / "mask.jpg"), cv2.IMREAD_GRAYSCALE)
    assert (codes[~inside] > 0).sum() > 50  # what "non-zero" would have taken in
    assert np.array_equal(decode_mask(tmp_path / "mask.jpg"), codes >= 128)
    assert (decode_mask(tmp_path / "mask.jpg") != inside).sum() <= 4
