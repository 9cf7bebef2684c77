"""The light budget on the twin (issue 13's targets): the BOM's LEDs at the config's exposure,
the previous BOM's 5 mm LEDs at the previous exposure, a lit room, and the calculator against
the level the twin's camera actually records."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_appliance_helpers import make_rig, pump

from smartflash.core.config import load_config
from smartflash.core.session import SessionStore, read_manifest
from smartflash.pipeline.calibration.images import read_linear
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.rig.assembly import build_ring, camera_settings, cycle_settings
from smartflash.rig.capture import run_capture_cycle
from smartflash.rig.exposure_check import config_budget
from smartflash.sim.camera import build_simulated_camera, mock_led_levels
from smartflash.sim.library import paper_v
from smartflash.sim.session import render_session

HARDWARE = Path(__file__).resolve().parents[1] / "hardware"
CARD_ALBEDO = 0.85          # the library's paper


def capture(tmp_path, factory, config, scene="sphere", room_lux=20.0, warned=None):
    """One real capture cycle on mock pins with the twin's camera; the session folder."""
    camera = build_simulated_camera(config, mock_led_levels(factory, config.leds), scene=scene,
                                    size=(96, 64), room_lux=room_lux, exposure_s=0.004)
    camera.open()
    assert camera.configure(camera_settings(config)) == []
    ring = build_ring(config, factory)
    try:
        session = SessionStore(tmp_path / "data").create(info={})
        ring.arm()
        run_capture_cycle(ring, camera, session, cycle_settings(config, light_check=True),
                          on_light=warned)
    finally:
        ring.close()
    return session.path


def centre_level(folder: Path, name: str) -> float:
    image = read_linear(folder / f"{name}.jpg")
    h, w = image.shape
    return float(np.median(image[h // 2 - 6:h // 2 + 6, w // 2 - 8:w // 2 + 8]))


def test_bom_leds_put_the_white_card_in_range_and_the_calculator_agrees(tmp_path,
                                                                        mock_factory):
    config = load_config(None)
    folder = capture(tmp_path, mock_factory, config, scene=paper_v(fold_deg=0.0))
    ambient = centre_level(folder, "ambient")
    levels = [centre_level(folder, str(k)) for k in range(8)]
    # The ring's card level; each LED's own differs by its gain (1 +- 0.1: one flux bin).
    assert 0.6 <= np.mean(levels) <= 0.85, levels
    assert all(0.5 <= level <= 0.95 for level in levels), levels
    led = np.mean(levels) - ambient          # the LEDs' own light, gains averaged out
    predicted = config_budget(config, reflectance=CARD_ALBEDO).fraction
    assert abs(led / predicted - 1) < 0.10, (led, predicted)
    light = read_manifest(folder)["light"]
    assert light["warnings"] == [] and light["led_to_room"] > 30


def test_old_5mm_leds_at_the_old_exposure_give_near_black_frames_and_a_warning(tmp_path,
                                                                               mock_factory):
    config = load_config(HARDWARE / "prototype-leds.toml")
    heard = []
    folder = capture(tmp_path, mock_factory, config, warned=heard.append)
    for k in range(8):
        assert np.percentile(read_linear(folder / f"{k}.jpg"), 99.5) < 0.02
    (light,) = heard
    assert light.led_level < 0.01
    assert light.oled_rows(config.leds.min_led_to_room)[0] == "LED frames too dark"
    warnings = read_manifest(folder)["light"]["warnings"]
    assert warnings[0].startswith("LED frames nearly black (0.")


@pytest.mark.parametrize("config_file,room_lux,first_row,logged", [
    (HARDWARE / "prototype-leds.toml", 300.0, "LED frames too dark",
     ["LED frames nearly black", "dim the room: LED light is 0.2x the room light"]),
    (None, 1000.0, "Dim the room: LED", ["dim the room: LED light is 2."]),
])
def test_the_appliance_warns_on_the_oled(tmp_path, mock_factory, config_file, room_lux,
                                         first_row, logged):
    config = load_config(config_file)
    world, appliance = make_rig(tmp_path, mock_factory, config=config, room_lux=room_lux)
    ctl = appliance.controller
    try:
        ctl.start()
        pump(ctl)
        ctl.post("shutter")
        pump(ctl, until=lambda: first_row in ctl.last_page.lines)
        assert ctl.last_page.lines[0] in ("CAPTURING", "SOLVING")
        pump(ctl)
        assert ctl.state == "idle" and ctl.last_page.lines[0].startswith("RESULT")
        assert ctl.light[1] in ctl.last_page.lines
        (session,) = ctl.store.sessions()
        warnings = read_manifest(session)["light"]["warnings"]
        assert [w[:len(start)] for w, start in zip(warnings, logged, strict=True)] == logged
    finally:
        ctl.shutdown()
        appliance.close()


def test_new_leds_in_an_office_do_not_warn(tmp_path, mock_factory):
    config = load_config(None)
    folder = capture(tmp_path, mock_factory, config, room_lux=300.0)
    light = read_manifest(folder)["light"]
    assert light["warnings"] == [] and 3.0 < light["led_to_room"] < 8.0


def _near_error(folder: Path) -> float:
    gt = np.load(folder / "gt_normal.npy")
    near = solve_folder(folder, folder / "near", method="near", calibration=folder / "rig.json")
    solved = (np.load(near.files["inliers"]) >= 3) & np.any(gt != 0, axis=2)
    cosine = np.clip(np.sum(np.load(near.files["normal"]) * gt, axis=-1), -1, 1)[solved]
    return float(np.degrees(np.arccos(cosine)).mean())


@pytest.mark.slow
def test_a_lit_room_costs_the_new_leds_under_a_third_of_a_degree(tmp_path):
    """300 lux of room light on every frame (ambient included) against a dark room, the BOM's
    LEDs at the config's exposure, JPEG frames: the near-light solve after ambient subtraction
    stays within 0.3 deg."""
    errors = {}
    for lux in (0.0, 300.0):
        folder = render_session(tmp_path / f"room-{lux:.0f}", "sphere", size=(324, 216),
                                seed=4, room_lux=lux)
        errors[lux] = _near_error(folder)
    assert errors[300.0] - errors[0.0] <= 0.3, errors
    assert errors[0.0] < 1.5, errors
