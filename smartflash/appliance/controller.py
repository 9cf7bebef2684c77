"""The appliance: one event queue, the state machine, the workers, the OLED, the stick.

Everything that happens arrives as an event in one queue: button edges (posted by gpiozero's
threads), job results and progress (posted by the worker thread), hot-plug changes and the
periodic tick. The main loop takes events one at a time, so the state machine is only ever
driven from one thread. Devices are handed in (pins, camera, OLED device, stick detector): the
Pi and the simulation run this same code.
"""

from __future__ import annotations

import logging
import os
import queue
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from transitions import EventData

from smartflash.appliance import pages
from smartflash.appliance.capture_job import JobListener
from smartflash.appliance.display import Display
from smartflash.appliance.export import (
    Exporter,
    ExportReport,
    Mount,
    StickDetector,
    StickRemovedError,
    pending_sessions,
)
from smartflash.appliance.locate import (
    LightLocator,
    calibration_name,
    gains_measured,
    new_response_session,
)
from smartflash.appliance.machine import build_machine
from smartflash.appliance.messages import busy_hint, describe, plain_progress
from smartflash.appliance.notify import Notifier
from smartflash.appliance.power import PowerMonitor, systemd_power_off
from smartflash.appliance.solving import SessionSolver, SolveSummary
from smartflash.appliance.states import BY_DONE_EVENT, BY_NAME, State
from smartflash.appliance.worker import JobContext, Worker
from smartflash.core.calibration_files import latest_calibration
from smartflash.core.config import Config
from smartflash.core.session import SessionStore
from smartflash.rig.battery import Gauge
from smartflash.rig.camera_api import Camera, CameraClaimedError, CameraError
from smartflash.rig.capture import MODES, CycleSettings
from smartflash.rig.capture_service import CONNECTED, CameraState, CaptureService
from smartflash.rig.leds import LedRing
from smartflash.rig.sync import XSync

log = logging.getLogger(__name__)

TICK_S = 0.1
STICK_POLL_S = 0.3
CAMERA_RETRY_S = 5.0
INFO_REFRESH_S = 5.0
MIN_FRAME_S = 0.2
TOAST_S = 1.5
POWER_OFF_WAIT_S = 20.0      # longest wait for a stopping job before powering off anyway
LOW_BATTERY = "Battery low: charge"
JOB_STOP_WAIT_S = 10.0  # a cancelled job stops at its next step (a pose, a tile, a file)


@dataclass
class CalibrationRun:
    """The calibration being captured: its name, how many poses, the folders so far and the
    white-card folder of the gain step (None until captured, or when skipped) with its
    response bracket's folder and the exposure the card was taken at, and the board
    views of the intrinsics step (`view_total` of them) when it runs first. After a fault
    it is kept where it can go on: `resume` is the state a MODE hold on the error page goes
    back to, `retake` the poses (0-based) to capture again for `retake_led`, and `locate_next`
    says that the gain step is behind it (the retakes lead straight to locating)."""

    name: str
    poses: int
    dirs: list[Path] = field(default_factory=list)
    gain_dir: Path | None = None
    bracket_dir: Path | None = None
    exposure: dict[str, Any] | None = None
    resume: str | None = None
    retake: list[int] = field(default_factory=list)
    retake_led: int | None = None
    locate_next: bool = False
    views: list[Path] = field(default_factory=list)
    view_total: int = 0
    problem: list[str] = field(default_factory=list)    # why the last try of a pose failed
    normals: dict[int, Any] = field(default_factory=dict)   # kept poses' mirror normals


class Controller:
    """The appliance's main loop and the model of its state machine."""

    state: str

    def __init__(self, config: Config, ring: LedRing, camera: Camera, display: Display,
                 detector: StickDetector, sync: XSync, *, data_root: Path | None = None,
                 solver: SessionSolver | None = None, locator: LightLocator | None = None,
                 exporter: Exporter | None = None, notifier: Notifier | None = None,
                 poses: int | None = None, clock: Callable[[], float] = time.monotonic,
                 gauge: Gauge | None = None,
                 power_off: Callable[[], None] = systemd_power_off) -> None:
        self.config = config
        self.ring, self.camera, self.display, self.detector = ring, camera, display, detector
        self.sync = sync
        self.data_root = Path(data_root) if data_root is not None else config.storage.root
        self.store = SessionStore(self.data_root)
        self.capture_service = CaptureService(config, ring, camera, self.store, sync)
        self.solver = solver or SessionSolver(
            config.solve.method, config.solve.preview_scale, config.rig, self.calibration_file,
            config.solve.viewer_long_side_px if config.solve.viewer else None,
            near_method=config.solve.near_method, full_maps=config.solve.full_maps,
            ring=len(config.leds.pins), stick_formats=config.solve.stick_formats,
            max_age_days=config.calibration.max_age_days)
        self.locator = locator or LightLocator(self.data_root, config)
        self.exporter = exporter or Exporter(config.export.delete_after_export)
        self.notifier = notifier or Notifier()
        self.poses = poses if poses is not None else config.calibration.poses
        self._clock = clock
        self.power = PowerMonitor(gauge, config.battery, clock)
        self._power_off = power_off
        self._off_deadline: float | None = None
        self.queue: queue.Queue[tuple[str, dict[str, Any]]] = queue.Queue()
        self.worker = Worker(self.post)
        self.machine = build_machine(self, ring, self._on_exception)
        self.camera_status = "not checked"
        self.camera_open = False
        self.stick: Mount | None = None
        self.error: tuple[str, str] | None = None
        self.error_part = 0         # the part of a long error message the page shows
        self.failure: tuple[str, BaseException] | None = None     # state it happened in, error
        self.progress: tuple[float, list[str]] = (0.0, [])
        self.preview: SolveSummary | None = None
        self.light: tuple[list[str], str] | None = None   # the last capture's light warning
        self.result: SolveSummary | None = None
        self.result_session: str | None = None
        self.session_path: Path | None = None
        self.calibration: CalibrationRun | None = None
        self.last_export: ExportReport | None = None
        self.page = "ready"
        self.capture_mode = config.capture.mode
        self.last_page: pages.Page | None = None
        self._toast: tuple[str, float] | None = None
        self._export_failed: Mount | None = None
        # damaged sessions the last export on this stick left out: not offered again
        # until the stick is re-inserted (they would be exported, and skipped, forever)
        self.export_skipped: set[str] = set()
        self._info: pages.ReadyInfo | None = None
        self._last = {"tick": -1e9, "stick": -1e9, "camera": -1e9, "info": -1e9, "frame": -1e9}
        self._dirty = False
        self._handling_error = False
        self.stopped = False

    # -- queue and loop -------------------------------------------------------------------
    def post(self, name: str, **data: Any) -> None:
        """Queue an event (thread-safe: buttons and workers call this)."""
        self.queue.put((name, data))

    def start(self) -> None:
        """Self-test on start-up: storage writable, camera (if present) opened."""
        self.power.poll()               # the charge on the very first page
        self.render()
        try:
            self.data_root.mkdir(parents=True, exist_ok=True)
            probe = self.data_root / ".write-test"
            probe.write_bytes(b"ok")
            probe.unlink()
        except OSError as err:
            self._fail(err)
            return
        problem = self._connect_camera()
        if isinstance(problem, CameraClaimedError):
            self._fail(problem)
            return
        self.ready()
        self.notifier.ready(f"ready; camera {self.camera_status}")

    def step(self, timeout: float = TICK_S) -> None:
        """Handle one event (or none within `timeout`), then the periodic work."""
        try:
            name, data = self.queue.get(timeout=timeout)
        except queue.Empty:
            name, data = None, {}
        try:
            if name is not None:
                self._dispatch(name, data)
            now = self._clock()
            if now - self._last["tick"] >= TICK_S:
                self._last["tick"] = now
                self._tick(now)
        except Exception as err:  # the loop never dies; the error page says what happened
            log.exception("appliance error")
            self._fail(err)
        finally:
            if name is not None:    # handled, with whatever job it started (see `settled`)
                self.queue.task_done()

    def run(self, stop: threading.Event) -> None:
        """The main loop until `stop` is set (SIGTERM raises SystemExit through here)."""
        try:
            try:
                self.start()
            except Exception as err:
                log.exception("self-test failed")
                self._fail(err)
            while not stop.is_set():
                self.step()
        finally:
            self.shutdown()

    def settled(self) -> bool:
        """No event queued, no job running and the stick state seen: nothing will change
        unless something from outside happens (used by scripts and tests). An event counts
        until its handling is over: a job's done event arrives after its thread has ended and
        before the next state's job starts."""
        return (self.state != "starting" and self.queue.unfinished_tasks == 0
                and not self.worker.busy
                and self.detector.find() == self.stick)

    def shutdown(self) -> None:
        """LEDs off, job cancelled, camera closed, "stopped" on the screen."""
        self.stopped = True
        self.ring.disarm()
        self.worker.cancel()
        self.notifier.stopping()
        try:
            self.camera.close()
        except Exception:
            log.exception("closing the camera")
        self.display.show(pages.text_page("SMART FLASH", ["Stopped.", "LEDs off."]).image)

    # -- events ---------------------------------------------------------------------------
    def _dispatch(self, name: str, data: dict[str, Any]) -> None:
        if "token" in data and data["token"] != self.worker.token:
            log.debug("stale %s from a retired job", name)
            return
        if name == "progress":
            self.progress = (data["fraction"], [plain_progress(r) for r in data["rows"]])
            self.render(throttle=True)
        elif name == "preview":
            self.preview = data["summary"]
            self.render()
        elif name == "light":
            self.light = (data["rows"], data["short"])
            self.render()
        elif name == "camera":
            self.camera_changed(data["state"])
        elif name == "job_failed":
            self.worker.cancel()
            BY_NAME[self.state].failed(self, data["error"])
            self._fail(data["error"])
        elif name in BY_DONE_EVENT:
            self.worker.cancel()
            BY_DONE_EVENT[name].finish(self, data.get("result"))
            self.trigger(name)
        elif name == "mode_press":
            BY_NAME[self.state].mode_press(self)
        elif name == "stick_inserted":
            if self.state == "error" and self._export_interrupted() and data.get("fresh"):
                log.info("stick back after a pull: resuming the export")
                self.trigger("mode_hold")   # acknowledge; idle sees the stick and exports
            elif self.state == "idle" and self._export_wanted(data.get("fresh", False)):
                self.stick_inserted()
        elif name in ("shutter", "mode_hold"):
            if getattr(self, f"may_{name}")():
                self.trigger(name)
            else:
                self.busy(name)
        else:
            raise ValueError(f"unknown appliance event {name!r}")

    def entered(self, state: State) -> None:
        """On entering `state` (the machine has forced the LEDs low): arm the ring where the
        state may expose, run its entry hook, start its job, draw its page."""
        if state.armed:
            self.ring.arm()
        state.enter(self)
        job = state.job(self)
        if job is not None:
            self.worker.start(state.name, job, state.done, wait_s=JOB_STOP_WAIT_S)
        self.render()

    def busy(self, name: str) -> None:
        """A press the current state refuses: its hint on the OLED (or, where only the charge
        stands in the way, that the battery is low)."""
        hint = BY_NAME[self.state].hint or busy_hint(self.state)
        if self.power.low() and any(go.trigger == name for go in BY_NAME[self.state].transitions):
            hint = LOW_BATTERY
        self.toast(hint)
        log.info("%s ignored in %s", name, self.state)

    def toast(self, text: str) -> None:
        """A short message over the page for TOAST_S."""
        self._toast = (text, self._clock() + TOAST_S)
        self.render()

    def _tick(self, now: float) -> None:
        if self.power.poll():
            self.render(throttle=True)
        if self.power.critical() and self.state not in ("starting", "powering_off"):
            log.warning("battery at %.0f%%: stopping and powering off", self.power.percent)
            self.battery_critical()
        if self._off_deadline is not None:
            self._finish_power_off(now)
        if now - self._last["stick"] >= STICK_POLL_S:
            self._last["stick"] = now
            self._poll_stick()
        if (self.state == "idle" and self.camera_status != "connected"
                and now - self._last["camera"] >= CAMERA_RETRY_S):
            self._connect_camera()
            self.render()
        if self._toast is not None and now >= self._toast[1]:
            self._toast = None
            self.render()
        if self.state == "idle" and now - self._last["info"] >= INFO_REFRESH_S:
            self.forget_info()
            self.render(throttle=True)
        if self._dirty and now - self._last["frame"] >= MIN_FRAME_S:
            self.render()
        self.notifier.watchdog()
        self.notifier.status(f"{self.state}; camera {self.camera_status}")

    def _poll_stick(self) -> None:
        mount = self.detector.find()
        if mount == self.stick:
            return
        self.forget_info()
        if mount is None:
            self._export_failed = None
            self.export_skipped = set()
            log.info("stick removed")
        else:
            log.info("stick at %s (%s)", mount.mount_point, mount.fstype)
            self.post("stick_inserted", fresh=True)   # queued before `stick` changes: settled()
        self.stick = mount
        self.render()

    def power_off_when_idle(self) -> None:
        """Power off once the job has stopped (at most POWER_OFF_WAIT_S from now)."""
        self._off_deadline = self._clock() + POWER_OFF_WAIT_S

    def _finish_power_off(self, now: float) -> None:
        if self.worker.busy and now < self._off_deadline:
            return
        self._off_deadline = None
        self.ring.disarm()
        self.notifier.stopping()
        self.render()
        log.warning("powering off (battery %.0f%%)", self.power.percent or 0.0)
        os.sync()
        self._power_off()

    def _export_wanted(self, fresh: bool) -> bool:
        if self.stick is None or self.stick == self._export_failed:
            return False
        if self.power.low():
            if fresh:
                self.toast(LOW_BATTERY)
            return False
        pending = [s for s in pending_sessions(self.store.sessions())
                   if s.name not in self.export_skipped]
        # A stick just inserted is exported to even with nothing new: the attempt rebuilds
        # its collection page from the sessions on it (one deleted there, one copied there)
        # and copies the calibration files it lacks.
        return bool(pending) or fresh

    def _export_interrupted(self) -> bool:
        """The error page is a stick pulled mid-export: re-inserting it resumes."""
        return self.failure is not None and isinstance(self.failure[1], StickRemovedError)

    def export_failed(self, mount: Mount | None) -> None:
        """Remember a stick whose export failed: no retry until it is re-inserted."""
        self._export_failed = mount

    def begin_calibration(self) -> None:
        self.calibration = CalibrationRun(calibration_name(), self.poses,
                                          view_total=self.config.calibration.intrinsics_views)

    # -- errors ---------------------------------------------------------------------------
    def _fail(self, err: BaseException) -> None:
        """Show `err` on the error page (from any state); LEDs off first. A camera fault
        (the error or its cause) marks the camera not connected: the next job reconnects."""
        self.ring.disarm()
        if self.camera_status == "connected" and (isinstance(err, CameraError) or isinstance(
                err.__cause__, CameraError)):
            self.camera_status = "not connected"
        if self._handling_error:
            log.error("error while handling an error: %s", err)
            return
        self._handling_error = True
        try:
            self.failure = (self.state, err)
            self.error, self.error_part = describe(err), 0
            log.error("error: %s (%s)", self.error[0], err)
            self.fail()
        finally:
            self._handling_error = False

    def _on_exception(self, event: EventData) -> None:
        log.error("exception in %s", event.event.name, exc_info=event.error)
        self._fail(event.error)

    # -- camera ---------------------------------------------------------------------------
    def _connect_camera(self) -> CameraError | None:
        """Open (or reconnect) the camera and apply the settings; the error, if any."""
        state = self.capture_service.connect(reopen=self.camera_open)
        self.camera_changed(state)
        return state.error

    def camera_changed(self, state: CameraState) -> None:
        """Take the camera's state (on the event thread: a job posts it as `camera`); the
        idle retry waits CAMERA_RETRY_S from this attempt."""
        self._last["camera"] = self._clock()
        self.camera_open, self.camera_status = state.opened, state.status
        if state.notices:
            self.toast("; ".join(state.notices))

    # -- capture modes ---------------------------------------------------------------------
    def next_capture_mode(self) -> None:
        """The capture-mode page's SHUTTER press: fast -> full -> fine -> fast."""
        self.capture_mode = MODES[(MODES.index(self.capture_mode) + 1) % len(MODES)]
        log.info("capture mode: %s", self.capture_mode)

    def expose_for_card(self) -> dict[str, Any]:
        """The gain step's exposure (rig.capture_service)."""
        return self.capture_service.card_exposure()

    def bracket_card(self, name: str, ctx: JobContext, exposure: dict[str, Any]) -> Path | None:
        """The response bracket of the white card (rig.bracket) into its own folder of
        calibration `name`; None where calibration.response_bracket is off or the camera
        shoots RAW only (linear: no curve to measure)."""
        if not self.capture_service.wants_bracket():
            return None
        session = new_response_session(self.data_root, name, {"camera": self.camera.summary(),
                                                              "exposure": exposure})

        def progress(k: int, n: int, what: str) -> None:
            ctx.progress(k / n, [f"bracket {k + 1}/{n}", "camera response", what])

        return self.capture_service.bracket(session, exposure.get("shutter_speed"), progress)

    def capture_into(self, session: Any, ctx: JobContext, label: str, *,
                     burst: bool = False, settings: CycleSettings | None = None,
                     note: str = "", on_frame: Callable[[int, int], None] | None = None
                     ) -> Path:
        """Run one capture cycle into `session` (rig.capture_service), progress rows prefixed
        by `label` (and `note`, the exposure, beside the percentage); `on_frame(k, n)` hears
        each frame taken (a pose check may stop the cycle there); a light warning of the
        cycle (where `settings` asks for the light check) reaches the page as a `light`
        event."""
        return self.capture_service.capture_into(
            session, JobListener(ctx, label, note, on_frame=on_frame),
            settings=settings, burst=burst)

    def require_camera(self) -> None:
        """From a job: reconnect the camera if it is not connected, its state posted as the
        `camera` event (taken on the event thread); raise its error if that fails."""
        if self.camera_status != CONNECTED:
            state = self.capture_service.connect(reopen=self.camera_open)
            self.post("camera", state=state)
            if state.error is not None:
                raise state.error

    # -- the screen -----------------------------------------------------------------------
    def calibration_file(self) -> Path | None:
        return latest_calibration(self.data_root)

    def forget_info(self) -> None:
        """Make the ready page re-read storage, calibration and stick on its next draw."""
        self._info = None

    def ready_info(self) -> pages.ReadyInfo:
        if self._info is None:
            calib = self.calibration_file()
            age = time.time() - calib.stat().st_mtime if calib is not None else None
            gains = gains_measured(calib) if calib is not None else None
            sessions = self.store.sessions()
            try:
                free: int | None = shutil.disk_usage(self.data_root).free
            except OSError:
                free = None
            self._info = pages.ReadyInfo(age, len(sessions), len(pending_sessions(sessions)),
                                         free, self.camera_status, self.stick is not None,
                                         gains)
            self._last["info"] = self._clock()
        return self._info

    def current_page(self) -> pages.Page:
        """The page for the current state (what the OLED shows next)."""
        page = BY_NAME[self.state].page(self)
        charge = self.power.label()
        if charge is not None:
            page = pages.with_battery(page, charge)
        if self._toast is not None:
            page = pages.with_toast(page, self._toast[0])
        return page

    def render(self, throttle: bool = False) -> None:
        """Draw the current page (at most every MIN_FRAME_S when `throttle`)."""
        now = self._clock()
        if throttle and now - self._last["frame"] < MIN_FRAME_S:
            self._dirty = True
            return
        self._dirty = False
        self._last["frame"] = now
        self.last_page = self.current_page()
        self.display.show(self.last_page.image)
