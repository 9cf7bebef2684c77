"""Burst capture: LEDs follow the X-sync pulses of a camera in continuous drive.

The twin's virtual-time camera (smartflash.sim.burst) runs hundreds of bursts in seconds; the
ring is the real LedRing on MockFactory pins, the images are the twin's, checked by the real
sync check.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from ledcheck import all_low, max_simultaneous_on, on_intervals
from test_appliance_helpers import make_rig, pump

from smartflash.core.config import load_config
from smartflash.core.rigfile import nominal_positions
from smartflash.core.session import SessionStore, read_manifest, verify_session
from smartflash.pipeline.photometry.sync_check import check_frames
from smartflash.rig.assembly import build_ring, cycle_settings
from smartflash.rig.burst import BurstError, BurstTiming, _frame_stems, run_burst_cycle
from smartflash.rig.camera_api import CapturedFile
from smartflash.rig.sync import XSync
from smartflash.sim.burst import BurstFaults, ContinuousDrive, VirtualBurstCamera
from smartflash.sim.camera import build_simulated_camera, mock_led_levels

CONFIG = load_config(None)
POSITIONS = nominal_positions(CONFIG.rig, len(CONFIG.leds.pins))
AZIMUTHS = np.arctan2(POSITIONS[:, 1], POSITIONS[:, 0])
PINS = list(CONFIG.leds.pins)


@pytest.fixture
def rig(mock_factory, tmp_path):
    ring = build_ring(CONFIG, mock_factory)
    camera = build_simulated_camera(CONFIG, mock_led_levels(mock_factory, CONFIG.leds),
                                    size=(96, 64), image_format="jpeg")   # bursts are JPEG
    camera.open()
    camera.shutter_s = 1 / 30
    ring.arm()
    yield ring, camera, SessionStore(tmp_path)
    ring.close()


def burst(rig, faults=None, seed=0, frame_rate=3.0, shutter_lag_s=0.1):
    ring, camera, store = rig
    virtual = VirtualBurstCamera(camera, frame_rate, shutter_lag_s=shutter_lag_s,
                                 faults=faults or BurstFaults(), seed=seed)
    session = store.create()
    timing = BurstTiming(frame_rate=frame_rate, exposure_s=camera.shutter_s)
    try:
        record = run_burst_cycle(ring, virtual, virtual, session, timing,
                                 cycle_settings(CONFIG), AZIMUTHS)
    except BurstError as err:
        return session, virtual, err
    return session, virtual, record


def frame_weights(virtual: VirtualBurstCamera) -> np.ndarray:
    return np.array([virtual._weights(t, t + virtual.camera.shutter_s) for t in virtual.opens])


def test_every_frame_is_lit_by_its_led_alone_in_jittered_bursts(rig):
    """40 here (each burst fsyncs 10 files); bench/bench_burst.py runs 200."""
    rng = np.random.default_rng(7)
    on_times = []
    for seed in range(40):
        faults = BurstFaults(jitter_s=float(rng.uniform(0.0, 0.05)))
        session, virtual, record = burst(rig, faults, seed=seed,
                                         frame_rate=float(rng.uniform(2.8, 3.2)),
                                         shutter_lag_s=float(rng.uniform(0.05, 0.3)))
        assert not isinstance(record, Exception), record
        weights = frame_weights(virtual)
        expected = np.zeros((9, 8))
        expected[np.arange(1, 9), np.arange(8)] = 1.0
        np.testing.assert_allclose(weights, expected, atol=1e-9)
        assert session.complete and verify_session(session.path) == []
        on_times.extend(record.on_times())
        assert record.camera_s <= 3.5
    assert max(on_times) <= 0.45
    assert max_simultaneous_on(None, list(CONFIG.leds.pins)) <= 1


def test_the_session_names_frames_by_led_and_records_the_burst(rig):
    session, _, record = burst(rig)
    names = [(r["file"], r["led"]) for r in session.manifest["images"]]
    assert names == [("ambient.jpg", None)] + [(f"{k}.jpg", k) for k in range(8)]
    summary = session.manifest["burst"]
    assert summary["sync_pulses"] == 9 and summary["frames"] == 9
    assert session.manifest["capture"]["trigger"] == "burst"
    assert summary["edges_s"][1] == pytest.approx(1 / 3, abs=1e-4)


@pytest.mark.parametrize("faults", [
    BurstFaults(dropped=frozenset({0})),
    BurstFaults(dropped=frozenset({4})),
    BurstFaults(dropped=frozenset({8})),
    BurstFaults(doubled={3: 0.004}),       # a bouncing contact
    BurstFaults(doubled={3: 0.15}),
    BurstFaults(doubled={3: 0.2}),         # further apart than half an interval
    BurstFaults(doubled={8: 0.25}),        # after the last frame
    BurstFaults(slow={2: 0.2}),
    BurstFaults(slow={5: 0.35}),
    BurstFaults(stop_after=5),
    BurstFaults(stop_after=8),
], ids=lambda f: repr(f)[12:60])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_injected_fault_is_detected_and_leaves_the_leds_low(rig, faults, seed):
    ring = rig[0]
    faults = BurstFaults(**{**faults.__dict__, "jitter_s": 0.05})
    session, virtual, outcome = burst(rig, faults, seed=seed)
    assert ring.states() == [False] * 8
    assert verify_session(session.path) == []
    if isinstance(outcome, BurstError):
        assert not session.complete and session.manifest["error"]
        return
    # Only a late callback may pass, and only when every frame was still lit by its own LED
    # alone: detected as off the rhythm, recorded, and the frames are right.
    assert faults.slow and session.manifest["burst"]["warnings"], faults
    expected = np.zeros((9, 8))
    expected[np.arange(1, 9), np.arange(8)] = 1.0
    np.testing.assert_allclose(frame_weights(virtual), expected, atol=1e-9)


def test_a_release_let_go_late_gives_extra_dark_frames_kept_as_ambient(rig):
    session, virtual, record = burst(rig, BurstFaults(release_lag_s=0.35))
    assert not isinstance(record, Exception), record
    assert len(record.extra_edges) == 1 and session.complete
    extra = session.manifest["images"][-1]
    assert (extra["file"], extra["led"], extra["frame"]) == ("ambient-1.jpg", None, 1)
    assert frame_weights(virtual)[-1].sum() == 0.0


def test_timings_that_cannot_work_are_refused_before_any_led_goes_on(rig):
    ring = rig[0]
    too_long = BurstTiming(frame_rate=3.0, exposure_s=0.25)
    assert "leaves no time to switch" in too_long.problems(2.0)[0]
    assert "max_on_s" in BurstTiming(frame_rate=3.0, exposure_s=1 / 30).problems(0.3)[0]
    session = rig[2].create()
    virtual = VirtualBurstCamera(rig[1])
    with pytest.raises(BurstError, match="no time to switch"):
        run_burst_cycle(ring, virtual, virtual, session, too_long, cycle_settings(CONFIG),
                        AZIMUTHS)
    assert virtual._release is None     # the camera was never released


def _frames(rig, order):
    """Linear grey frames of the twin: ambient, then lit by `order`."""
    camera = rig[1]
    frames = [camera.render_linear(np.zeros(8))]
    for led in order:
        weights = np.zeros(8)
        if led is not None:
            weights[led] = 1.0
        frames.append(camera.render_linear(weights))
    return [np.asarray(f, float) if f.ndim == 2 else np.asarray(f, float).mean(axis=2)
            for f in frames]


def test_the_image_check_accepts_the_plan_and_names_a_frame_out_of_step(rig):
    leds = [None, *range(8)]
    assert check_frames(_frames(rig, range(8)), leds, AZIMUTHS) == []
    shifted = _frames(rig, [0, 1, 2, 2, 3, 4, 5, 6])      # one pulse lost after frame 3
    problems = check_frames(shifted, leds, AZIMUTHS)
    assert any(p.startswith("frame 4 is lit from LED 2's side") for p in problems), problems
    assert len(problems) >= 5


def test_the_image_check_flags_a_lit_ambient_and_a_half_lit_frame(rig):
    leds = [None, *range(8)]
    frames = _frames(rig, range(8))
    lit_ambient = [frames[3], *frames[1:]]
    assert any("should be dark" in p for p in check_frames(lit_ambient, leds, AZIMUTHS))
    half = list(frames)
    half[5] = frames[0] + 0.3 * (frames[5] - frames[0])
    assert any(p.startswith("frame 5 (LED 4) has 3") and "only part" in p
               for p in check_frames(half, leds, AZIMUTHS))


def test_xsync_queues_falling_edges_of_the_optocoupler_line(mock_factory):
    sync = XSync(CONFIG.capture.xsync_pin, pin_factory=mock_factory)
    pin = mock_factory.pin(CONFIG.capture.xsync_pin)
    assert not sync.closed_now
    for _ in range(3):
        pin.drive_low()
        pin.drive_high()
    first = sync.next_edge(sync.now() + 0.1)
    assert first is not None and sync.clear() == 2
    assert sync.next_edge(sync.now() + 0.05) is None
    sync.close()


def test_a_real_time_burst_through_the_mock_sync_pin(rig, mock_factory):
    ring, camera, store = rig
    sync = XSync(CONFIG.capture.xsync_pin, pin_factory=mock_factory)
    pin = mock_factory.pin(CONFIG.capture.xsync_pin)
    drive = ContinuousDrive(camera, lambda closed: pin.drive_low() if closed else
                            pin.drive_high(), frame_rate=3.0, shutter_lag_s=0.05)
    camera.shutter_s = 0.02
    session = store.create()
    # Real threads on a shared machine: allow 100 ms of scheduling lateness.
    timing = BurstTiming(frame_rate=3.0, exposure_s=0.02, jitter_s=0.1)
    record = run_burst_cycle(ring, drive, sync, session, timing, cycle_settings(CONFIG),
                             AZIMUTHS)
    assert session.complete and record.frames == 9 + len(record.extra_edges)
    assert max_simultaneous_on(mock_factory, list(CONFIG.leds.pins)) == 1
    assert ring.states() == [False] * 8
    sync.close()


@pytest.fixture
def appliance(tmp_path, mock_factory):
    """The appliance on the simulated rig with `capture.trigger` = `trigger`, started."""
    made = []

    def build(trigger, image_format="jpeg"):
        config = replace(CONFIG, camera=replace(CONFIG.camera, image_format=image_format))
        world, built = make_rig(tmp_path, mock_factory, trigger=trigger, config=config)
        made.append((world, built))
        built.controller.start()
        pump(built.controller)
        return world, built.controller

    yield build
    for world, built in made:
        world.camera.unplugged = False
        built.controller.shutdown()
        built.close()


def test_the_appliance_bursts_where_the_camera_offers_it(appliance):
    world, ctl = appliance("auto")
    ctl.post("shutter")
    pump(ctl, timeout_s=60)
    assert ctl.state == "idle"
    (session,) = ctl.store.sessions()
    manifest = read_manifest(session)
    assert manifest["status"] == "complete", manifest.get("error")
    assert manifest["capture"]["trigger"] == "burst"
    assert manifest["burst"]["sync_pulses"] == manifest["burst"]["frames"] >= 9
    assert verify_session(session) == []
    assert (session / "results" / "result.json").is_file()
    assert max_simultaneous_on(world.factory, PINS) == 1
    assert max(on for pin in PINS for on in on_intervals(world.factory, pin)) < 0.45
    assert all_low(world.factory, PINS) and not ctl.ring.armed


def test_auto_shoots_raw_and_jpeg_one_frame_at_a_time(appliance):
    world, ctl = appliance("auto", image_format="raw+jpeg")
    ctl.post("shutter")
    pump(ctl, timeout_s=60)
    (session,) = ctl.store.sessions()
    manifest = read_manifest(session)
    assert manifest["status"] == "complete" and "burst" not in manifest
    assert {r["role"] for r in manifest["images"]} == {"raw", "jpeg"}


def test_a_camera_unplugged_mid_burst_keeps_the_session_incomplete(appliance):
    world, ctl = appliance("burst")
    drive_sync = world.camera.sync
    pulses = [0]

    def sync(closed):
        pulses[0] += closed
        if pulses[0] > 4:
            world.camera.unplugged = True      # no more frames, no more pulses
            world.camera.stop_burst()
            return
        drive_sync(closed)

    world.camera.sync = sync
    ctl.post("shutter")
    pump(ctl, timeout_s=60)
    assert ctl.state == "error"
    (session,) = ctl.store.sessions()
    manifest = read_manifest(session)
    assert manifest["status"] == "incomplete"
    assert "no sync pulse for frame 4" in manifest["error"]
    assert verify_session(session) == []
    assert all_low(world.factory, PINS) and not ctl.ring.armed


def test_the_burst_follows_the_exposure_auto_exposure_chose():
    from smartflash.rig.assembly import burst_timing

    assert burst_timing(CONFIG).exposure_s == pytest.approx(1 / 25)
    assert burst_timing(CONFIG, 1 / 100).exposure_s == pytest.approx(0.01)
    timing = burst_timing(CONFIG, 0.2)
    assert "no time to switch" in timing.problems(CONFIG.leds.max_on_s)[0]


@pytest.mark.parametrize(("names", "frames"), [
    # RAW+JPEG to camera memory: every file numbered, one shot is a .cr2 and the next .jpg
    (["capt0000.cr2", "capt0001.jpg", "capt0002.cr2", "capt0003.jpg"],
     [["capt0000.cr2", "capt0001.jpg"], ["capt0002.cr2", "capt0003.jpg"]]),
    # on the card a pair shares its stem
    (["IMG_0041.CR2", "IMG_0041.JPG", "IMG_0042.CR2", "IMG_0042.JPG"],
     [["IMG_0041.CR2", "IMG_0041.JPG"], ["IMG_0042.CR2", "IMG_0042.JPG"]]),
    # JPEG only: one file a frame, whatever the numbering
    (["capt0000.jpg", "capt0001.jpg", "capt0002.jpg"],
     [["capt0000.jpg"], ["capt0001.jpg"], ["capt0002.jpg"]]),
    # a frame whose JPEG never came stays one frame, not half of the next
    (["capt0000.nef", "capt0001.nef", "capt0002.jpg"],
     [["capt0000.nef"], ["capt0001.nef", "capt0002.jpg"]]),
])
def test_burst_files_are_grouped_into_shots_not_counted_as_frames(names, frames):
    found = _frame_stems([CapturedFile("/", n) for n in names])
    assert [[f.name for f in frame] for frame in found] == frames
