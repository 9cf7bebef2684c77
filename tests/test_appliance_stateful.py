"""Property-based test: random button sequences with injected faults, checked after each step.

Faults: the camera unplugged or held by another program, the device's disk full, the stick
pulled mid-copy, the OLED failing. After every step: the LED invariants of DESIGN.md (an LED
only on while the ring is armed, the ring armed only in the capturing states, one LED at a
time, none on longer than max_on_s, all low now), the machine settled in idle, error or the
calibration guides, error left on acknowledge, every session's checksums valid, every file on
the stick either a verified copy or a `.part`.
"""

from __future__ import annotations

import errno
import json
import shutil
import tempfile
import threading
import time
from pathlib import Path

from gpiozero.pins.mock import MockFactory
from hypothesis import HealthCheck, event, settings
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule
from ledcheck import RecordingMockPin, events, max_simultaneous_on, on_intervals
from test_appliance_helpers import QuickSolver, fake_beams, fake_calibrate, make_rig, pump

from smartflash.appliance.export import Exporter
from smartflash.appliance.machine import ARMED_STATES
from smartflash.core.atomic import sha256_file
from smartflash.core.session import Session, read_manifest, verify_session

PINS = [27, 17, 22, 23, 4, 14, 15, 18]
SETTLED_STATES = {"idle", "error", "guiding", "gain_guide", "intrinsics_guide"}


class PullingExporter(Exporter):
    """The real exporter; when asked, the world pulls the stick after the first bytes."""

    def __init__(self) -> None:
        super().__init__(chunk_bytes=1024)
        self.world = None
        self.pull = False

    def run(self, dirs, stick, *, present, progress, cancel, calibration=None):
        def maybe_pull(done, total, label):
            if self.pull and done > 0:
                self.pull = False
                self.world.remove_stick()
            progress(done, total, label)
        return super().run(dirs, stick, present=present, progress=maybe_pull, cancel=cancel,
                           calibration=calibration)


class Appliance(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.tmp = Path(tempfile.mkdtemp(prefix="sf-stateful-"))
        RecordingMockPin.log.clear()
        self.factory = MockFactory(pin_class=RecordingMockPin)
        self.disk_full = False
        self._add_image = Session.add_image
        machine = self

        def add_image(session, *args, **kwargs):
            if machine.disk_full:
                raise OSError(errno.ENOSPC, "No space left on device")
            return machine._add_image(session, *args, **kwargs)

        Session.add_image = add_image
        self.exporter = PullingExporter()
        self.world, self.appliance = make_rig(self.tmp, self.factory, poses=2,
                                              calibrate=fake_calibrate([]),
                                              measure_beams=fake_beams([]),
                                              exporter=self.exporter,
                                              solver=QuickSolver(delay_s=0.03))
        self.exporter.world = self.world
        self.ctl = self.appliance.controller
        self.ring = self.ctl.ring
        self.arming: list[tuple[float, bool]] = []
        self.armed_in: list[str] = []
        self.visited: list[str] = []
        self._lock = threading.Lock()
        arm, disarm = self.ring.arm, self.ring.disarm

        def record_arm():
            with self._lock:
                self.arming.append((time.monotonic(), True))
                self.armed_in.append(self.ctl.state)
            arm()

        def record_disarm():
            with self._lock:
                self.arming.append((time.monotonic(), False))
            disarm()

        self.ring.arm, self.ring.disarm = record_arm, record_disarm
        self.ctl.machine.after_state_change.append(
            lambda event: self.visited.append(event.model.state))
        self.ctl.start()
        pump(self.ctl)

    def teardown(self) -> None:
        Session.add_image = self._add_image
        self.ctl.shutdown()
        self.ctl.worker.join(5.0)
        self.appliance.close()
        self.factory.reset()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def _post(self, name: str) -> None:
        self.ctl.post(name)
        pump(self.ctl, timeout_s=30.0)

    # -- the user --------------------------------------------------------------------------
    @rule()
    def press_shutter(self):
        self._post("shutter")

    @rule()
    def press_mode(self):
        self._post("mode_press")

    @rule()
    def hold_mode(self):
        was_error = self.ctl.state == "error"
        self.visited.clear()
        self._post("mode_hold")
        event(f"mode held, now {self.ctl.state}")
        if was_error:       # to idle, or where an interrupted calibration goes on
            assert self.visited and self.visited[0] in (
                "idle", "guiding", "gain_guide", "intrinsics_guide"), \
                f"acknowledge did not leave error: {self.visited}"

    @rule()
    def press_shutter_then_hold_mode_to_cancel(self):
        self.ctl.post("shutter")
        pump(self.ctl, timeout_s=30.0,
             until=lambda: self.ctl.state == "solving" or self.ctl.settled())
        event(f"mode held in {self.ctl.state}")
        self._post("mode_hold")

    @rule()
    def insert_stick(self):
        self.world.insert_stick()
        pump(self.ctl, timeout_s=30.0)

    @rule()
    def insert_stick_and_pull_it_mid_copy(self):
        self.exporter.pull = True
        self.world.insert_stick()
        pump(self.ctl, timeout_s=30.0)
        self.exporter.pull = False

    @rule()
    def remove_stick(self):
        self.world.remove_stick()
        pump(self.ctl)

    @rule()
    def tilt_mirror(self):
        self.world.tilt_mirror()

    @rule()
    def place_object(self):
        self.world.place_object()

    @rule()
    def place_card(self):
        self.world.place_card()

    # -- faults ------------------------------------------------------------------------------
    @rule()
    def unplug_camera(self):
        self.world.camera.unplugged = True

    @rule()
    def plug_camera(self):
        self.world.camera.unplugged = False

    @rule()
    def another_program_claims_the_camera(self):
        self.world.camera.claimed = True
        self.world.camera.unplugged = True      # it took the device away from us

    @rule()
    def the_other_program_exits(self):
        self.world.camera.claimed = False
        self.world.camera.unplugged = False

    @rule()
    def fill_the_disk(self):
        self.disk_full = True

    @rule()
    def free_the_disk(self):
        self.disk_full = False

    @rule()
    def break_the_display(self):
        self.world.oled.broken = True

    @rule()
    def mend_the_display(self):
        self.world.oled.broken = False

    # -- checked after every step ------------------------------------------------------------
    @invariant()
    def settles_in_a_waiting_state(self):
        assert self.ctl.state in SETTLED_STATES, self.ctl.state
        if self.ctl.state == "error" and self.ctl.display.ok:
            assert self.ctl.last_page.lines[0] == "ERROR"

    @invariant()
    def led_invariants(self):
        assert all(not self.factory.pin(pin).state for pin in PINS), "an LED is on at rest"
        assert not self.ring.armed
        assert set(self.armed_in) <= ARMED_STATES, self.armed_in
        assert max_simultaneous_on(self.factory, PINS) <= 1
        for pin in PINS:
            assert all(d <= self.ring.max_on_s + 0.1 for d in on_intervals(self.factory, pin))
        with self._lock:
            arming = list(self.arming)
        for t, _, state in events(PINS):
            if state:
                before = [armed for when, armed in arming if when <= t]
                assert before and before[-1], f"an LED went on at {t} while disarmed"

    @invariant()
    def sessions_stay_intact(self):
        for folder in self.ctl.store.sessions():
            assert verify_session(folder) == [], folder

    @invariant()
    def stick_holds_only_verified_copies_or_parts(self):
        root = self.world.stick_files() / "smartflash"
        if not root.is_dir():
            return
        for path in root.rglob("*"):
            if not path.is_file() or path.name.endswith(".part"):
                continue
            relative = path.relative_to(root)
            source = self.ctl.store.folder / relative
            if len(relative.parts) == 1:            # the stick's index.html
                continue
            if relative.parts[0] == "calibration":  # whole and as read from the SD card then
                json.loads(path.read_text())
                continue
            if relative.name == "session.json" and len(relative.parts) == 2:
                assert json.loads(path.read_text())["status"] == "complete"
                continue
            records = {r["file"]: r["sha256"]
                       for r in read_manifest(source.parents[len(relative.parts) - 2])["images"]}
            expected = records.get(relative.name) if len(relative.parts) == 2 else None
            assert sha256_file(path) == (expected or sha256_file(source)), path


Appliance.TestCase.settings = settings(
    max_examples=15, stateful_step_count=12, deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
TestAppliance = Appliance.TestCase
