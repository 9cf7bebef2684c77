"""Issue 12.7: cancelling reaches the light location and the beam calibration, and the worker
never runs two jobs: a shutter press right after a cancel waits for the old job to end."""

from __future__ import annotations

import threading
import time

import pytest
from test_appliance_controller import _capture_poses, rig  # noqa: F401 (fixture)
from test_appliance_helpers import FakeCalibration, fake_beams, pump

from smartflash.appliance.worker import JobStillRunning, Worker
from smartflash.core.errors import Cancelled
from smartflash.pipeline.calibration.beams import calibrate_beams
from smartflash.pipeline.calibration.board import BoardSpec
from smartflash.pipeline.calibration.intrinsics import Intrinsics
from smartflash.pipeline.calibration.lights import calibrate_lights


def _threads(name: str) -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == name and t.is_alive()]


def test_calibrate_lights_and_beams_take_the_cancel_flag(tmp_path):
    """A set flag stops them at their first step: the pose folders (which do not exist) are
    never read, so the error is the cancel, not a missing folder."""
    import numpy as np

    flag = threading.Event()
    flag.set()
    intrinsics = Intrinsics(np.eye(3), np.zeros(5), (64, 48))
    with pytest.raises(Cancelled, match="calibration cancelled"):
        calibrate_lights([tmp_path / "pose-1", tmp_path / "pose-2"], intrinsics, BoardSpec(),
                         cancel=flag)
    with pytest.raises(Cancelled, match="beam calibration cancelled"):
        calibrate_beams(tmp_path / "gains", np.zeros((8, 3)), intrinsics, BoardSpec(),
                        cancel=flag)


def test_the_worker_refuses_a_second_job_while_the_first_is_alive():
    posted = []
    worker = Worker(lambda name, **data: posted.append(name))
    release = threading.Event()

    def stubborn(ctx):  # ignores its cancel flag until released
        release.wait(5)

    worker.start("locate", stubborn, "calibrated")
    worker.cancel()
    with pytest.raises(JobStillRunning, match="job locate: still running after 0.1 s; not "
                                              "starting capture"):
        worker.start("capture", lambda ctx: None, "captured", wait_s=0.1)
    assert len(_threads("job-locate")) == 1 and _threads("job-capture") == []
    release.set()
    worker.start("capture", lambda ctx: None, "captured", wait_s=5)
    assert _threads("job-locate") == []            # the old thread is gone
    assert worker.join(5)


def slow_calibrate(log: list):
    """calibrate_lights' double that works in steps and honours the cancel flag at each,
    like the real one (its progress steps), then takes 0.3 s to unwind."""
    def calibrate(pose_dirs, intrinsics, board, progress, *, led_radius_mm, cancel=None):
        for step in range(200):
            if cancel is not None and cancel.is_set():
                time.sleep(0.3)
                log.append(("locate ended", time.monotonic()))
                raise Cancelled("calibration cancelled")
            progress(step / 200, f"step {step}")
            time.sleep(0.05)
        return FakeCalibration(pose_dirs, intrinsics)
    return calibrate


def test_cancel_while_locating_stops_it_and_a_shutter_waits_for_it(rig):  # noqa: F811
    log: list = []
    world, ctl = rig(calibrate=slow_calibrate(log), measure_beams=fake_beams([]))
    _capture_poses(world, ctl)
    ctl.post("shutter")                                   # capture the gain card
    pump(ctl, until=lambda: ctl.state == "locating")
    pump(ctl, timeout_s=2, until=lambda: ctl.progress is not None and ctl.progress[0] > 0)
    assert _threads("job-locating")
    ctl.post("mode_hold")                                 # cancel
    ctl.post("shutter")                                   # and at once a capture
    pump(ctl, until=lambda: ctl.state == "capturing")
    started = time.monotonic()
    assert log and log[0][0] == "locate ended" and log[0][1] <= started
    assert _threads("job-locating") == []
    pump(ctl)
    assert ctl.state in ("idle", "solving") and ctl.calibration_file() is None
