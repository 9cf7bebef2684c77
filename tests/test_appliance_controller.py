"""The appliance's flows on the simulated rig: capture -> solve -> result, busy presses,
cancel, camera faults and their messages, calibration, export, systemd notifications."""

from __future__ import annotations

import json
import re
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from ledcheck import all_low, max_simultaneous_on
from test_appliance_helpers import (
    FAKE_GAINS,
    FAKE_TILT,
    QuickSolver,
    fake_beams,
    fake_calibrate,
    make_rig,
    pump,
)

from smartflash.appliance.locate import gains_measured
from smartflash.appliance.machine import ARMED_STATES, with_generated_sections
from smartflash.appliance.notify import Notifier
from smartflash.appliance.states import ALL_STATES
from smartflash.core.config import load_config
from smartflash.core.rigfile import load_rig
from smartflash.core.session import frames_of, read_manifest, verify_session
from smartflash.pipeline.calibration.board import spec_from_config
from smartflash.pipeline.calibration.response import load_response
from smartflash.sim.engine import tone_curve
from smartflash.sim.world import PICTURE_STYLE

PINS = [27, 17, 22, 23, 4, 14, 15, 18]
DOCS = Path(__file__).resolve().parents[1] / "docs" / "state-machine.md"


@pytest.fixture
def rig(tmp_path, mock_factory):
    made = []

    def build(**kwargs):
        world, appliance = make_rig(tmp_path, mock_factory, **kwargs)
        made.append(appliance)
        appliance.controller.start()
        pump(appliance.controller)
        return world, appliance.controller

    yield build
    for appliance in made:
        appliance.controller.shutdown()
        appliance.close()


def test_shutter_captures_solves_and_shows_the_result(rig):
    world, ctl = rig()
    assert ctl.state == "idle" and ctl.camera_status == "connected"
    assert ctl.last_page.lines[0] == "READY  mode FULL"
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "idle"
    (session,) = ctl.store.sessions()
    manifest = read_manifest(session)
    # RAW+JPEG by default: 9 exposures, two files each; the solver got the 8 LEDs
    assert manifest["status"] == "complete" and len(frames_of(manifest)) == 9
    assert {r["role"] for r in manifest["images"]} == {"raw", "jpeg"}
    assert manifest["exposure"]["source"] == "config"
    result = json.loads((session / "results" / "result.json").read_text())
    assert result["leds"] == list(range(8))
    assert verify_session(session) == []
    assert (session / "results" / "result.json").is_file()
    assert ctl.last_page.lines[0].startswith("RESULT")
    assert "fit 100%" in ctl.last_page.lines
    assert max_simultaneous_on(world.factory, PINS) == 1
    assert all_low(world.factory, PINS) and not ctl.ring.armed


def test_mode_press_cycles_the_idle_pages(rig):
    world, ctl = rig()
    titles = []
    for _ in range(3):
        ctl.post("mode_press")
        pump(ctl)
        titles.append(ctl.last_page.lines[0])
    # no result page before a result
    assert titles == ["CAPTURE MODE", "CONTROLS", "READY  mode FULL"]


def test_capture_mode_page_picks_the_mode_the_ready_page_shutter_uses(rig):
    """MODE press to the capture-mode page, SHUTTER there picks the next mode (no capture);
    back on the ready page SHUTTER captures in it: fast = 4 LEDs at 90 deg, fine = every LED
    several times after a metering frame, the exposure recorded."""
    world, ctl = rig(solver=QuickSolver())
    ctl.post("mode_press")
    pump(ctl)
    assert ctl.page == "mode" and "> FULL" in ctl.last_page.lines
    for expected in ("FINE", "FAST"):
        ctl.post("shutter")
        pump(ctl)
        assert ctl.state == "idle" and f"> {expected}" in ctl.last_page.lines
    assert ctl.store.sessions() == []                   # SHUTTER here changed the mode only
    for _ in range(2):
        ctl.post("mode_press")
        pump(ctl)
    assert ctl.last_page.lines[0] == "READY  mode FAST"
    ctl.post("shutter")
    pump(ctl)
    fast = read_manifest(ctl.store.sessions()[-1])
    assert fast["capture"]["mode"] == "fast" and fast["capture"]["leds"] == [0, 2, 4, 6]
    assert sorted({f.led for f in frames_of(fast) if f.led is not None}) == [0, 2, 4, 6]
    ctl.capture_mode = "fine"
    ctl.post("shutter")
    pump(ctl, timeout_s=60.0)
    fine = read_manifest(ctl.store.sessions()[-1])
    assert fine["capture"]["frames_per_led"] == 4 and len(frames_of(fine)) == 4 * 9
    assert fine["exposure"]["source"] == "auto" and fine["exposure"]["shutter_speed"]
    assert 0.5 < fine["exposure"]["metering"]["expected_level"] <= 0.75
    assert max_simultaneous_on(world.factory, PINS) == 1 and all_low(world.factory, PINS)


def test_presses_while_busy_are_ignored_with_feedback_and_hold_cancels(rig):
    world, ctl = rig(solver=QuickSolver(delay_s=0.3))
    ctl.post("shutter")
    pump(ctl, until=lambda: ctl.state == "solving")
    ctl.post("shutter")
    busy = "Hold MODE to cancel"
    pump(ctl, timeout_s=2.0, until=lambda: busy in ctl.last_page.lines)
    assert ctl.state == "solving" and len(ctl.store.sessions()) == 1
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.state == "idle"
    assert ctl.result is None and len(ctl.store.sessions()) == 1
    assert not (ctl.store.sessions()[0] / "results" / "result.json").exists()


def test_camera_held_by_another_program_is_named_and_recovers(rig):
    world, ctl = rig()
    world.camera.claimed = True
    ctl.camera_open = False
    ctl.camera_status = "not connected"
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "error"
    assert "Another program holds" in ctl.last_page.lines[1]
    assert all_low(world.factory, PINS)
    world.camera.claimed = False
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.state == "idle"
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "idle" and ctl.camera_status == "connected"


def test_camera_unplugged_mid_cycle_keeps_the_partial_session(rig):
    world, ctl = rig()
    original = world.camera.capture
    count = [0]

    def unplug_after_three():
        count[0] += 1
        if count[0] == 4:
            world.camera.unplugged = True
        return original()

    world.camera.capture = unplug_after_three
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "error"
    assert ctl.error[0] == "Camera disconnected or asleep."
    assert all_low(world.factory, PINS) and not ctl.ring.armed
    (session,) = ctl.store.sessions()
    assert read_manifest(session)["status"] == "incomplete"
    assert verify_session(session) == []
    world.camera.unplugged = False
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.state == "idle"


def _capture_poses(world, ctl, poses: int = 2) -> None:
    ctl.post("mode_hold")
    pump(ctl)
    for k in range(poses):
        assert ctl.state == "guiding" and ctl.last_page.lines[0] == f"CALIBRATE pose {k + 1}/2"
        world.tilt_mirror()
        ctl.post("shutter")
        pump(ctl)


def test_calibration_guides_each_pose_and_the_gain_card_and_saves_latest(rig):
    calls, gain_calls, seen = [], [], {}
    world, ctl = rig(calibrate=fake_calibrate(calls, seen), measure_beams=fake_beams(gain_calls))
    _capture_poses(world, ctl)
    assert ctl.state == "gain_guide" and ctl.last_page.lines[0] == "CALIBRATE gains"
    assert "Hold MODE: skip" in ctl.last_page.lines and all_low(world.factory, PINS)
    world.place_card()
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "idle"
    (dirs,) = calls
    assert [d.name for d in dirs] == ["pose-0", "pose-1"]
    (gain_call,) = gain_calls
    assert gain_call["folder"] == dirs[0].parent / "gains"
    assert gain_call["aim_mm"] == (0.0, 0.0, ctl.config.rig.working_distance_mm)
    for d in [*dirs, gain_call["folder"]]:
        names = sorted(p.name for p in d.iterdir() if p.suffix == ".jpg")
        assert names == sorted(["ambient.jpg", *(f"{i}.jpg" for i in range(8))])
        assert verify_session(d) == []
    assert seen == {"board": spec_from_config(ctl.config),
                    "led_radius_mm": ctl.config.calibration.led_radius_mm}
    latest = ctl.calibration_file()
    assert latest is not None and (latest.parent / f"{dirs[0].parent.name}.json").is_file()
    saved = load_rig(latest)
    assert saved.gains.tolist() == FAKE_GAINS.tolist() and saved.extra["gains_measured"]
    assert saved.positions_mm.shape == (8, 3) and saved.K.shape == (3, 3)
    # the fitted beams are written with them (no longer the assumed nominal ones)
    assert gain_call["mu_start"] == pytest.approx(4.82, abs=0.01)      # the 60 deg optic
    assert [led.mu for led in saved.leds] == pytest.approx(3.4 + 0.05 * np.arange(8))
    assert [led.extra["aim_offset_deg"] for led in saved.leds] == FAKE_TILT.tolist()
    assert "emission" not in saved.extra and saved.extra["beams"]["session"].endswith("gains")
    # the card's response bracket: the camera's list, within the LED cover, 8 stops; the
    # curve fitted from it is stored and linearised the card's frames for the beam fit
    bracket = json.loads((dirs[0].parent / "response" / "bracket.json").read_text())
    seconds = [f["shutter_s"] for f in bracket["frames"]]
    assert len(seconds) >= 15 and seconds == sorted(seconds, reverse=True)
    assert np.log2(seconds[0] / seconds[-1]) == pytest.approx(8.0, abs=0.5)
    assert {f["shutter_speed"] for f in bracket["frames"]} <= set(world.camera.shutter_speeds())
    assert verify_session(dirs[0].parent / "response") == []
    response = saved.extra["response"]
    assert response["frames"] == len(seconds) and response["session"].endswith("response")
    lut = gain_call["lut"]
    stored = load_response(latest).luma_lut.astype(int)     # rounded to 6 digits in JSON
    assert lut is not None and np.abs(lut.astype(int) - stored).max() <= 1
    # the twin's measured Canon curve, not sRGB: its mid-tones need far less light for a code
    # (code 128: 0.119 of code 254's exposure, sRGB 0.218)
    truth = np.interp(np.arange(256), tone_curve(np.linspace(0, 1, 65536), PICTURE_STYLE) * 255,
                      np.linspace(0, 1, 65536))
    for code in (64, 128, 192):
        assert lut[code] / 65535 == pytest.approx(truth[code] / truth[254], rel=0.06), code
    assert lut[128] / 65535 < 0.15
    assert ctl.camera.summary()["shutter_speed_s"] == pytest.approx(2 ** (-14 / 3))  # 1/25
    # the OLED shows the result: each LED's aim offset, mu and gain, 4 a page
    assert ctl.last_page.lines[:3] == ["LED BEAMS", "8 LEDs measured", "fit error 0.9%"]
    ctl.post("mode_press")
    pump(ctl)
    assert ctl.last_page.lines[:3] == ["LED BEAMS 1/2", "# aim R/D   wide gain",
                                       "0 +1.5 -0.5  3.4 1.10"]
    ctl.post("mode_press")
    pump(ctl)
    assert ctl.last_page.lines[0] == "LED BEAMS 2/2"
    assert ctl.last_page.lines[5] == "7 -3.0 +0.1  3.8 1.00"
    for _ in range(3):                        # capture mode, controls, the ready page
        ctl.post("mode_press")
        pump(ctl)
    assert ctl.last_page.lines[1].startswith("Calib: ") and ctl.last_page.lines[1].endswith(
        " old")
    assert "none" not in ctl.last_page.lines[1]
    assert max_simultaneous_on(world.factory, PINS) == 1 and all_low(world.factory, PINS)


def test_holding_mode_at_the_gain_card_skips_the_gains(rig):
    gain_calls = []
    world, ctl = rig(calibrate=fake_calibrate([]), measure_beams=fake_beams(gain_calls))
    _capture_poses(world, ctl)
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.state == "idle" and gain_calls == []
    saved = load_rig(ctl.calibration_file())
    assert saved.gains.tolist() == [1.0] * 8 and not saved.extra.get("gains_measured")
    # the beams as built: aimed at the working distance, the configured LED's mu, assumed
    aim = np.array([0.0, 0.0, ctl.config.rig.working_distance_mm])
    for led in saved.leds:
        expected = (aim - led.position_mm) / np.linalg.norm(aim - led.position_mm)
        assert np.allclose(led.axis, expected) and led.mu == pytest.approx(4.82, abs=0.01)
    assert saved.extra["emission"]["assumed"] is True
    assert ctl.last_page.lines[0] == "BEAMS assumed"
    for _ in range(3):                        # capture mode, controls, the ready page
        ctl.post("mode_press")
        pump(ctl)
    assert ctl.last_page.lines[1].endswith("no gains")
    assert not list((ctl.data_root / "calibration-sessions").glob("*/gains"))


@pytest.mark.parametrize(("extra", "gains", "measured"), [
    ({"gains_measured": True}, [1.0] * 8, True), ({"gains_measured": False}, [1.0] * 8, False),
    ({}, [1.1, 0.9] * 4, True), ({}, [1.0] * 8, False)])
def test_a_calibration_says_whether_its_gains_were_measured(tmp_path, extra, gains, measured):
    from smartflash.appliance.locate import gains_measured
    from smartflash.core.rigfile import Led, Rig, save_rig

    path = tmp_path / "calib.json"
    save_rig(path, Rig(np.eye(3), np.zeros(5), [Led(np.array([0.0, 0.0, 1.0]), g)
                                               for g in gains], extra=extra))
    assert gains_measured(path) is measured
    path.write_text("{not json")
    assert gains_measured(path) is False


def test_a_failed_gain_measurement_keeps_the_positions_and_resumes_at_the_card(rig):
    from smartflash.pipeline.calibration.errors import CalibrationError

    calls, gain_calls = [], []
    measure = fake_beams(gain_calls)

    def no_board_first(folder, *args, **kwargs):
        if not gain_calls:
            gain_calls.append("failed")
            raise CalibrationError(f"{folder}/ambient.jpg: board not found")
        return measure(folder, *args, **kwargs)

    world, ctl = rig(calibrate=fake_calibrate(calls), measure_beams=no_board_first)
    _capture_poses(world, ctl)
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "error" and "board not found" in ctl.last_page.text
    saved = load_rig(ctl.calibration_file())
    assert saved.positions_mm.shape == (8, 3) and saved.gains.tolist() == [1.0] * 8
    assert not saved.extra.get("gains_measured")
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.state == "gain_guide"                 # the card again, not pose 1
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "idle" and gains_measured(ctl.calibration_file())
    assert len(calls) == 2 and calls[0] == calls[1]   # the same two poses both times
    folders = sorted(p.name for p in calls[0][0].parent.iterdir())
    assert folders == ["gains", "gains-retake1", "pose-0", "pose-1", "response",
                       "response-retake1"]


def test_a_fault_during_the_gain_capture_resumes_at_the_gain_step(rig):
    calls = []
    world, ctl = rig(calibrate=fake_calibrate(calls), measure_beams=fake_beams([]))
    _capture_poses(world, ctl)
    world.camera.unplugged = True
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "error" and all_low(world.factory, PINS)
    world.camera.unplugged = False
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.state == "gain_guide" and len(ctl.calibration.dirs) == 2
    world.place_card()
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "idle" and gains_measured(ctl.calibration_file())
    assert [d.name for d in calls[0]] == ["pose-0", "pose-1"]


def test_a_fault_during_a_pose_resumes_at_that_pose(rig):
    world, ctl = rig(calibrate=fake_calibrate([]), measure_beams=fake_beams([]))
    ctl.post("mode_hold")
    pump(ctl)
    ctl.post("shutter")
    pump(ctl)
    world.camera.unplugged = True
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "error"
    world.camera.unplugged = False
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.state == "guiding" and ctl.last_page.lines[0] == "CALIBRATE pose 2/2"
    assert [d.name for d in ctl.calibration.dirs] == ["pose-0"]


def test_an_led_seen_too_rarely_names_the_pose_to_retake_and_resumes_there(rig):
    from smartflash.pipeline.calibration.errors import LedNotSeenError

    calls = []
    ok = fake_calibrate(calls)

    def led_3_once(pose_dirs, intrinsics, board, progress, *, led_radius_mm, cancel=None):
        if not calls:
            calls.append(list(pose_dirs))
            raise LedNotSeenError(f"LED 3: usable in 1 of 2 pose(s), need 2 ({pose_dirs[1]}/"
                                  "3.jpg: no spot); retake pose 2", 3, [1], 1)
        return ok(pose_dirs, intrinsics, board, progress, led_radius_mm=led_radius_mm,
                  cancel=cancel)

    gain_calls = []
    world, ctl = rig(calibrate=led_3_once, measure_beams=fake_beams(gain_calls))
    _capture_poses(world, ctl)
    world.place_card()
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "error"
    assert "LED 3 seen in 1 pose(s): retake pose 2" in " ".join(ctl.last_page.lines[1:4])
    assert ctl.last_page.lines[-1] == "Hold MODE: retake"
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.state == "guiding" and ctl.last_page.lines[0] == "AGAIN pose 2/2"
    assert "Tilt so LED 3's spot" in ctl.last_page.lines
    world.tilt_mirror()
    ctl.post("shutter")
    pump(ctl)                                         # straight on to locating: card kept
    assert ctl.state == "idle" and gains_measured(ctl.calibration_file())
    assert [d.name for d in calls[1]] == ["pose-0", "pose-1-retake1"]
    assert calls[0][1].is_dir()                       # the first pose-1 is kept, not reused
    assert len(gain_calls) == 1 and all_low(world.factory, PINS)


def test_calibration_uses_the_configured_board_and_poses(rig, tmp_path):
    path = tmp_path / "board.toml"
    path.write_text("[calibration]\nposes = 3\nled_radius_mm = 3.5\n"
                    "[calibration.board]\nsquares_x = 11\nsquares_y = 9\nsquare_mm = 22.0\n")
    config = load_config(path)
    seen = {}
    world, ctl = rig(calibrate=fake_calibrate([], seen), measure_beams=fake_beams([]),
                     config=config, poses=None)
    assert ctl.poses == 3 and world.poses_count == 3
    assert (world.board.squares_x, world.board.square_mm) == (11, 22.0)
    assert world.look.led_radius_mm == 3.5
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.last_page.lines[0] == "CALIBRATE pose 1/3"
    for _ in range(3):              # the calibration double needs no mirror in view
        ctl.post("shutter")
        pump(ctl)
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.state == "idle"
    assert seen["board"].squares_x == 11 and seen["board"].square_mm == 22.0
    assert seen["led_radius_mm"] == 3.5


def test_abandoned_calibration_returns_to_idle(rig):
    world, ctl = rig(calibrate=fake_calibrate([]))
    ctl.post("mode_hold")
    pump(ctl)
    ctl.post("mode_hold")
    pump(ctl)
    assert ctl.state == "idle" and ctl.calibration_file() is None


def test_inserting_a_stick_exports_new_sessions(rig):
    world, ctl = rig()
    ctl.post("shutter")
    pump(ctl)
    world.insert_stick()
    pump(ctl)
    assert ctl.state == "idle"
    (session,) = ctl.store.sessions()
    assert read_manifest(session)["exports"][0]["verified"]
    copied = world.stick_files() / "smartflash" / session.name
    assert (copied / "0.jpg").read_bytes() == (session / "0.jpg").read_bytes()
    assert "Exported 1 session(s)" in ctl.last_page.lines
    calibration = world.stick_files() / "smartflash" / "calibration" / "intrinsics.json"
    assert calibration.read_bytes() == (ctl.data_root / "calibration" /
                                        "intrinsics.json").read_bytes()


def test_a_stick_with_nothing_new_gets_its_collection_page_rebuilt(rig):
    """Re-inserting a stick with nothing new to export is an export attempt all the same:
    the collection page lists exactly the sessions on the stick as they are now (one was
    deleted on a desktop), and the appliance settles with the stick in."""
    world, ctl = rig()
    for _ in range(2):
        ctl.post("shutter")
        pump(ctl)
    world.insert_stick()
    pump(ctl)
    first, second = ctl.store.sessions()
    index = world.stick_files() / "smartflash" / "index.html"
    listed = lambda: re.findall(r'<li class="session" data-session="([^"]+)"',  # noqa: E731
                                index.read_text())
    assert listed() == [second.name, first.name]
    world.remove_stick()
    pump(ctl)
    shutil.rmtree(world.stick_files() / "smartflash" / first.name)
    world.insert_stick()
    pump(ctl)
    assert ctl.state == "idle" and ctl.last_export.sessions == []
    assert listed() == [second.name]
    assert "Stick: all exported" in ctl.last_page.lines
    written = index.stat().st_mtime_ns
    pump(ctl)                       # no export again and again while the stick stays
    assert ctl.state == "idle" and index.stat().st_mtime_ns == written


def test_stick_pulled_mid_copy_is_an_error_and_resumes(rig, tmp_path):
    from smartflash.appliance.export import Exporter

    class SlowExporter(Exporter):
        def run(self, dirs, stick, *, present, progress, cancel, calibration):
            def slow(done, total, label):
                time.sleep(0.05)
                progress(done, total, label)
            return super().run(dirs, stick, present=present, progress=slow, cancel=cancel,
                               calibration=calibration)

    world, ctl = rig(exporter=SlowExporter(chunk_bytes=512))
    ctl.post("shutter")
    pump(ctl)
    world.insert_stick()
    pump(ctl, until=lambda: ctl.state == "exporting" and ctl.progress[0] > 0.2)
    world.remove_stick()
    pump(ctl)
    assert ctl.state == "error" and ctl.error[1] == "Re-insert to resume"
    names = [p.name for p in world.stick_files().rglob("*") if p.is_file()]
    assert any(n.endswith(".part") for n in names)
    world.insert_stick()                 # no MODE hold: re-inserting the stick resumes
    # RAW+JPEG: twice the files in 512-byte chunks at 50 ms each
    pump(ctl, timeout_s=60.0, until=lambda: ctl.state == "idle" and ctl.last_export is not None)
    assert ctl.state == "idle"
    names = [p.name for p in world.stick_files().rglob("*") if p.is_file()]
    assert not any(n.endswith(".part") for n in names)
    (session,) = ctl.store.sessions()
    assert read_manifest(session)["exports"][0]["verified"]


def test_a_pull_seen_by_the_poll_before_the_export_fails_still_resumes(rig):
    """The export job notices the pull only after the main loop's poll has seen the stick
    go (the order a loaded Pi gives): re-inserting the stick still resumes."""
    from smartflash.appliance.export import Exporter

    held = []

    class LateExporter(Exporter):
        def run(self, dirs, stick, *, present, progress, cancel, calibration):
            def late_present():
                if present():
                    return True
                deadline = time.monotonic() + 10.0
                while held[0].stick is not None and time.monotonic() < deadline:
                    time.sleep(0.01)          # the poll has cleared its marks by now
                return False

            def slow(done, total, label):
                time.sleep(0.05)
                progress(done, total, label)
            return super().run(dirs, stick, present=late_present, progress=slow,
                               cancel=cancel, calibration=calibration)

    world, ctl = rig(exporter=LateExporter(chunk_bytes=512))
    held.append(ctl)
    ctl.post("shutter")
    pump(ctl)
    world.insert_stick()
    pump(ctl, until=lambda: ctl.state == "exporting" and ctl.progress[0] > 0.2)
    world.remove_stick()
    pump(ctl, until=lambda: ctl.state == "error")
    assert ctl.stick is None and ctl.error[1] == "Re-insert to resume"
    world.insert_stick()
    pump(ctl, timeout_s=60.0, until=lambda: ctl.state == "idle" and ctl.last_export is not None)
    (session,) = ctl.store.sessions()
    assert read_manifest(session)["exports"][0]["verified"]


def test_a_damaged_session_is_named_on_the_oled_and_the_rest_exported(rig):
    world, ctl = rig()
    for _ in range(2):
        ctl.post("shutter")
        pump(ctl)
    damaged, good = ctl.store.sessions()
    data = bytearray((damaged / "4.jpg").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (damaged / "4.jpg").write_bytes(bytes(data))
    world.insert_stick()
    pump(ctl)
    assert ctl.state == "idle"
    assert read_manifest(good)["exports"] and not read_manifest(damaged)["exports"]
    lines = ctl.last_page.lines
    assert lines[:4] == ["EXPORT", "Exported 1 session(s)", "Skipped 1 damaged:", damaged.name]
    assert all(len(line) <= 21 for line in lines)
    # settled: the damaged session is not offered again and again while the stick stays
    exports = len(list(world.stick_files().rglob("session.json")))
    pump(ctl)
    assert len(list(world.stick_files().rglob("session.json"))) == exports
    ctl.post("mode_press")
    pump(ctl)
    assert ctl.last_page.lines[0] == "CAPTURE MODE"


def test_broken_display_never_stops_the_appliance(rig):
    world, ctl = rig()
    world.oled.broken = True
    ctl.post("shutter")
    pump(ctl)
    assert ctl.state == "idle" and not ctl.display.ok
    world.oled.broken = False
    ctl.post("mode_press")
    pump(ctl)
    assert ctl.display.ok


def test_systemd_notifications(rig, tmp_path):
    address = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(address)
    server.settimeout(2.0)
    try:
        notifier = Notifier({"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "200000"})
        world, ctl = rig(notifier=notifier)
        messages = []
        server.setblocking(False)

        def drain():
            try:
                while True:
                    messages.append(server.recv(4096).decode())
            except BlockingIOError:
                pass

        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            ctl.step(timeout=0.02)
            drain()
        ctl.shutdown()
        drain()
    finally:
        server.close()
    assert messages[0].startswith("READY=1\nSTATUS=ready")
    assert messages.count("WATCHDOG=1") >= 3
    assert "STATUS=idle; camera connected" in messages
    assert messages[-1] == "STOPPING=1"


def test_state_diagram_and_table_in_the_docs_are_current():
    doc = DOCS.read_text(encoding="utf-8")
    assert with_generated_sections(doc) == doc


def test_every_state_object_is_wired_consistently():
    names = {state.name for state in ALL_STATES}
    assert len(names) == len(ALL_STATES)
    for state in ALL_STATES:
        for go in state.transitions:
            assert go.dest in names, (state.name, go)
        if state.done is not None:   # a job's result has an edge out of its own state
            assert any(go.trigger == state.done for go in state.transitions), state.name
        if state.armed:              # the ring is armed only for a job that exposes
            assert state.done is not None, state.name
    assert ARMED_STATES == {"capturing", "calibrating", "gain_capture"}
