"""The appliance's states, one object each: what a state shows, runs, hints and leads to.

A state keeps its whole behaviour under its name, as pibooth's states keep their hooks:

- `doc`, `shows` what happens and what the OLED shows, for the docs table;
- `armed`        whether the LED ring may expose here (DESIGN.md invariant 1);
- `hint`         what a refused button press shows on the OLED;
- `transitions`  its outgoing edges (`Go(trigger, dest, ...)`); `fail` to `error` is global;
- `enter(ctl)`   what happens on entry, before its job starts;
- `job(ctl)`     the work it runs off the event thread (a function of a `JobContext`), whose
                 result comes back as the event `done` and is handed to `finish(ctl, result)`
                 before `done` is triggered; a job that raises is handed to `failed(ctl,
                 error)` on the event thread, before the global `fail`;
- `page(ctl)`    the OLED page while in it.

Adding a state is adding one class here and listing it in `ALL_STATES`; the machine, the
worker events, the page chain, the busy hints and the docs diagram are all derived from it.
The controller is the model: it holds what states share (progress, the calibration run, the
last result) and the devices.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from smartflash.appliance import pages
from smartflash.appliance.capture_job import JobListener
from smartflash.appliance.locate import (
    CALIBRATION,
    beam_info,
    calibration_saved,
    gains_measured,
    intrinsics_path,
    new_gain_session,
    new_pose_session,
    new_view_session,
)
from smartflash.appliance.pose_check import PoseRefused, wait_for_frame
from smartflash.core.session import frames_of, read_manifest
from smartflash.pipeline.calibration.errors import LedNotSeenError
from smartflash.rig.assembly import cycle_settings
from smartflash.rig.capture import CaptureError
from smartflash.rig.capture_service import CONNECTED, CaptureRequest

if TYPE_CHECKING:
    from smartflash.appliance.controller import Controller
    from smartflash.appliance.worker import JobContext

log = logging.getLogger(__name__)
JobFn = Callable[["JobContext"], Any]
IDLE_PAGES = ("ready", "result", "beams", "export", "mode", "controls")  # "beams-<k>" each


@dataclass(frozen=True)
class Go:
    """One outgoing transition: on `trigger` go to `dest`, calling `before(ctl)` first, when
    `condition(ctl)` holds (transitions tries a state's edges for a trigger in order)."""

    trigger: str
    dest: str
    before: Callable[[Controller], None] | None = None
    condition: Callable[[Controller], bool] | None = None


class State:
    """A state with no job, no page of its own and no way out (the base of every state)."""

    name = ""
    doc = ""
    shows = ""
    armed = False
    hint: str | None = None
    done: str | None = None
    transitions: tuple[Go, ...] = ()

    def enter(self, ctl: Controller) -> None:
        """Called on entry (after the machine forced the LEDs low), before the job starts."""

    def job(self, ctl: Controller) -> JobFn | None:
        """The work to run off the event thread, or None."""
        return None

    def finish(self, ctl: Controller, result: Any) -> None:
        """Take the job's result, before `done` is triggered."""

    def failed(self, ctl: Controller, error: BaseException) -> None:
        """Hear that the job raised `error`, before `fail` goes to the error state."""

    def page(self, ctl: Controller) -> pages.Page:
        return pages.text_page(self.name.upper(), [])

    def mode_press(self, ctl: Controller) -> None:
        """A short MODE press: refused with the hint, except where a state gives it meaning."""
        ctl.busy("mode_press")


EXPOSURE_TAGS = {"auto": "AE ", "calibration": "cal ", "camera": "cam ", "config": ""}


def exposure_note(exposure: dict[str, Any]) -> str:
    """The exposure beside a capture's progress: "AE 1/20 s" (metered now), "cal 1/20 s"
    (metered on the calibration's white card), "cam 1/25 s" (the camera's own: it refused
    auto-exposure's choice), "1/25 s" (the config's)."""
    shutter = exposure.get("shutter_speed") or "?"
    return f"{EXPOSURE_TAGS.get(exposure.get('source') or '', '')}{shutter} s"


def _cancel(ctl: Controller) -> None:
    ctl.worker.cancel()
    ctl.toast("Cancelled")


def _charged(ctl: Controller) -> bool:
    """Enough charge to start a capture, calibration or export."""
    return not ctl.power.low()


def _has_intrinsics(ctl: Controller) -> bool:
    return intrinsics_path(ctl.data_root).is_file()


class Starting(State):
    name = "starting"
    doc = ("self-test: data folder writable, camera opened (a camera held by another program "
           "is an error; a missing one is reported on the ready page and retried every 5 s)")
    shows = '"Starting..."'
    transitions = (Go("ready", "idle"),)

    def page(self, ctl: Controller) -> pages.Page:
        return pages.text_page("SMART FLASH", ["Starting...", "checking storage", "and camera"])


def _skipped(ctl: Controller) -> bool:
    """The last export left out damaged sessions (the export page names them)."""
    return ctl.last_export is not None and bool(ctl.last_export.skipped)


class Idle(State):
    name = "idle"
    doc = "waits for a button or a stick"
    shows = ("ready page (capture mode, calibration age, sessions and how many not yet "
             "exported, free space, camera, stick); MODE cycles ready / last result / the "
             "calibration's LED beams (aim offset, mu, gain per LED, fit residual) / export "
             "(the damaged sessions the last export left out, named) / capture mode / "
             "controls; SHUTTER on the capture-mode page picks the next mode")
    transitions = (
        Go("shutter", "idle", before=lambda ctl: ctl.next_capture_mode(),
           condition=lambda ctl: ctl.page == "mode"),
        Go("shutter", "capturing", condition=_charged),
        Go("mode_hold", "intrinsics_guide", before=lambda ctl: ctl.begin_calibration(),
           condition=lambda ctl: _charged(ctl) and not _has_intrinsics(ctl)),
        Go("mode_hold", "guiding", before=lambda ctl: ctl.begin_calibration(),
           condition=_charged),
        Go("stick_inserted", "exporting", condition=_charged),
    )

    def enter(self, ctl: Controller) -> None:
        ctl.forget_info()
        if ctl.page == "result" and ctl.result is None:
            ctl.page = "ready"
        if ctl.stick is not None:
            ctl.post("stick_inserted")

    def mode_press(self, ctl: Controller) -> None:
        beams = _beam_pages(ctl)
        options = []
        for name in IDLE_PAGES:
            if name == "beams":
                options += [f"beams-{k}" for k in range(len(beams))]
            elif (name != "result" or ctl.result is not None) and (
                    name != "export" or _skipped(ctl)):
                options.append(name)
        index = options.index(ctl.page) if ctl.page in options else -1
        ctl.page = options[(index + 1) % len(options)]
        ctl.render()

    def page(self, ctl: Controller) -> pages.Page:
        if ctl.page.startswith("beams-"):
            beams = _beam_pages(ctl)
            k = int(ctl.page.split("-")[1])
            if k < len(beams):
                return beams[k]
        if ctl.page == "result" and ctl.result is not None:
            return pages.result_page(_result_title(ctl.result_session),
                                     ctl.result.normal, ctl.result.rows)
        if ctl.page == "export" and _skipped(ctl):
            return pages.text_page("EXPORT", ctl.last_export.summary()[:5])
        if ctl.page == "controls":
            return pages.text_page("CONTROLS", ["SHUTTER: capture", "MODE: next page",
                                                "Hold MODE: calibrate", "Hold MODE: cancel/OK",
                                                "Stick: auto export"])
        if ctl.page == "mode":
            return pages.mode_page(ctl.capture_mode)
        return pages.ready_page(ctl.ready_info(), ctl.capture_mode)


def _result_title(session: str | None) -> str:
    """"RESULT 12:40:04" for a session named by its capture time (..._HHMMSS)."""
    tail = (session or "")[-6:]
    return f"RESULT {tail[:2]}:{tail[2:4]}:{tail[4:]}" if tail.isdigit() else \
        f"RESULT {tail}".rstrip()


def _beam_pages(ctl: Controller) -> list[pages.Page]:
    """The BEAMS pages of the current calibration (none without one)."""
    calib = ctl.calibration_file()
    info = beam_info(calib) if calib is not None else None
    return [] if info is None else pages.beam_pages(info)


class Capturing(State):
    name = "capturing"
    doc = ("capture cycle in a worker, in the chosen capture mode: a metering frame and the "
           "shutter set where the mode auto-exposes, then ambient + the mode's frames per LED "
           "into `<data_root>/sessions/<time>/`, as one burst paced by the hot shoe's X-sync "
           "where `capture.trigger` allows (README \"Burst capture\")")
    shows = ("progress bar, frame k/n, the mode and the exposure; from the first LED frame "
             "on, a light warning instead when the room is too bright or the frames nearly "
             "black")
    armed = True
    done = "captured"
    transitions = (Go("captured", "solving"),)

    def enter(self, ctl: Controller) -> None:
        ctl.progress = (0.0, ["starting"])
        ctl.preview = None
        ctl.light = None

    def job(self, ctl: Controller) -> JobFn:
        # the inputs, taken here on the event thread; the camera's state comes back as an event
        request = CaptureRequest(ctl.capture_mode, ctl.calibration_file(),
                                 connect=ctl.camera_status != CONNECTED, reopen=ctl.camera_open)
        service, post = ctl.capture_service, ctl.post

        def capture(ctx: JobContext) -> Path:
            listener = JobListener(ctx, f"{request.mode} ", post=post, describe=exposure_note)
            return service.capture(request, listener).path

        return capture

    def finish(self, ctl: Controller, result: Path) -> None:
        ctl.session_path = result

    def page(self, ctl: Controller) -> pages.Page:
        fraction, rows = ctl.progress
        return pages.progress_page("CAPTURING", fraction,
                                   [*ctl.light[0][:2], *rows[2:]] if ctl.light else rows)


class Solving(State):
    name = "solving"
    doc = ("worker: preview at 1/`solve.preview_scale`, then the full result into "
           "`<session>/results/`; `lights.txt` written into the session; a MODE hold cancels")
    shows = "progress %, then the dithered preview thumbnail"
    hint = "Hold MODE to cancel"
    done = "solved"
    transitions = (Go("solved", "idle"), Go("mode_hold", "idle", before=_cancel))

    def enter(self, ctl: Controller) -> None:
        ctl.progress = (0.0, ["preview first"])

    def job(self, ctl: Controller) -> JobFn:
        session = ctl.session_path
        leds = sorted({f.led for f in frames_of(read_manifest(session)) if f.led is not None})

        def solve(ctx: JobContext) -> Any:
            return ctl.solver.solve(session, leds, lambda f, m: ctx.progress(f, [m]),
                                    ctx.cancel, lambda s: ctx.partial("preview", summary=s))

        return solve

    def finish(self, ctl: Controller, result: Any) -> None:
        if ctl.light:       # the capture's light warning stays beside its result
            result.rows.append(ctl.light[1])
        exposure = read_manifest(ctl.session_path).get("exposure")
        if exposure:        # and the exposure its frames were taken at
            result.rows.append(exposure_note(exposure))
        ctl.result, ctl.result_session = result, ctl.session_path.name
        ctl.page = "result"

    def page(self, ctl: Controller) -> pages.Page:
        fraction, rows = ctl.progress
        if ctl.preview is None:
            return pages.progress_page("SOLVING", fraction,
                                       ctl.light[0] if ctl.light else
                                       [*rows[:1], "hold MODE: cancel"])
        return pages.result_page("PREVIEW", ctl.preview.normal,
                                 ["full size", f"{fraction * 100:.0f}% done",
                                  *ctl.preview.rows[:-1]])


def _views_complete(ctl: Controller) -> bool:
    run = ctl.calibration
    return run is not None and len(run.views) >= run.view_total


class IntrinsicsGuide(State):
    name = "intrinsics_guide"
    doc = ("first step of a calibration when the device has no intrinsics (or on a MODE press "
           "at the first mirror pose): the board held at `calibration.intrinsics_views` "
           "angles; a MODE hold abandons")
    shows = '"LENS view k/K": how to tilt the board and where to hold it, views to go'
    hint = "SHUTTER: capture view"
    transitions = (Go("shutter", "intrinsics_capture", condition=_charged),
                   Go("mode_hold", "idle"))

    def page(self, ctl: Controller) -> pages.Page:
        run = ctl.calibration
        return pages.intrinsics_guide_page(len(run.views) + 1, run.view_total)


class IntrinsicsCapture(State):
    name = "intrinsics_capture"
    doc = ("one board view (a single frame, LEDs off) captured in a worker into "
           "`<data_root>/calibration-sessions/<name>/view-<k>/` and checked for the board's "
           "corners")
    shows = "progress bar"
    done = "view_captured"
    transitions = (Go("view_captured", "intrinsics_solving", condition=_views_complete),
                   Go("view_captured", "intrinsics_guide"))

    def enter(self, ctl: Controller) -> None:
        ctl.progress = (0.0, [f"view {len(ctl.calibration.views) + 1}"])

    def job(self, ctl: Controller) -> JobFn:
        run = ctl.calibration
        view = len(run.views)

        def capture_view(ctx: JobContext) -> tuple[Path, int]:
            ctl.require_camera()
            session = new_view_session(ctl.data_root, run.name, view,
                                       {"camera": ctl.camera.summary()})
            path = ctl.capture_into(session, ctx, f"view {view + 1}/{run.view_total} ",
                                    settings=replace(cycle_settings(ctl.config), leds=(),
                                                     mode="lens-view"))
            return path, ctl.locator.check_view(path, view)

        return capture_view

    def finish(self, ctl: Controller, result: tuple[Path, int]) -> None:
        path, corners = result
        if ctl.calibration is not None:
            ctl.calibration.views.append(path)
        ctl.toast(f"{corners} corners found")

    def page(self, ctl: Controller) -> pages.Page:
        return pages.progress_page("LENS VIEW", *ctl.progress)


class IntrinsicsSolving(State):
    name = "intrinsics_solving"
    doc = ("worker: intrinsics (K, distortion and their covariance) from the views, saved as "
           "`<data_root>/calibration/intrinsics.json`; then the mirror poses follow; a view "
           "set that cannot be solved (too frontal, corners missing in part of the frame) "
           "shows what to shoot, and a MODE hold adds two views")
    shows = "progress bar"
    hint = "Hold MODE to cancel"
    done = "intrinsics_saved"
    transitions = (Go("intrinsics_saved", "guiding"), Go("mode_hold", "idle", before=_cancel))

    def enter(self, ctl: Controller) -> None:
        ctl.progress = (0.0, ["solving the lens"])

    def job(self, ctl: Controller) -> JobFn:
        views = list(ctl.calibration.views)

        def solve_lens(ctx: JobContext) -> Path:
            return ctl.locator.intrinsics(views, lambda f, m: ctx.progress(f, [m]), ctx.cancel)

        return solve_lens

    def finish(self, ctl: Controller, result: Path) -> None:
        ctl.toast("Lens calibrated")

    def page(self, ctl: Controller) -> pages.Page:
        return pages.progress_page("LENS", *ctl.progress)


def _poses_complete(ctl: Controller) -> bool:
    run = ctl.calibration
    return run is not None and len(run.dirs) >= ctl.poses


class Guiding(State):
    name = "guiding"
    doc = "calibration guide; a MODE hold abandons the calibration"
    shows = ('"CALIBRATE pose k/K: tilt the mirror, press SHUTTER"; after a refused pose '
             '"AGAIN pose k/K" with what was wrong and what to do')
    hint = "SHUTTER: capture pose"
    transitions = (Go("shutter", "calibrating", condition=_charged), Go("mode_hold", "idle"),
                   Go("lens", "intrinsics_guide"))

    def mode_press(self, ctl: Controller) -> None:
        """Before the first pose a MODE press calibrates the lens (intrinsics) first."""
        run = ctl.calibration
        if run is not None and not run.dirs and not run.retake:
            run.views = []
            ctl.trigger("lens")
        else:
            ctl.busy("mode_press")

    def page(self, ctl: Controller) -> pages.Page:
        run = ctl.calibration
        if run is not None and run.problem:
            return pages.guide_page(_next_pose(run) + 1, ctl.poses, problem=run.problem)
        if run is not None and run.retake:
            return pages.guide_page(run.retake[0] + 1, ctl.poses, retake=run.retake_led)
        pose = len(run.dirs) + 1 if run else 1
        return pages.guide_page(pose, ctl.poses, lens_option=pose == 1)


def _next_pose(run: Any) -> int:
    """The pose (0-based) the next capture is for: a retake first, else the next new one."""
    return run.retake[0] if run.retake else len(run.dirs)


class Calibrating(State):
    name = "calibrating"
    doc = ("one mirror pose captured in a worker into "
           "`<data_root>/calibration-sessions/<name>/pose-<k>/` (ambient.jpg, 0.jpg ... 7.jpg), "
           "checked as it is taken (appliance/pose_check.py): the board and a new tilt on the "
           "first frame, each LED's spot in the mirror as its frame arrives; a pose that "
           "fails is not kept and the guide asks for it again, saying why")
    shows = "progress bar; then \"pose k OK\" or, back in the guide, what was wrong"
    armed = True
    done = "pose_captured"
    transitions = (Go("pose_captured", "guiding", condition=lambda ctl: bool(
                       ctl.calibration and (ctl.calibration.problem or ctl.calibration.retake))),
                   Go("pose_captured", "locating", condition=lambda ctl: bool(
                       ctl.calibration and ctl.calibration.locate_next)),
                   Go("pose_captured", "gain_guide", condition=_poses_complete),
                   Go("pose_captured", "guiding"))

    def enter(self, ctl: Controller) -> None:
        ctl.progress = (0.0, [f"pose {_next_pose(ctl.calibration) + 1}"])
        ctl.calibration.problem = []

    def job(self, ctl: Controller) -> JobFn:
        run = ctl.calibration
        pose = _next_pose(run)
        checker = ctl.locator.pose_checker(
            pose, [normal for k, normal in run.normals.items() if k != pose])

        def capture_pose(ctx: JobContext) -> tuple[Path, Any]:
            ctl.require_camera()
            session = new_pose_session(ctl.data_root, run.name, pose,
                                       {"camera": ctl.camera.summary()})
            stored = [time.monotonic()]

            def check(k: int, n: int) -> None:     # k frames taken: check the last one
                if k == 0:
                    return
                path = wait_for_frame(session.path, "ambient" if k == 1 else str(k - 2))
                stored[0] = time.monotonic()
                checker.ambient(path) if k == 1 else checker.led(k - 2, path)

            try:
                path = ctl.capture_into(session, ctx, f"pose {pose + 1}/{run.poses} ",
                                        on_frame=check)
            except CaptureError as err:
                if not isinstance(err.__cause__, PoseRefused):
                    raise
                refused = err.__cause__
            except PoseRefused as last:            # on the last frame: the cycle was over
                session.mark_incomplete(str(last))
                refused = last
            else:
                verdict = checker.done(stored[0])
                log.info("pose %d OK: verdict %.2f s after its last frame", pose + 1,
                         verdict.seconds_after_last_frame)
                return path, verdict
            log.info("pose %d refused %.2f s after its last frame", pose + 1,
                     time.monotonic() - stored[0])
            return session.path, refused

        return capture_pose

    def finish(self, ctl: Controller, result: tuple[Path, Any]) -> None:
        run = ctl.calibration
        if run is None:
            return
        path, verdict = result
        pose = _next_pose(run)
        if isinstance(verdict, PoseRefused):
            log.warning("pose %d refused: %s", pose + 1, verdict)
            run.problem = verdict.rows            # not kept: the guide asks for it again
            return
        run.normals[pose] = verdict.normal
        if run.retake:
            run.dirs[run.retake.pop(0)] = path      # the retake replaces that pose
        else:
            run.dirs.append(path)
        ctl.toast(f"pose {pose + 1} OK")

    def page(self, ctl: Controller) -> pages.Page:
        return pages.progress_page("CALIBRATING", *ctl.progress)


class GainGuide(State):
    name = "gain_guide"
    doc = ("last calibration step: the board laid flat with a white card over the mirror; a "
           "MODE hold skips the gain step (gains stay 1)")
    shows = ('"CALIBRATE gains: lay the board flat, mirror covered with the white card, press '
             'SHUTTER; hold MODE: skip"')
    hint = "SHUTTER: capture card"
    transitions = (Go("shutter", "gain_capture", condition=_charged),
                   Go("mode_hold", "locating", before=lambda ctl: ctl.toast("Gains skipped "
                                                                            "(all 1)")))

    def page(self, ctl: Controller) -> pages.Page:
        return pages.gain_guide_page()


class GainCapture(State):
    name = "gain_capture"
    doc = ("the card captured in a worker: metered under LED 0 where `capture.auto_exposure` "
           "= \"calibration\", ambient + one frame per LED into "
           "`<data_root>/calibration-sessions/<name>/gains/`, then (`calibration."
           "response_bracket`) LED 0's frame at a bracket of shutter speeds into "
           "`.../response/` for the camera's response curve")
    shows = "progress bar, frame k/n and the exposure; then bracket k/n and its speed"
    armed = True
    done = "gains_captured"
    transitions = (Go("gains_captured", "locating"),)

    def enter(self, ctl: Controller) -> None:
        ctl.progress = (0.0, ["white card"])

    def job(self, ctl: Controller) -> JobFn:
        run = ctl.calibration

        def capture_card(ctx: JobContext) -> tuple[Path, Path | None, dict[str, Any]]:
            ctl.require_camera()
            ctx.progress(0.0, ["white card: metering" if ctl.config.capture.auto_exposure
                               == "calibration" else "white card"])
            exposure = ctl.expose_for_card()
            session = new_gain_session(ctl.data_root, run.name,
                                       {"camera": ctl.camera.summary(), "exposure": exposure})
            path = ctl.capture_into(session, ctx, "gains ", note=exposure_note(exposure))
            return path, ctl.bracket_card(run.name, ctx, exposure), exposure

        return capture_card

    def finish(self, ctl: Controller, result: tuple[Path, Path | None, dict[str, Any]]
               ) -> None:
        if ctl.calibration is not None:
            run = ctl.calibration
            run.gain_dir, run.bracket_dir, run.exposure = result

    def page(self, ctl: Controller) -> pages.Page:
        return pages.progress_page("CALIBRATING GAINS", *ctl.progress)


class Locating(State):
    name = "locating"
    doc = ("worker: LED positions from the poses, then (if the card was captured) the "
           "camera's response curve from the card's bracket and each LED's "
           "beam (axis, mu) and gain from the white card lit by it, its JPEGs read through "
           "that curve (docs/beams.md, docs/radiometry.md), saved as "
           "`<data_root>/calibration/<name>.json` and `latest.json`, then the BEAMS page; "
           "without the card the beams as built are saved, marked assumed; if only the beam "
           "fit fails, the positions are still saved (gains not measured) and the error page "
           "says why; a MODE hold cancels")
    shows = "progress bar"
    hint = "Hold MODE to cancel"
    done = "calibrated"
    transitions = (Go("calibrated", "idle"), Go("mode_hold", "idle", before=_cancel))

    def enter(self, ctl: Controller) -> None:
        ctl.progress = (0.0, ["finding LEDs"])

    def job(self, ctl: Controller) -> JobFn:
        run = ctl.calibration

        def locate(ctx: JobContext) -> Path:
            return ctl.locator.locate(run.name, run.dirs, lambda f, m: ctx.progress(f, [m]),
                                      ctx.cancel, gain_dir=run.gain_dir,
                                      bracket_dir=run.bracket_dir, exposure=run.exposure)

        return locate

    def finish(self, ctl: Controller, result: Path) -> None:
        ctl.toast("Calibration saved" if gains_measured(Path(result))
                  else "Saved, no LED gains")
        ctl.calibration = None
        ctl.page = "beams-0"          # the calibration's result: each LED's beam

    def page(self, ctl: Controller) -> pages.Page:
        fraction, rows = ctl.progress
        return pages.progress_page("LOCATING LEDS", fraction, [*rows[:1], "hold MODE: cancel"])


class Exporting(State):
    name = "exporting"
    doc = ("worker: verified copy of every complete session not yet exported to "
           "`<stick>/smartflash/<session>/`, then of the calibration files (intrinsics, LED "
           "positions and gains, latest.json) the stick lacks to `<stick>/smartflash/"
           "calibration/`, then `<stick>/smartflash/index.html` rebuilt from the sessions on "
           "the stick; entered on every insertion, with nothing new too")
    shows = "MB done / total, ETA"
    done = "exported"
    transitions = (Go("exported", "idle"),)

    def enter(self, ctl: Controller) -> None:
        ctl.progress = (0.0, ["checking space"])

    def job(self, ctl: Controller) -> JobFn:
        mount = ctl.stick

        def export(ctx: JobContext) -> Any:
            started = time.monotonic()

            def progress(done: int, total: int, label: str) -> None:
                elapsed = time.monotonic() - started
                eta = (total - done) * elapsed / done if done and elapsed > 2.0 else None
                ctx.progress(done / total if total else 1.0,
                             [f"{done / 1e6:.1f} of {total / 1e6:.1f} MB",
                              pages.format_eta(eta)])

            return ctl.exporter.run(ctl.store.sessions(), mount,
                                    present=lambda: ctl.detector.present(mount),
                                    progress=progress, cancel=ctx.cancel,
                                    calibration=ctl.data_root / CALIBRATION)

        return export

    def failed(self, ctl: Controller, error: BaseException) -> None:
        # Marked here, on the event thread that also polls the stick, and only while the
        # stick is still seen: the poll that sees it go clears the mark, so a stick pulled
        # mid-copy is resumed on re-insertion (a mark set by the job thread after that poll
        # blocked the resume).
        if ctl.stick is not None:
            ctl.export_failed(ctl.stick)

    def finish(self, ctl: Controller, result: Any) -> None:
        ctl.last_export = result
        ctl.export_skipped = set(result.skipped)
        if result.skipped or result.foreign:
            ctl.page = "export"           # names the damaged sessions (MODE: next page)
            ctl.toast("Damaged: not exported" if result.skipped
                      else "Stick: unreadable skipped")
        elif result.sessions:
            ctl.toast(f"Exported {len(result.sessions)} session(s)")
        else:
            ctl.toast("Stick: all exported")

    def page(self, ctl: Controller) -> pages.Page:
        return pages.progress_page("EXPORTING", *ctl.progress)


def _acknowledge(ctl: Controller) -> None:
    ctl.error = None
    ctl.ring.clear_fault()
    if ctl.calibration is not None:
        ctl.calibration.resume = None


def _resume_point(ctl: Controller) -> str | None:
    """Where a calibration interrupted by the error goes on (None: it is abandoned): a pose
    capture at the same pose, the gain step at the card, an LED seen in too few poses at the
    poses to retake; set up the run for it."""
    run, failure = ctl.calibration, ctl.failure
    if run is None or failure is None:
        return None
    state, err = failure
    if state in ("intrinsics_guide", "intrinsics_capture"):
        return "intrinsics_guide"
    if state == "intrinsics_solving":
        run.view_total = len(run.views) + 2     # two more views where the message says
        return "intrinsics_guide"
    if state in ("guiding", "calibrating"):
        return "guiding"
    if state in ("gain_guide", "gain_capture"):
        return "gain_guide"
    if state == "locating" and isinstance(err, LedNotSeenError):
        run.retake, run.retake_led, run.locate_next = list(err.retake), err.led, True
        return "guiding"
    named = _named_pose(err, run) if state == "locating" else None
    if named is not None:               # the fit names a pose: that one again, not pose 1
        run.retake, run.retake_led, run.locate_next = [named], None, True
        run.problem = [f"Pose {named + 1} failed", "in the fit: take it", "again"]
        return "guiding"
    if state == "locating" and run.gain_dir is not None and calibration_saved(ctl.data_root,
                                                                              run.name):
        run.gain_dir = None             # the positions are saved: only the card again
        return "gain_guide"
    return None


def _named_pose(err: BaseException, run: Any) -> int | None:
    """The kept pose (0-based) whose folder an error's message names, if any."""
    message = str(err)
    for k, folder in enumerate(run.dirs):
        if f"{folder}{os.sep}" in message or f"{folder}:" in message:
            return k
    return None


def _resuming_at(dest: str) -> Callable[[Controller], bool]:
    """Condition: the interrupted calibration goes on at `dest`."""
    return lambda ctl: ctl.calibration is not None and ctl.calibration.resume == dest


class Error(State):
    name = "error"
    doc = ("a short message and what to do; a MODE hold acknowledges; a calibration "
           "interrupted here goes on where it stopped: a failed pose capture at that pose, a "
           "fault in the gain step at the card (not pose 1), an LED seen in fewer than two "
           "poses at the pose the page names for a retake")
    shows = 'the message, e.g. "Another program holds the camera."'
    hint = "Hold MODE to continue"
    transitions = (Go("mode_hold", "intrinsics_guide", before=_acknowledge,
                      condition=_resuming_at("intrinsics_guide")),
                   Go("mode_hold", "guiding", before=_acknowledge,
                      condition=_resuming_at("guiding")),
                   Go("mode_hold", "gain_guide", before=_acknowledge,
                      condition=_resuming_at("gain_guide")),
                   Go("mode_hold", "idle", before=_acknowledge))

    def enter(self, ctl: Controller) -> None:
        ctl.worker.cancel()
        resume = _resume_point(ctl)
        if resume is None:
            ctl.calibration = None
        else:
            ctl.calibration.resume = resume

    def mode_press(self, ctl: Controller) -> None:
        """A short MODE press shows the next part of a message longer than the page."""
        message, action = ctl.error or ("", "")
        parts = pages.error_page(message, action).parts
        if parts > 1:
            ctl.error_part = (ctl.error_part + 1) % parts
            ctl.render()
        else:
            ctl.busy("mode_press")

    def page(self, ctl: Controller) -> pages.Page:
        message, action = ctl.error or ("Unknown error", "Hold MODE: continue")
        return pages.error_page(message, action, ctl.error_part)


class PoweringOff(State):
    name = "powering_off"
    doc = ("battery below `battery.critical_percent` (from any state): the job is asked to "
           "stop (a capture finishes its frame and is kept incomplete, solve and export stop "
           "with nothing half written), LEDs forced low, then sync and power off through "
           "systemd")
    shows = '"BATTERY EMPTY: stopping safely, powering off"'
    hint = "Battery empty"

    def enter(self, ctl: Controller) -> None:
        ctl.worker.cancel()
        ctl.power_off_when_idle()

    def page(self, ctl: Controller) -> pages.Page:
        return pages.text_page("BATTERY EMPTY", ["Stopping safely...", "LEDs off, data synced",
                                                 "Powering off.", "Charge the battery."])


ALL_STATES: tuple[State, ...] = (Starting(), Idle(), Capturing(), Solving(),
                                 IntrinsicsGuide(), IntrinsicsCapture(), IntrinsicsSolving(),
                                 Guiding(), Calibrating(), GainGuide(), GainCapture(),
                                 Locating(), Exporting(), Error(), PoweringOff())
# Edges from every state: a fault to the error page, an empty battery to powering off.
GLOBAL_EDGES = (Go("fail", "error"), Go("battery_critical", "powering_off"))
BY_NAME: dict[str, State] = {state.name: state for state in ALL_STATES}
BY_DONE_EVENT: dict[str, State] = {state.done: state for state in ALL_STATES if state.done}
