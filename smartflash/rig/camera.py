"""The real camera: a python-gphoto2 adapter keeping one camera session open.

Opening a camera over PTP costs seconds (the prototype re-opened it per frame: 15 s for four
LEDs), so one session stays open across captures and `reconnect()` re-opens it after a
disconnect or the camera's sleep. gphoto2 is imported inside `open()`: libgphoto2 picks its
port drivers when the module is first imported, and the simulation points it at the bundled
virtual camera (`VCAMERADIR`) before that happens.

Which choice means what we ask is `camera_choices`; how a value reaches each widget type, and
which shortfalls are warnings or a `CameraSettingError` saying what to do on the camera, is
`camera_widgets`. Both were checked against excerpts of real cameras' `gphoto2
--list-all-config` output (tests/data/camera_dumps/, each with its source).

Error codes are libgphoto2's (gphoto2-result.h, gphoto2-port-result.h); the PTP event code
0x400A "StoreFull" is from PIMA 15740 (PTP) section 12.5.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable, Sequence
from types import ModuleType, TracebackType
from typing import Any, Literal, Protocol, TypeVar

from smartflash.core.exposure import parse_seconds
from smartflash.rig import camera_widgets as cw
from smartflash.rig.camera_api import (
    CameraBusyError,
    CameraClaimedError,
    CameraDisconnectedError,
    CameraError,
    CameraNotFoundError,
    CameraSettingError,
    CameraSettings,
    CameraStorageFullError,
    CameraTimeoutError,
    CapturedFile,
)
from smartflash.rig.camera_choices import (
    files_per_exposure,
    match_aperture,
    match_capture_target,
    match_continuous,
    match_image_format,
    match_iso,
    match_shutter_speed,
)
from smartflash.rig.camera_locale import pin_c_locale

log = logging.getLogger(__name__)

T = TypeVar("T")


class Release(Protocol):
    """A wired remote release (`smartflash.rig.release.WiredRelease`)."""

    def press(self) -> None: ...

    def let_go(self) -> None: ...

# libgphoto2 result codes (gphoto2-result.h, gphoto2-port-result.h)
GP_ERROR = -1
GP_ERROR_BAD_PARAMETERS = -2
GP_ERROR_NO_MEMORY = -3
GP_ERROR_UNKNOWN_PORT = -5
GP_ERROR_NOT_SUPPORTED = -6
GP_ERROR_IO = -7
GP_ERROR_TIMEOUT = -10
GP_ERROR_IO_READ = -34
GP_ERROR_IO_WRITE = -35
GP_ERROR_IO_USB_FIND = -52
GP_ERROR_IO_USB_CLAIM = -53
GP_ERROR_MODEL_NOT_FOUND = -105
GP_ERROR_FILE_NOT_FOUND = -108
GP_ERROR_CAMERA_BUSY = -110
GP_ERROR_NO_SPACE = -115

# Canon EOS burst (libgphoto2 camlibs/ptp2/config.c): the drive mode widget and the remote
# release, whose "Press Full" holds the shutter button down until "Release Full".
DRIVE_WIDGETS = cw.DRIVE_WIDGETS
RELEASE_WIDGET = "eosremoterelease"
RELEASE_PRESS = "Press Full"
RELEASE_LET_GO = "Release Full"

_NOT_FOUND_AT_OPEN = {GP_ERROR_MODEL_NOT_FOUND, GP_ERROR_IO_USB_FIND, GP_ERROR_UNKNOWN_PORT,
                      GP_ERROR_FILE_NOT_FOUND}
_DISCONNECTED = {GP_ERROR_IO, GP_ERROR_IO_USB_FIND, GP_ERROR_IO_READ, GP_ERROR_IO_WRITE}
_STORE_FULL_EVENT = re.compile(r"PTP Event 400a\b", re.IGNORECASE)

MSG_NOT_FOUND = "no camera found: check the USB cable and that the camera is on"
MSG_CLAIMED = (
    "could not claim the camera's USB device: another program holds it, usually the desktop's "
    "photo importer gvfs-gphoto2-volume-monitor or another gphoto2. Fix: "
    "'systemctl --user mask --now gvfs-gphoto2-volume-monitor.service' (for all users: "
    "'sudo systemctl --global mask gvfs-gphoto2-volume-monitor.service'), or close the other "
    "program; then switch the camera off and on"
)
MSG_STORE_FULL = (
    "the camera's store is full: free space on the card, or capture to the camera's memory "
    "(capture_target = \"sdram\") and delete each image after download"
)


def camera_error(code: int, detail: str, operation: str, *, opened: bool) -> CameraError:
    """The typed error, with a message a user can act on, for libgphoto2 result `code`.

    `opened` tells a camera that is missing at open (not found) from one that went away
    mid-session (disconnected): libgphoto2 reports both as -52.
    """
    cause = f" (libgphoto2 {code}: {detail})"
    if not opened and code in _NOT_FOUND_AT_OPEN:
        return CameraNotFoundError(MSG_NOT_FOUND + cause)
    if code == GP_ERROR_IO_USB_CLAIM:
        return CameraClaimedError(MSG_CLAIMED + cause)
    if code == GP_ERROR_CAMERA_BUSY:
        return CameraBusyError(
            f"camera busy during {operation} (still writing, focusing or showing a menu): "
            "use manual focus, leave the menus and try again" + cause)
    if opened and code in _DISCONNECTED:
        return CameraDisconnectedError(
            f"camera disconnected during {operation}: check the USB cable and that the camera "
            "has not switched itself off (auto power off)" + cause)
    if code == GP_ERROR_TIMEOUT:
        return CameraTimeoutError(
            f"camera did not answer in time during {operation}: check the cable, "
            "then switch the camera off and on" + cause)
    if code == GP_ERROR_NO_SPACE or (operation == "capture" and code == GP_ERROR_NO_MEMORY):
        # ptp2 answers a StoreFull event during capture with GP_ERROR_NO_MEMORY.
        return CameraStorageFullError(MSG_STORE_FULL + cause)
    return CameraError(f"camera error during {operation}" + cause)


__all__ = ["GPhotoCamera", "camera_error", "match_aperture", "match_capture_target",
           "match_continuous", "match_image_format", "match_iso", "match_shutter_speed",
           "parse_seconds"]


class GPhotoCamera:
    """One camera on USB through python-gphoto2 (the `Camera` protocol of `camera_api`).

    capture_mode "trigger" fires the shutter and waits for the camera's FILE_ADDED event
    under a deadline of twice the exposure plus `margin_s` (long-exposure noise reduction
    doubles the time); "capture" uses libgphoto2's blocking capture, whose timeouts are the
    driver's. A camera that cannot trigger falls back to "capture". `gphoto` is the
    python-gphoto2 module (None: imported at `open()`, after pinning the C locale); tests pass
    a stand-in with its API. `notices` holds short lines for the OLED from the last
    `configure()` (drive mode, focus) that need a hand on the camera but stop nothing.
    """

    def __init__(self, port: str | None = None, *,
                 capture_mode: Literal["trigger", "capture"] = "trigger",
                 margin_s: float = 10.0, unknown_exposure_s: float = 30.0,
                 busy_retries: int = 4, busy_backoff_s: float = 0.2,
                 pair_wait_s: float = 1.0, wired_release: Release | None = None,
                 gphoto: Any = None) -> None:
        if capture_mode not in ("trigger", "capture"):
            raise ValueError(f"capture_mode must be 'trigger' or 'capture', not {capture_mode!r}")
        self.port = port
        self.capture_mode = capture_mode
        self.margin_s = margin_s
        self.unknown_exposure_s = unknown_exposure_s
        self.busy_retries = busy_retries
        self.busy_backoff_s = busy_backoff_s
        self.pair_wait_s = pair_wait_s
        self._expected_files: int | None = None
        self._drive_before: str | None = None   # the drive mode a burst changed
        self._wired_release = wired_release
        self._lock = threading.RLock()
        self._gp: ModuleType | None = None
        self._camera: Any = None
        self._settings: CameraSettings | None = None
        self._exposure_s: float | None = None
        self._trigger = capture_mode == "trigger"
        self._gphoto_module = gphoto
        self.notices: list[str] = []

    # -- session -------------------------------------------------------------------------

    def open(self) -> None:
        """Open the camera session (a no-op when it is open)."""
        with self._lock:
            if self._camera is not None:
                return
            gp = self._gphoto_module
            if gp is None:
                pin_c_locale()          # before libgphoto2 loads its translations
                import gphoto2 as gp  # late: VCAMERADIR must be set before the first import
            self._gp = gp
            camera = gp.Camera()
            try:
                if self.port is not None:
                    ports = gp.PortInfoList()
                    ports.load()
                    camera.set_port_info(ports[ports.lookup_path(self.port)])
                camera.init()
            except gp.GPhoto2Error as err:
                error = camera_error(err.code, err.string, "open", opened=False)
                if self.port is not None:
                    error = type(error)(f"{error} [port {self.port}]")
                raise error from err
            self._camera = camera
            self._trigger = self.capture_mode == "trigger"
            config = self._call("open", camera.get_config)
            self._exposure_s = self._read_exposure(config)
            self._expected_files = self._read_file_count(config)
            log.info("camera open: %s", self._abilities_model())

    def close(self) -> None:
        """End the session; errors from a camera that is already gone are only logged."""
        with self._lock:
            camera, self._camera = self._camera, None
            if camera is None:
                return
            try:
                camera.exit()
            except self._gp.GPhoto2Error as err:  # type: ignore[union-attr]
                log.debug("camera exit failed (camera gone?): %s", err)

    def reconnect(self) -> list[str]:
        """Close and re-open (after a disconnect or sleep); re-applies the last settings.

        Returns the warnings of re-applying them.
        """
        with self._lock:
            self.close()
            self.open()
            return self.configure(self._settings) if self._settings is not None else []

    def __enter__(self) -> GPhotoCamera:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._camera is not None

    # -- settings ------------------------------------------------------------------------

    def configure(self, settings: CameraSettings) -> list[str]:
        """Apply what the camera offers; one warning (also logged) per setting it cannot take
        where the camera's own value will do, a `CameraSettingError` naming each setting and
        what to do on the camera where it will not (camera_widgets.py). Fills `notices`."""
        with self._lock:
            camera = self._require_open()
            gp = self._gp
            config = self._call("configure", camera.get_config)
            self._settings = settings
            warnings: list[str] = []
            problems: list[CameraSettingError] = []
            notices: list[str] = []

            def step(apply: Callable[[], str | None]) -> str | None:
                try:
                    warning = apply()
                except CameraSettingError as err:
                    problems.append(err)
                    return None
                except (TypeError, ValueError, AttributeError) as err:   # an odd widget
                    problems.append(CameraSettingError(
                        f"camera's config has a widget the adapter cannot read "
                        f"({type(err).__name__}: {err}): report it with the output of "
                        "`gphoto2 --list-all-config`"))
                    return None
                if warning:
                    log.warning("%s", warning)
                    warnings.append(warning)
                return warning

            for setting in cw.SETTINGS:
                value = getattr(settings, setting.field)
                if value is not None:
                    step(lambda s=setting, v=str(value): cw.apply_setting(gp, config, s, v,
                                                                          self._send))
            if settings.white_balance:
                step(lambda: cw.fix_white_balance(gp, config, settings.white_balance or "",
                                                  self._send))
            if settings.focus == "manual" and step(
                    lambda: cw.check_focus(gp, config, self._send)):
                notices.append("Check the lens is on MF")
            state, drive = cw.drive_state(gp, config)
            if state == "single" and self._can_release(config):
                log.warning("drive mode %r cannot be set to continuous over USB: single frames; "
                            "%s", drive, cw.DRIVE_HOW)
                notices.append("Single drive: set continuous drive on the camera for the "
                               "fast cycle")
            self.notices = notices
            self._exposure_s = self._read_exposure(config)
            self._expected_files = self._read_file_count(config)
            if problems:
                raise CameraSettingError("; ".join(str(p) for p in problems),
                                         oled=problems[0].oled)
            return warnings

    def _send(self, name: str, widget: Any) -> None:
        self._call("configure", self._require_open().set_single_config, name, widget)

    def _find_widget(self, config: Any, names: Sequence[str]) -> tuple[str, Any] | None:
        return cw.find_widget(self._gp, config, names)

    def _current(self, config: Any, names: Sequence[str]) -> str | None:
        return cw.current_value(self._gp, config, names)

    def _read_exposure(self, config: Any) -> float | None:
        current = self._current(config, cw.BY_FIELD["shutter_speed"].names)
        return None if current is None else parse_seconds(current)

    def shutter_speeds(self) -> list[str] | None:
        """The shutterspeed widget's choices (None: no such widget, or read-only)."""
        with self._lock:
            camera = self._require_open()
            gp = self._gp
            assert gp is not None
            config = self._call("configure", camera.get_config)
            found = self._find_widget(config, cw.BY_FIELD["shutter_speed"].names)
            if found is None or found[1].get_readonly() or found[1].get_type() not in (
                    gp.GP_WIDGET_RADIO, gp.GP_WIDGET_MENU):
                return None
            return [str(c) for c in found[1].get_choices()]

    def read_widgets(self, names: Sequence[str]) -> dict[str, str]:
        """Current values of the named config widgets the camera has (doctor). A name
        "label:TEXT" finds the first widget whose label contains TEXT (case-insensitive):
        settings libgphoto2 leaves unnamed sit under /main/other/<hex code> with a label."""
        with self._lock:
            config = self._call("configure", self._require_open().get_config)
            found = {}
            for name in names:
                if name.startswith("label:"):
                    value = cw.value_by_label(config, name.removeprefix("label:"))
                else:
                    value = self._current(config, (name,))
                if value is not None:
                    found[name] = value
            return found

    def _read_file_count(self, config: Any) -> int | None:
        """Files per exposure its image format makes (2 for RAW+JPEG), None if unknown."""
        current = self._current(config, cw.BY_FIELD["image_format"].names)
        return None if current is None else files_per_exposure(current)

    # -- capture -------------------------------------------------------------------------

    def capture_deadline_s(self) -> float:
        """Seconds a capture may take: twice the exposure (noise reduction) plus the margin."""
        exposure = self._exposure_s if self._exposure_s is not None else self.unknown_exposure_s
        return 2.0 * exposure + self.margin_s

    def capture(self) -> tuple[CapturedFile, ...]:
        """Expose one frame; returns, once the exposure is over and the files are on the
        camera, every file the camera made of it (RAW+JPEG: both, RAW first as Canon
        reports them)."""
        with self._lock:
            camera = self._require_open()
            gp = self._gp
            assert gp is not None
            if self._trigger:
                self._drain_events()
                try:
                    self._call("capture", camera.trigger_capture)
                except CameraError as err:
                    if getattr(err.__cause__, "code", None) != GP_ERROR_NOT_SUPPORTED:
                        raise
                    log.info("camera cannot trigger: using blocking capture")
                    self._trigger = False
                else:
                    return self._wait_for_files(time.monotonic() + self.capture_deadline_s())
            path = self._call("capture", camera.capture, gp.GP_CAPTURE_IMAGE)
            first = CapturedFile(folder=path.folder, name=path.name)
            # A blocking capture returns one file; a RAW+JPEG camera announces the other by
            # FILE_ADDED afterwards (libgphoto2 issue 156).
            if self._expected_files == 1:
                return (first,)
            return self._wait_for_files(time.monotonic() + self.capture_deadline_s(), [first])

    def _wait_for_files(self, deadline: float,
                        found: list[CapturedFile] | None = None) -> tuple[CapturedFile, ...]:
        """Collect FILE_ADDED events until the image format's file count is reached, or
        CAPTURE_COMPLETE came (then 0.1 s more, as gphoto2's own CLI drains), or no file came
        for `pair_wait_s` after the last one (a card target sends no CAPTURE_COMPLETE on
        some Canons: libgphoto2 issue 929)."""
        gp = self._gp
        assert gp is not None
        found = list(found or [])
        expected = self._expected_files
        quiet_until = time.monotonic() + self.pair_wait_s if found else None
        while True:
            now = time.monotonic()
            if expected is not None and len(found) >= expected:
                return tuple(found)
            if quiet_until is not None and now >= quiet_until:
                if expected is not None and len(found) < expected:
                    log.warning("camera made %d of the %d files its image format promises",
                                len(found), expected)
                return tuple(found)
            if now >= deadline:
                if found:
                    return tuple(found)
                raise CameraTimeoutError(
                    f"no image from the camera within {self.capture_deadline_s():.1f} s of the "
                    f"trigger (twice the exposure plus {self.margin_s:.1f} s): check the "
                    "camera's focus mode (use manual focus) and that it is not showing a menu")
            limit = min(deadline, quiet_until) if quiet_until is not None else deadline
            timeout_ms = max(1, int(min(limit - now, 0.5) * 1000))
            event, data = self._call("capture", self._camera.wait_for_event, timeout_ms)
            if event == gp.GP_EVENT_FILE_ADDED:
                found.append(CapturedFile(folder=data.folder, name=data.name))
                quiet_until = time.monotonic() + self.pair_wait_s
            elif event == gp.GP_EVENT_CAPTURE_COMPLETE and found:
                quiet_until = min(quiet_until or deadline, time.monotonic() + 0.1)
            elif event == gp.GP_EVENT_UNKNOWN and _STORE_FULL_EVENT.search(str(data)):
                raise CameraStorageFullError(MSG_STORE_FULL + f" (camera event: {data})")

    def _drain_events(self) -> None:
        """Consume queued events so a stale FILE_ADDED is not taken for this capture's file."""
        gp = self._gp
        assert gp is not None
        for _ in range(100):
            event, data = self._call("capture", self._camera.wait_for_event, 0)
            if event == gp.GP_EVENT_TIMEOUT:
                return
            if event == gp.GP_EVENT_FILE_ADDED:
                log.warning("late image %s/%s left on the camera", data.folder, data.name)

    # -- burst: continuous drive held by the remote release (Canon EOS) -------------------

    def _can_release(self, config: Any) -> bool:
        """A release to hold for a burst: the wired one, or `eosremoterelease` over USB."""
        return self._wired_release is not None or self._find_widget(
            config, (RELEASE_WIDGET,)) is not None

    def supports_burst(self) -> bool:
        """The camera can shoot a burst: a release to hold (the wired one, or the remote
        release over USB) and continuous drive, now or set over USB. A camera whose drive
        mode reads single and cannot be set (entry-level EOS: `Choice: 0 Single`) shoots
        single frames instead, and says so (`notices`). With the wired release and no drive
        widget at all the drive is set by hand and cannot be checked."""
        with self._lock:
            config = self._call("burst", self._require_open().get_config)
            if not self._can_release(config):
                return False
            state, drive = cw.drive_state(self._gp, config)
            if state == "single":
                log.warning("drive mode %r: no burst, single frames; %s", drive, cw.DRIVE_HOW)
                notice = "Single drive: set continuous drive on the camera for the fast cycle"
                if notice not in self.notices:
                    self.notices.append(notice)
                return False
            if state == "unknown" and self._wired_release is None:
                return False
            return True

    def start_burst(self) -> None:
        """Continuous drive, then the release held down (`eosremoterelease` "Press Full", or
        the wired release): the camera shoots at its own rate until `stop_burst`. A camera
        whose drive mode reads single and cannot be set is refused before the release is
        touched: held in single drive it would shoot one frame, not a burst."""
        with self._lock:
            camera = self._require_open()
            config = self._call("burst", camera.get_config)
            drive = self._find_widget(config, DRIVE_WIDGETS)
            release = self._find_widget(config, (RELEASE_WIDGET,))
            wired = self._wired_release
            if wired is None and release is None:
                raise CameraError("this camera offers no remote release over USB "
                                  f"({RELEASE_WIDGET}): set capture.trigger = \"single\", or "
                                  "wire the remote socket (capture.release_pin, "
                                  "hardware/wiring.md)")
            state, current = cw.drive_state(self._gp, config)
            if state == "single" or (state == "unknown" and wired is None):
                shown = (f"reads {current!r} and cannot be set to continuous over USB"
                         if state == "single" else
                         f"is not reported over USB ({' / '.join(DRIVE_WIDGETS)})")
                raise CameraError(f"the camera's drive mode {shown}: {cw.DRIVE_HOW}, or set "
                                  'capture.trigger = "single"',
                                  oled="Set continuous drive on camera")
            if state == "settable" and drive is not None:
                name, widget = drive
                choice = match_continuous(cw.choices_of(self._gp, widget))
                self._drive_before = str(widget.get_value())
                widget.set_value(choice)
                self._call("burst", camera.set_single_config, name, widget)
            if state == "unknown":
                log.warning("the camera reports no drive mode over USB: the wired release "
                            "bursts only if continuous drive is set on the camera")
            self._drain_events()
            if wired is not None:
                wired.press()
                return
            assert release is not None
            release[1].set_value(RELEASE_PRESS)
            self._call("burst", camera.set_single_config, RELEASE_WIDGET, release[1])

    def stop_burst(self) -> None:
        """Let go of the release and put the drive mode back as it was."""
        with self._lock:
            if self._wired_release is not None:
                self._wired_release.let_go()
            camera = self._require_open()
            config = self._call("burst", camera.get_config)
            release = self._find_widget(config, (RELEASE_WIDGET,))
            if release is not None and self._wired_release is None:
                release[1].set_value(RELEASE_LET_GO)
                self._call("burst", camera.set_single_config, RELEASE_WIDGET, release[1])
            drive = self._find_widget(config, DRIVE_WIDGETS)
            before, self._drive_before = self._drive_before, None
            if drive is not None and before is not None and str(drive[1].get_value()) != before:
                drive[1].set_value(before)
                self._call("burst", camera.set_single_config, drive[0], drive[1])

    def burst_files(self, expected: int, timeout_s: float) -> list[CapturedFile]:
        """Every file of the burst in the order the camera announced them: `expected`
        frames times the image format's files per frame, or what came until `pair_wait_s`
        passed with no new file (or `timeout_s` in all)."""
        with self._lock:
            self._require_open()
            gp = self._gp
            assert gp is not None
            want = expected * (self._expected_files or 1)
            deadline = time.monotonic() + timeout_s
            found: list[CapturedFile] = []
            quiet_until = deadline
            while len(found) < want and (now := time.monotonic()) < min(deadline, quiet_until):
                timeout_ms = max(1, int(min(min(deadline, quiet_until) - now, 0.5) * 1000))
                event, data = self._call("burst", self._camera.wait_for_event, timeout_ms)
                if event == gp.GP_EVENT_FILE_ADDED:
                    found.append(CapturedFile(folder=data.folder, name=data.name))
                    quiet_until = time.monotonic() + self.pair_wait_s
            return found

    def download(self, captured: CapturedFile) -> bytes:
        """The file's bytes, as the camera stores them."""
        with self._lock:
            camera = self._require_open()
            gp = self._gp
            assert gp is not None
            camera_file = self._call("download", camera.file_get, captured.folder,
                                     captured.name, gp.GP_FILE_TYPE_NORMAL)
            return bytes(memoryview(camera_file.get_data_and_size()))

    def delete(self, captured: CapturedFile) -> None:
        """Delete the file from the camera; one already gone (camera memory) is not an error."""
        with self._lock:
            camera = self._require_open()
            try:
                self._call("delete", camera.file_delete, captured.folder, captured.name)
            except CameraError as err:
                if getattr(err.__cause__, "code", None) != GP_ERROR_FILE_NOT_FOUND:
                    raise
                log.debug("%s/%s already gone from the camera", captured.folder, captured.name)

    # -- description ---------------------------------------------------------------------

    def summary(self) -> dict[str, Any]:
        """Model, serial, lens, manufacturer and current settings, for the session manifest."""
        with self._lock:
            camera = self._require_open()
            gp = self._gp
            assert gp is not None
            config = self._call("summary", camera.get_config)
            return {
                "manufacturer": self._current(config, ("manufacturer",)),
                "model": self._current(config, ("cameramodel", "model"))
                or self._abilities_model(),
                "driver_model": self._abilities_model(),
                "serial": self._current(config, ("serialnumber", "eosserialnumber")),
                "lens": self._current(config, ("lensname", "lens")),
                "firmware": self._current(config, ("deviceversion",)),
                "port": camera.get_port_info().get_path(),
                "libgphoto2": gp.gp_library_version(gp.GP_VERSION_SHORT)[0],
                "settings": {s.field: self._current(config, s.names) for s in cw.SETTINGS},
                "white_balance": self._current(config, cw.WHITE_BALANCE_WIDGETS),
                "focus_mode": self._current(config, cw.FOCUS_WIDGETS),
                "drive_mode": self._current(config, cw.DRIVE_WIDGETS),
            }

    def _abilities_model(self) -> str:
        return str(self._require_open().get_abilities().model)

    # -- plumbing ------------------------------------------------------------------------

    def _require_open(self) -> Any:
        if self._camera is None:
            raise CameraError("camera is not open: call open() first")
        return self._camera

    def _call(self, operation: str, function: Callable[..., T], *args: Any) -> T:
        """Call libgphoto2, retrying "busy" with exponential backoff, mapping its errors."""
        gp = self._gp
        assert gp is not None
        attempt = 0
        while True:
            try:
                return function(*args)
            except gp.GPhoto2Error as err:
                if err.code != GP_ERROR_CAMERA_BUSY or attempt >= self.busy_retries:
                    raise camera_error(err.code, err.string, operation, opened=True) from err
                delay = self.busy_backoff_s * 2**attempt
                log.debug("camera busy during %s, retrying in %.2f s", operation, delay)
                time.sleep(delay)
                attempt += 1
