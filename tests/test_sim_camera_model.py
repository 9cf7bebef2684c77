"""Camera model of the twin: optics against OpenCV's own implementation, the sensor's noise
and saturation against their definitions, the encoders round-tripping to linear."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from smartflash.sim.camera_model import (
    CameraModel,
    Exposure,
    Sensor,
    decode_image,
    encode_image,
    encode_jpeg,
    encode_png16,
    file_extension,
    srgb_decode,
    srgb_encode,
)


def test_canon_1200d_defaults():
    cam = CameraModel.canon_1200d()
    assert cam.size == (5184, 3456)
    assert cam.fx == pytest.approx(35.0 / 0.0043)            # 8139.5 px
    assert (cam.cx, cam.cy) == (2591.5, 1727.5)


def test_scaled_keeps_field_of_view():
    full = CameraModel.canon_1200d(k1=-0.1, k2=0.02)
    small = full.scaled(648, 432)
    assert small.fx == pytest.approx(full.fx / 8)
    # The ray through a corner of the image is the same in both (pixel edges line up).
    corner_full = full.rays(np.array(-0.5), np.array(-0.5))
    corner_small = small.rays(np.array(-0.5), np.array(-0.5))
    np.testing.assert_allclose(corner_full, corner_small, atol=1e-12)
    assert (small.k1, small.k2) == (full.k1, full.k2)


def test_project_matches_opencv_with_distortion():
    cam = CameraModel(800, 600, 1000.0, 1010.0, 401.0, 299.0, k1=-0.2, k2=0.05)
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-80, 80, 50), rng.uniform(-60, 60, 50),
                           rng.uniform(250, 400, 50)])
    expected, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(pts), expected.reshape(-1, 2), atol=1e-9)


def test_rays_invert_projection_and_match_undistort_points():
    cam = CameraModel(800, 600, 1000.0, 1000.0, 400.0, 300.0, k1=-0.15, k2=0.03)
    uv = np.array([[0.0, 0.0], [799.0, 599.0], [400.0, 300.0], [123.4, 456.7]])
    rays = cam.rays(uv[:, 0], uv[:, 1])
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    np.testing.assert_allclose(cam.project(rays * 300.0), uv, atol=1e-6)
    und = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist,
                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:], und.reshape(-1, 2), atol=1e-6)


def test_project_rejects_points_behind_camera():
    with pytest.raises(ValueError, match="behind"):
        CameraModel.canon_1200d().project(np.array([0.0, 0.0, -1.0]))


def test_sensor_mean_noise_and_saturation():
    """ISO 12232 by hand: at f/8, ISO 100, 1/60 s full scale is 78 * 64 / (0.65 * 100 / 60)
    = 4608 cd/m^2, so a quarter of it gives a quarter of the full well."""
    sensor = Sensor(full_well_e=10000.0, read_noise_e=5.0)
    base = Exposure(aperture=8.0, iso=100.0, shutter_s=1 / 60)
    value = np.full(200_000, 4608.0 / 4, np.float32)
    out = sensor.expose(value, base, rng=np.random.default_rng(0))
    assert out.mean() == pytest.approx(0.25, abs=1e-3)
    # Shot noise sqrt(N) and read noise add in quadrature (EMVA 1288).
    assert out.std() == pytest.approx(np.sqrt(2500.0 + 25.0) / 10000.0, rel=0.02)
    # ISO 400 at a quarter of the time: the same signal from a quarter of the electrons.
    fast = Exposure(aperture=8.0, iso=400.0, shutter_s=1 / 240)
    out = sensor.expose(value, fast, rng=np.random.default_rng(1))
    assert out.mean() == pytest.approx(0.25, abs=2e-3)
    assert out.std() == pytest.approx(4 * np.sqrt(625.0 + 25.0) / 10000.0, rel=0.02)
    # Twice the time doubles the signal, one stop wider halves the f-number squared.
    assert sensor.expose(np.float32(921.6), Exposure(8.0, 100.0, 1 / 30)) == pytest.approx(
        0.4, rel=1e-5)
    assert sensor.expose(np.float32(921.6), Exposure(5.6, 100.0, 1 / 60)) == pytest.approx(
        0.2 * 64 / 5.6 ** 2, rel=1e-5)
    assert sensor.expose(np.float32(4608.0 * 0.3), Exposure(8.0, 400.0, 1 / 60)) == 1.0
    assert sensor.expose(np.float32(-1.0), base) == 0.0


def test_sensor_matches_the_platform_notes_example():
    """PLATFORM-NOTES: R = 0.9, f/8, ISO 100, 1/60 s at 0.75 of saturation needs ~12,000 lux."""
    luminance = 0.9 * 12000.0 / np.pi
    level = Sensor().expose(np.float32(luminance), Exposure(8.0, 100.0, 1 / 60))
    assert float(level) == pytest.approx(0.75, abs=0.01)


def test_exposure_from_config_falls_back_to_the_shipped_settings():
    shipped = Exposure.shipped()
    # a label's time is the APEX power of two behind it: "1/25" 2^(-14/3) s, "1/125" 2^-7 s
    assert (shipped.aperture, shipped.iso, shipped.shutter_s) == (5.6, 100.0,
                                                                  pytest.approx(2 ** (-14 / 3)))
    mixed = Exposure.from_camera_config({"shutter_speed": "1/125", "iso": "", "aperture": "8"})
    assert mixed == Exposure(8.0, 100.0, 2 ** -7)
    with pytest.raises(ValueError, match="f-number"):
        Exposure(0.0, 100.0, 0.01)


def test_srgb_curve_matches_standard_values():
    # IEC 61966-2-1: linear 0.5 -> 0.7354, 0.0031308 is the knee (12.92 x), 1 -> 1.
    assert float(srgb_encode(0.5)) == pytest.approx(0.735357, abs=1e-5)
    assert float(srgb_encode(0.0031308)) == pytest.approx(0.0031308 * 12.92, rel=1e-5)
    assert float(srgb_encode(1.0)) == pytest.approx(1.0)
    x = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(srgb_decode(srgb_encode(x)), x, atol=2e-6)


def _gradient_image(channels: int) -> np.ndarray:
    y, x = np.mgrid[0:64, 0:96]
    grey = (x / 95.0) ** 2 * 0.9 + 0.05 * (y / 63.0)
    if channels == 1:
        return grey.astype(np.float32)
    return np.stack([grey, grey[::-1] * 0.8, np.full_like(grey, 0.3)], axis=2).astype(np.float32)


@pytest.mark.parametrize("channels", [1, 3])
def test_png16_round_trip_is_exact_to_16_bits(channels):
    img = _gradient_image(channels)
    back = decode_image(encode_png16(img))
    assert back.shape == img.shape
    np.testing.assert_allclose(back, img, atol=0.5 / 65535 + 1e-7)


@pytest.mark.parametrize("channels", [1, 3])
def test_jpeg_round_trips_to_linear_within_quantisation(channels):
    img = _gradient_image(channels)
    back = decode_image(encode_jpeg(img, quality=100))
    assert back.shape == img.shape
    # 8-bit sRGB steps plus JPEG's rounding (for colour also its 8-bit YCbCr transform):
    # within a few codes of the encoded value.
    codes = 2.0 if channels == 1 else 4.0
    err_codes = np.abs(srgb_encode(back) - srgb_encode(img)) * 255
    assert err_codes.max() <= codes
    # In linear terms: at most that many steps of the curve where it is steepest.
    step = np.diff(srgb_decode(np.linspace(0, 1, 256))).max()
    assert np.abs(back - img).max() <= codes * step


def test_encode_image_dispatch_and_errors():
    img = _gradient_image(3)
    assert encode_image(img, "jpeg")[:3] == b"\xff\xd8\xff"
    assert encode_image(img, "linear")[:8] == b"\x89PNG\r\n\x1a\n"
    assert (file_extension("jpeg"), file_extension("linear")) == ("jpg", "png")
    with pytest.raises(ValueError, match="image format"):
        encode_image(img, "tiff")
    with pytest.raises(ValueError, match="not a decodable image"):
        decode_image(b"not an image")
