"""The light budget: the exposure arithmetic against hand numbers, the LED on-time limit the
capture and watchdog follow, and the LED-to-room measurement on synthetic frames."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from ledcheck import all_low, on_intervals

from smartflash.core.config import load_config
from smartflash.core.exposure import (
    full_scale_fraction,
    illuminance_lux,
    lambertian_luminance,
    light_budget,
    parse_seconds,
    saturation_luminance,
    shutter_for,
    shutter_text,
)
from smartflash.rig.assembly import build_ring
from smartflash.rig.exposure_check import (
    ExposureError,
    check_exposure,
    longest_exposure_s,
    watchdog_limit_s,
)
from smartflash.rig.leds import LedWatchdogError
from smartflash.rig.light_check import LightMeasure, measure


def config_with(tmp_path, text: str):
    path = tmp_path / "config.toml"
    path.write_text(text)
    return load_config(path)


def test_platform_notes_example_by_hand():
    # R = 0.9, f/8, ISO 100, 1/60 s at 0.75 of saturation needs about 12,000 lux.
    luminance = lambertian_luminance(0.9, 12000.0)
    assert luminance == pytest.approx(3437.7, rel=1e-4)
    assert saturation_luminance(8.0, 100.0, 1 / 60) == pytest.approx(78 * 64 * 60 / 65.0)
    assert full_scale_fraction(luminance, 8.0, 100.0, 1 / 60) == pytest.approx(0.746, abs=1e-3)
    assert shutter_for(0.746, luminance, 8.0, 100.0) == pytest.approx(1 / 60, rel=1e-3)
    assert illuminance_lux(25.0, 500.0) == pytest.approx(100.0)      # I / d^2
    assert illuminance_lux(25.0, 500.0, math.cos(math.radians(60))) == pytest.approx(50.0)


def test_shutter_spellings():
    assert parse_seconds("1/60") == pytest.approx(1 / 60)
    assert parse_seconds('2"') == 2.0 and parse_seconds("0.0100s") == pytest.approx(0.01)
    assert parse_seconds("bulb") is None and parse_seconds("") is None
    assert parse_seconds("0") is None and parse_seconds("1/0") is None
    assert shutter_text(1 / 30) == "1/30 s" and shutter_text(2.5) == "2.5 s"
    assert shutter_text(1 / 3) == "0.33 s" and shutter_text(1 / 7.2) == "1/7 s"
    assert shutter_text(0.0) == "0 s"


def test_shipped_rig_budget_meets_the_issue_target():
    """The BOM's LED (150 cd behind its optic) on the 45 mm ring 45 mm in front of the lens, a
    white card at 300 mm: 258.9 mm from the LED, 9.9 deg incidence -> 2203 lux. The issue asks
    0.75 of full scale at f/5.6, ISO 200 in 1/30 s or less: 1/45 s does it. The shipped
    f/5.6, ISO 100, 1/25 s puts the card at 0.67."""
    budget = light_budget(150.0, distance_mm=300.0, ring_radius_mm=45.0, ring_offset_mm=45.0,
                          aperture=5.6, iso=200.0, shutter_s=1 / 30, reflectance=0.9)
    assert budget.led_distance_mm == pytest.approx(258.94, abs=0.01)
    assert budget.led_lux == pytest.approx(150.0 / 0.25894 ** 2 * 255 / 258.94, rel=1e-5)
    assert budget.needed_s == pytest.approx(1 / 44.7, rel=0.01)
    config = load_config(None)
    shipped = light_budget(config.leds.intensity_cd, distance_mm=300.0, ring_radius_mm=45.0,
                           ring_offset_mm=45.0, aperture=5.6, iso=100.0, shutter_s=1 / 25)
    assert shipped.fraction == pytest.approx(0.671, abs=0.001)
    assert shipped.led_to_room == pytest.approx(budget.led_lux / 20.0)
    at_iso_200 = light_budget(150.0, distance_mm=300.0, ring_radius_mm=45.0, ring_offset_mm=45.0,
                              aperture=5.6, iso=200.0, shutter_s=1 / 50)
    # ISO 100 collects twice ISO 200's electrons: the relative noise falls by about sqrt 2.
    assert shipped.noise_pct == pytest.approx(at_iso_200.noise_pct / math.sqrt(2), rel=0.05)
    line = shipped.line()
    assert "0.67 of full scale" in line and "2203 lux" in line and "noise" in line


def test_old_5mm_led_needs_seconds():
    """The previous BOM's 5 mm LED (about 4 cd) at f/8, ISO 100: the white card needs seconds,
    as the issue computes (3-5 s)."""
    budget = light_budget(4.0, distance_mm=300.0, ring_radius_mm=45.0, ring_offset_mm=45.0,
                          aperture=8.0, iso=100.0, shutter_s=1 / 60)
    assert budget.fraction < 0.01
    assert 3.0 < budget.needed_s < 5.0


def test_budget_refuses_impossible_geometry():
    with pytest.raises(ValueError, match="beyond the ring"):
        light_budget(99.0, distance_mm=40.0, ring_radius_mm=45.0, ring_offset_mm=45.0,
                     aperture=5.6, iso=100.0)
    with pytest.raises(ValueError, match="reflectance"):
        light_budget(99.0, distance_mm=300.0, ring_radius_mm=45.0, ring_offset_mm=45.0,
                     aperture=5.6, iso=100.0, reflectance=1.5)


def test_watchdog_follows_the_exposure(tmp_path):
    config = load_config(None)                       # 1/25 s, settle 0.05, margin 1.2
    assert watchdog_limit_s(config) == pytest.approx(0.05 + 1 / 25 + 1.2)
    check_exposure(config)
    assert longest_exposure_s(config) == pytest.approx(2.0 - 0.05 - 1.2)
    long = config_with(tmp_path, '[camera]\nshutter_speed = "4"\n')
    assert watchdog_limit_s(long) == 2.0              # capped by max_on_s
    own = config_with(tmp_path, '[camera]\nshutter_speed = ""\n')
    assert watchdog_limit_s(own) == 2.0               # the camera's own: only the cap


def test_the_ring_watchdog_cuts_a_stuck_led_at_the_exposure_limit(tmp_path, mock_factory):
    """An LED held past settle + exposure + margin (a camera that never reports its file) is
    forced off by the watchdog at that limit, well before max_on_s."""
    config = config_with(tmp_path, "[leds]\non_margin_s = 0.2\n")
    limit = watchdog_limit_s(config)
    assert limit == pytest.approx(0.05 + 1 / 25 + 0.2)
    ring = build_ring(config, mock_factory)
    try:
        assert ring.max_on_s == limit
        ring.arm()
        with pytest.raises(LedWatchdogError):
            with ring.exposure(0):
                time.sleep(limit + 0.3)
        (held,) = on_intervals(mock_factory, config.leds.pins[0])
        assert limit <= held < limit + 0.1 < config.leds.max_on_s
        assert all_low(mock_factory, list(config.leds.pins))
    finally:
        ring.close()


def test_capture_refuses_an_exposure_beyond_max_on_s(tmp_path):
    config = config_with(tmp_path, '[camera]\nshutter_speed = "4"\n')
    with pytest.raises(ExposureError) as err:
        check_exposure(config)
    text = str(err.value)
    assert "5.25 s" in text and "leds.max_on_s = 2 s" in text
    assert "0.75 s or shorter" in text and "raise leds.max_on_s up to" in text
    assert "too long" in err.value.page_text()


def test_capture_refuses_an_exposure_beyond_the_pulse_rating(tmp_path):
    config = config_with(tmp_path, '[leds]\npulse_max_s = 1.0\nmax_on_s = 5.0\n'
                                   '[camera]\nshutter_speed = "1/2"\n')
    with pytest.raises(ExposureError, match=r"leds.pulse_max_s \(the LED's pulse rating\)"):
        check_exposure(config)
    assert watchdog_limit_s(config) == 1.0
    assert longest_exposure_s(config) == pytest.approx(0.0)
    with pytest.raises(ExposureError, match="lower leds.settle_s or leds.on_margin_s"):
        check_exposure(config)


def test_light_measure_on_synthetic_frames():
    rng = np.random.default_rng(0)
    ambient = np.full((60, 80), 0.05, np.float32) + rng.normal(0, 1e-3, (60, 80)).astype(
        np.float32)
    lit = ambient.copy()
    lit[20:40, 20:60] += 0.6                          # the object, lit 12x the room
    m = measure(ambient, lit)
    assert m.led_level == pytest.approx(0.6, abs=0.01)
    assert m.led_to_room == pytest.approx(12.0, rel=0.02)
    assert m.warnings(3.0) == []
    bright_room = measure(ambient * 10, lit - ambient + ambient * 10)
    assert bright_room.led_to_room == pytest.approx(1.2, rel=0.02)
    assert bright_room.warnings(3.0) == ["dim the room: LED light is 1.2x the room light"]
    dark = LightMeasure(0.004, 3.5).warnings(3.0)
    assert dark == ["LED frames nearly black (0.4 % of full scale): lengthen the exposure or "
                    "fit brighter LEDs"]
    assert LightMeasure(0.004, 3.5).oled_rows(3.0) == ["LED frames too dark",
                                                       "(0.4%): expose longer"]
    assert LightMeasure(0.5, 1.46).oled_rows(3.0) == ["Dim the room: LED",
                                                      "light 1.5x the room"]
    assert LightMeasure(0.5, 1.46).short(3.0) == "room 1.5x"
    assert all(len(row) <= 21 for row in LightMeasure(0.004, 1).oled_rows(3.0))
    assert measure(ambient, ambient).led_level < 0.01
    with pytest.raises(ValueError, match="differ in size"):
        measure(ambient, lit[:10])
