"""SimulatedCamera: real-time exposure of whichever LEDs are on, sensor noise, the Camera
protocol, and a whole capture cycle through the real LED ring on gpiozero mock pins."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from smartflash.core.config import load_config
from smartflash.core.session import SessionStore, read_manifest, verify_session
from smartflash.pipeline.photometry.load import decode_image as decode_linear
from smartflash.rig.camera_api import CameraError, CameraSettings, CapturedFile
from smartflash.rig.capture import CycleSettings, run_capture_cycle
from smartflash.rig.leds import LedRing
from smartflash.sim.camera import SimulatedCamera, build_simulated_camera
from smartflash.sim.camera_model import (
    CameraModel,
    Sensor,
    ShutterTiming,
    decode_image,
)
from smartflash.sim.dng import RawFormat
from smartflash.sim.library import sphere
from smartflash.sim.render import Renderer
from smartflash.sim.simrig import SimRig

SIZE = (96, 64)
MODEL = CameraModel.canon_1200d().scaled(*SIZE)


def make_camera(levels: list[float], rig: SimRig | None = None, **kwargs) -> SimulatedCamera:
    kwargs.setdefault("exposure_s", 0.01)
    cam = SimulatedCamera(sphere(), rig or SimRig.ring(), lambda: levels, MODEL, **kwargs)
    cam.open()
    return cam


def grab(cam: SimulatedCamera) -> np.ndarray:
    captured = cam.capture()[0]
    return decode_image(cam.download(captured))


def test_frame_is_the_lit_led_with_sensor_noise():
    levels = [0.0] * 8
    levels[3] = 1.0
    sensor = Sensor(full_well_e=20000.0, read_noise_e=4.0)
    cam = make_camera(levels, image_format="linear", sensor=sensor, room_lux=0.0)
    cam.shutter_timing = ShutterTiming(jitter_s=0.0)   # the exact APEX time, no curtain error
    frame = grab(cam)
    assert frame.shape == (64, 96, 3)
    assert cam.last_weights.tolist() == [0, 0, 0, 1, 0, 0, 0, 0]
    exposure = cam.exposure                   # f/5.6, ISO 100, "1/25": 2^(-14/3) s
    assert exposure.shutter_s == pytest.approx(2 ** (-14 / 3))
    expected = sensor.expose(Renderer(sphere(), SimRig.ring(), MODEL).render(np.eye(8)[3]),
                             exposure)                                   # vignetted
    mask = expected > 0.05
    # Each raw channel collects its sensitivity's share of the light (red and blue fewer
    # electrons than green); the white-balanced value has that channel's noise.
    sens = np.asarray(RawFormat().sensitivity)
    full_scale_e = 20000.0 * 100.0 / exposure.iso
    electrons = expected[mask][:, None] * full_scale_e * sens
    sigma = np.sqrt(electrons + 16.0) / (full_scale_e * sens)
    z = (frame[mask] - expected[mask][:, None]) / sigma
    # Per pixel within noise; as a whole, unbiased with unit spread (shot + read noise).
    assert np.abs(z).max() < 5.5
    assert abs(z.mean()) < 0.1 and z.std() == pytest.approx(1.0, abs=0.08)


def test_led_off_too_early_gives_a_dimmer_frame():
    levels = [0.0] * 8
    cam = make_camera(levels, exposure_s=0.3, room_lux=0.0, image_format="linear")
    levels[0] = 1.0
    full = grab(cam).mean()
    timer = threading.Timer(0.15, levels.__setitem__, (0, 0.0))
    timer.start()
    half = grab(cam)
    timer.join()
    assert cam.last_weights[0] == pytest.approx(0.5, abs=0.12)
    assert half.mean() / full == pytest.approx(cam.last_weights[0], abs=0.03)
    dark = grab(cam)            # LED already off: only the (zero) room light
    assert cam.last_weights.sum() == 0 and dark.max() < 0.01


def test_capture_really_takes_the_exposure_time_plus_latency():
    cam = make_camera([0.0] * 8, exposure_s=0.05, latency_s=0.05)
    start = time.perf_counter()
    cam.capture()
    assert time.perf_counter() - start >= 0.1


def test_settings_change_brightness_like_a_camera():
    levels = [1.0] + [0.0] * 7
    cam = make_camera(levels, image_format="linear", room_lux=0.0)
    assert cam.configure(CameraSettings(shutter_speed="1/60", iso="100", aperture="8")) == []
    base = grab(cam).mean()
    cam.configure(CameraSettings(shutter_speed="1/30"))
    assert grab(cam).mean() / base == pytest.approx(2.0, rel=0.02)
    cam.configure(CameraSettings(shutter_speed="1/60", iso="200"))
    assert grab(cam).mean() / base == pytest.approx(2.0, rel=0.02)
    cam.configure(CameraSettings(iso="100", aperture="5.6"))
    assert grab(cam).mean() / base == pytest.approx((8 / 5.6) ** 2, rel=0.02)


def test_configure_honours_formats_and_warns_for_the_rest():
    cam = make_camera([0.0] * 8)
    assert cam.configure(CameraSettings(image_format="raw", capture_target="card")) == []
    (raw,) = cam.capture()
    assert raw.name.endswith(".DNG") and cam.capture_target == "card"
    assert cam.download(raw)[:4] == b"II*\x00"
    warnings = cam.configure(CameraSettings(image_format="tiff", shutter_speed="fast",
                                            iso="auto"))
    assert len(warnings) == 3
    assert "tiff" in warnings[0] and "fast" in warnings[1] and "auto" in warnings[2]
    assert cam.image_format == "raw"
    cam.configure(CameraSettings(image_format="jpeg"))
    captured = cam.capture()[0]
    assert captured.name.endswith(".JPG") and cam.download(captured)[:3] == b"\xff\xd8\xff"


def test_files_download_delete_and_errors():
    cam = make_camera([0.0] * 8)
    first, second = cam.capture()[0], cam.capture()[0]
    assert first != second and first.folder == second.folder
    assert cam.download(first) != cam.download(second)      # fresh noise per frame
    cam.delete(first)
    with pytest.raises(CameraError, match=first.name):
        cam.download(first)
    with pytest.raises(CameraError, match="no file"):
        cam.delete(CapturedFile(first.folder, "IMG_9999.JPG"))
    cam.close()
    with pytest.raises(CameraError, match="not open"):
        cam.capture()
    summary = cam.summary()
    assert summary["scene"] == "sphere" and summary["size"] == list(SIZE)


def test_wrong_number_of_levels_is_an_error():
    cam = make_camera([0.0] * 5)
    with pytest.raises(CameraError, match="5 levels for a ring of 8"):
        cam.expose()


def test_renders_are_cached_per_distinct_weights():
    cam = make_camera([0.0] * 8)
    a = cam.render_linear([0, 1, 0, 0, 0, 0, 0, 0])
    assert cam.render_linear([0, 1, 0, 0, 0, 0, 0, 0]) is a
    assert cam.render_linear([0, 0, 1, 0, 0, 0, 0, 0]) is not a
    data = cam.expose()          # not stored on the camera
    assert data[:3] == b"\xff\xd8\xff" and cam._files == {}


def test_capture_cycle_through_led_ring_on_mock_pins(mock_factory, tmp_path):
    config_file = tmp_path / "config.toml"
    config_file.write_text('[camera]\nimage_format = "raw+jpeg"\n[rig]\nring_radius_mm = 60.0\n')
    config = load_config(config_file)
    pins = list(config.leds.pins)
    ring = LedRing(pins, pin_factory=mock_factory, max_on_s=1.0)
    ring.arm()
    camera = build_simulated_camera(
        config, lambda: [float(mock_factory.pin(p).state) for p in pins], size=SIZE,
        exposure_s=0.01)
    assert camera.image_format == "raw+jpeg"
    assert np.hypot(*camera.rig.positions_mm[0, :2]) == pytest.approx(60.0)
    camera.open()
    session = run_capture_cycle(ring, camera, SessionStore(tmp_path / "data").create(),
                                CycleSettings(settle_s=0.001))
    ring.close()
    manifest = read_manifest(session.path)
    assert manifest["status"] == "complete" and verify_session(session.path) == []
    stems = ["ambient"] + [str(i) for i in range(8)]
    assert [r["file"] for r in manifest["images"]] == [f"{s}.{e}" for s in stems
                                                       for e in ("dng", "jpg")]
    jpegs = [decode_image((session.path / f"{s}.jpg").read_bytes()).mean(axis=2)
             for s in stems]
    raws = [decode_linear(session.path / f"{s}.dng").grey.astype(float) for s in stems]
    renderer = Renderer(camera.scene, camera.rig, MODEL)
    for led in range(8):
        renders = [renderer.led_image(k).ravel() for k in range(8)]
        for frames in (jpegs, raws):
            # Each frame correlates best with the render of its own LED.
            scores = [np.corrcoef(frames[led + 1].ravel(), r)[0, 1] for r in renders]
            assert int(np.argmax(scores)) == led
            assert frames[led + 1].mean() > 3 * frames[0].mean()


def test_captured_sphere_pixels_match_hand_radiometry_within_noise():
    # By hand at a few pixels, against a real capture: E = I cos^mu / r^2 lux, the luminance
    # rho E cos(theta) / pi, and full scale at 78 N^2 / (0.65 S t) cd/m^2 (ISO 12232).
    levels = [0.0] * 8
    levels[5] = 1.0
    rig = SimRig.ring(mu=2.0)
    sensor = Sensor(full_well_e=20000.0, read_noise_e=4.0)
    cam = SimulatedCamera(sphere(albedo=0.8), rig, lambda: levels, MODEL, sensor=sensor,
                          room_lux=0.0, image_format="linear", exposure_s=0.01, color=False)
    cam.open()
    frame = grab(cam)
    centre = np.array([0.0, 0.0, 300.0])
    for u, v in [(48, 32), (40, 26), (55, 38), (44, 37)]:
        d = np.array([(u - MODEL.cx) / MODEL.fx, (v - MODEL.cy) / MODEL.fy, 1.0])
        d /= np.linalg.norm(d)
        t = d @ centre - np.sqrt((d @ centre) ** 2 - (centre @ centre - 40.0 ** 2))
        p = t * d
        n = (p - centre) / 40.0
        to_led = rig.positions_mm[5] - p
        r = np.linalg.norm(to_led)
        lux = rig.intensity_cd * rig.gains[5] * (rig.axes[5] @ (-to_led / r)) ** 2 / (r / 1e3) ** 2
        luminance = 0.8 * lux * (n @ to_led / r) / np.pi
        expected = luminance / (78.0 * 5.6 ** 2 / (0.65 * 100.0 / 25.0))
        sigma = np.sqrt(expected * 20000.0 + 16.0) / 20000.0
        assert abs(frame[v, u] - expected) < 5 * sigma + 1 / 65535
