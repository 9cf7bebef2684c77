"""Auto-exposure on the device: before a capture, or once per calibration (metered on the
white card, kept in the calibration file); the exposure in session.json and beside the
capture's progress on the OLED; a camera that refuses the setting keeps its manual exposure
and says so; a camera without a shutter-speed setting is a clear error naming it and the fix.
"""

from __future__ import annotations

from dataclasses import replace

import pytest
import test_appliance_controller
from ledcheck import all_low, max_simultaneous_on, on_intervals
from test_appliance_helpers import fake_beams, fake_calibrate, pump

from smartflash.core.config import load_config
from smartflash.core.exposure import parse_seconds
from smartflash.core.rigfile import load_rig
from smartflash.core.session import SessionStore, read_manifest
from smartflash.core.shutter import Shutter
from smartflash.rig.assembly import build_ring
from smartflash.rig.autoexposure import AutoExposureError, auto_expose
from smartflash.rig.bracket import capture_bracket
from smartflash.rig.exposure_check import led_on_s, longest_exposure_s
from smartflash.sim.camera import CANON_SHUTTER_SPEEDS, build_simulated_camera, mock_led_levels

PINS = [27, 17, 22, 23, 4, 14, 15, 18]
rig = test_appliance_controller.rig          # the appliance on the twin, started


def _config(auto_exposure: str, shutter: str = "1/25"):
    config = load_config()
    return replace(config, capture=replace(config.capture, auto_exposure=auto_exposure),
                   camera=replace(config.camera, shutter_speed=shutter))


def _spy_pages(ctl) -> list[list[str]]:
    """Every page the controller draws from now on, as text lines."""
    seen: list[list[str]] = []
    draw = ctl.current_page

    def spy():
        page = draw()
        seen.append(page.lines)
        return page

    ctl.current_page = spy
    return seen


def _capture(ctl) -> dict:
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "idle", ctl.error
    return read_manifest(ctl.store.sessions()[-1])


def test_always_meters_before_each_capture_and_shows_the_exposure(rig):
    world, ctl = rig(config=_config("always"))
    pages = _spy_pages(ctl)
    manifest = _capture(ctl)
    exposure = manifest["exposure"]
    assert exposure["source"] == "auto" and exposure["shutter_speed"] in CANON_SHUTTER_SPEEDS
    assert 0.5 <= exposure["metering"]["expected_level"] <= 0.75
    # the camera took the metered speed; the frames are exposed at its APEX time
    assert world.camera.summary()["shutter_speed_s"] == pytest.approx(
        Shutter.from_label(exposure["shutter_speed"]).seconds)
    note = f"AE {exposure['shutter_speed']} s"
    progress = [lines for lines in pages if lines[0] == "CAPTURING" and "frame" in lines[1]]
    assert progress and all(lines[3].endswith(note) for lines in progress)
    assert ctl.page == "result" and note in ctl.last_page.lines     # beside the result too


def test_once_per_calibration_meters_the_white_card_and_every_capture_uses_it(rig):
    world, ctl = rig(config=_config("calibration", "1/80"), calibrate=fake_calibrate([]),
                     measure_beams=fake_beams([]))
    # before any calibration: the manual exposure, with the reason
    first = _capture(ctl)["exposure"]
    assert first["source"] == "config" and first["shutter_speed"] == "1/80"
    assert "no metered exposure" in first["note"]
    ctl.post("mode_hold")
    pump(ctl)
    for _ in range(2):
        world.tilt_mirror()
        ctl.post("shutter")
        pump(ctl)
    world.place_card()
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "idle"
    card = read_manifest(sorted((world.data_root / "calibration-sessions").iterdir())[0]
                         / "gains")["exposure"]
    stored = load_rig(ctl.calibration_file()).extra["exposure"]
    assert stored == card and card["source"] == "auto"
    assert card["shutter_speed"] in CANON_SHUTTER_SPEEDS and card["metering"]["led"] == 0
    assert parse_seconds(card["shutter_speed"]) > 1 / 80      # the card wanted more light
    world.place_object()
    pages = _spy_pages(ctl)
    for _ in range(2):                         # every capture, no metering frame of its own
        exposure = _capture(ctl)["exposure"]
        assert exposure["source"] == "calibration" and exposure["calibration"] == "latest.json"
        assert exposure["shutter_speed"] == card["shutter_speed"]
        assert "tries" in exposure["metering"]            # how the card was metered
        assert world.camera.summary()["shutter_speed_s"] == pytest.approx(
            Shutter.from_label(card["shutter_speed"]).seconds)
    progress = [lines for lines in pages if lines[0] == "CAPTURING" and "frame" in lines[1]]
    assert progress and progress[-1][3].endswith(f"cal {card['shutter_speed']} s")


class RefusingShutter:
    """The world's camera, refusing every shutter speed but its own (as a camera in Av or
    with a dial gphoto2 cannot turn does)."""

    def __init__(self, camera) -> None:
        self._camera = camera

    def __getattr__(self, name):
        return getattr(self._camera, name)

    def configure(self, settings):
        if settings.shutter_speed and settings.shutter_speed != "1/25":
            return [f"camera refused shutter speed {settings.shutter_speed!r}: keeps '1/25'"]
        return self._camera.configure(settings)


def test_a_camera_that_refuses_the_speed_keeps_its_manual_exposure_and_says_so(rig):
    world, ctl = rig(config=_config("always"))
    ctl.camera = ctl.capture_service.camera = RefusingShutter(ctl.camera)   # the rig's camera
    pages = _spy_pages(ctl)
    exposure = _capture(ctl)["exposure"]
    assert exposure["source"] == "camera" and exposure["shutter_speed"] == "1/25"
    assert "refused shutter speed" in exposure["note"] and "manual exposure" in exposure["note"]
    assert exposure["metering"]["tries"]                 # it did meter
    assert world.camera.summary()["shutter_speed_s"] == pytest.approx(2 ** (-14 / 3))  # 1/25
    progress = [lines for lines in pages if lines[0] == "CAPTURING" and "frame" in lines[1]]
    assert progress and progress[-1][3].endswith("cam 1/25 s")


def test_a_camera_without_a_shutter_setting_is_an_error_naming_it_and_the_fix(rig):
    world, ctl = rig(config=_config("always"))
    world.camera.current.shutter_speeds = lambda: None       # no 'shutterspeed' widget
    sessions = len(ctl.store.sessions())
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "error" and all_low(world.factory, PINS)
    text = " ".join(ctl.last_page.lines)          # the message wraps over three rows
    assert "no shutter setting" in text and "set its dial to M" in text
    assert len(ctl.store.sessions()) == sessions           # nothing half captured
    with pytest.raises(AutoExposureError) as caught:
        auto_expose(ctl.ring, world.camera, ctl.config)
    message = str(caught.value)
    assert "'shutterspeed'" in message and 'capture.auto_exposure = "off"' in message


def test_a_camera_in_auto_is_told_to_turn_its_dial_to_m(rig):
    """A camera in Auto lists only `Current: auto / Choice: 0 auto`: one line naming the
    setting and the fix, not a bare ValueError."""
    world, ctl = rig(config=_config("always"))
    world.camera.current.shutter_speeds = lambda: ["auto"]
    with pytest.raises(AutoExposureError) as caught:
        auto_expose(ctl.ring, world.camera, ctl.config)
    message = str(caught.value)
    assert "offers no timed speed (auto)" in message and "set its mode dial to M" in message
    assert caught.value.page_text() == "Camera not in M: set its dial to M"
    assert all_low(world.factory, PINS)


def test_the_response_bracket_keeps_the_led_invariants_and_sets_the_shutter_back(
        tmp_path, mock_factory):
    """rig.bracket on the twin's camera: only LED 0, one at a time, each frame inside its
    exposure and the watchdog's limit following each speed (never past what the LEDs take);
    every file kept; the speed in force set again; the ring left as it was."""
    config = load_config()
    camera = build_simulated_camera(config, mock_led_levels(mock_factory, config.leds),
                                    size=(48, 32), exposure_s=0.004, profile="standard")
    camera.open()
    ring = build_ring(config, mock_factory)
    limits = []
    watched = type(ring).exposure

    def exposure(self, index):
        limits.append((camera.shutter_s, self.max_on_s))
        return watched(self, index)

    ring.arm()
    try:
        type(ring).exposure = exposure
        session = SessionStore(tmp_path).create()
        index = capture_bracket(ring, camera, session, config, "1/25")
    finally:
        type(ring).exposure = watched
        ring.close()
    assert all_low(mock_factory, PINS) and max_simultaneous_on(mock_factory, PINS) == 1
    lit = [pin for pin in PINS if on_intervals(mock_factory, pin)]
    assert lit == [config.leds.pins[0]]
    assert len(on_intervals(mock_factory, lit[0])) == len(index) + 1     # + the meter frame
    cover = longest_exposure_s(config)
    for shutter_s, limit in limits[1:]:
        assert shutter_s <= cover and limit == pytest.approx(led_on_s(config, shutter_s))
    assert camera.shutter_s == pytest.approx(2 ** (-14 / 3))        # "1/25" by APEX
    manifest = read_manifest(session.path)
    assert manifest["status"] == "complete" and len(manifest["images"]) == 2 * len(index)
    assert [f["shutter_speed"] for f in manifest["bracket"]["frames"]] == [
        f["shutter_speed"] for f in index]


def test_capture_command_sets_the_calibrations_metered_exposure(tmp_path):
    """`smartflash capture` with capture.auto_exposure = "calibration": the data root's latest
    calibration's exposure; an unreadable calibration is one line naming it."""
    import json

    from smartflash.cli import main

    config = tmp_path / "config.toml"
    config.write_text('[capture]\nauto_exposure = "calibration"\n')
    latest = tmp_path / "data" / "calibration" / "latest.json"
    latest.parent.mkdir(parents=True)
    latest.write_text(json.dumps({"exposure": {"shutter_speed": "1/50", "source": "auto"}}))
    args = ["capture", "--simulate", "--size", "48x32", "--config", str(config),
            "--out", str(tmp_path / "data")]
    assert main(args) == 0
    (session,) = (tmp_path / "data" / "sessions").iterdir()
    exposure = read_manifest(session)["exposure"]
    assert exposure["source"] == "calibration" and exposure["shutter_speed"] == "1/50"
    latest.write_text("{not json")
    assert main(args) == 1
    assert len(list((tmp_path / "data" / "sessions").iterdir())) == 1
