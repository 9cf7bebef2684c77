"""What the error page says: a short message and what to do, for each kind of failure."""

from __future__ import annotations

import errno

from smartflash.appliance.export import ExportError, StickFullError, StickRemovedError
from smartflash.core.session import SessionError
from smartflash.rig.camera_api import (
    CameraBusyError,
    CameraClaimedError,
    CameraDisconnectedError,
    CameraError,
    CameraNotFoundError,
    CameraStorageFullError,
    CameraTimeoutError,
)
from smartflash.rig.leds import LedSafetyError, LedWatchdogError

ACK = "Hold MODE: continue"


def _root_cause(err: BaseException) -> BaseException:
    """The camera or OS error a CaptureError (or similar wrapper) was raised from."""
    seen = err
    while seen.__cause__ is not None and not isinstance(seen, CameraError | OSError):
        seen = seen.__cause__
    return seen


def describe(err: BaseException) -> tuple[str, str]:
    """(message, action) for the error page."""
    cause = _root_cause(err)
    if isinstance(cause, CameraClaimedError):
        return "Another program holds the camera.", "Close it; hold MODE"
    if isinstance(cause, CameraNotFoundError):
        return "No camera found. Check USB cable and power.", ACK
    if isinstance(cause, CameraDisconnectedError):
        return "Camera disconnected or asleep.", "Reconnect; hold MODE"
    if isinstance(cause, CameraBusyError | CameraTimeoutError):
        return "Camera did not answer in time.", "Wait; hold MODE"
    if isinstance(cause, CameraStorageFullError):
        return "Camera card full.", "Free card; hold MODE"
    if isinstance(cause, CameraError):
        return f"Camera: {cause}", ACK
    if isinstance(err, StickRemovedError):
        return "Stick removed during export. Nothing lost.", "Re-insert to resume"
    if isinstance(err, StickFullError):
        return "USB stick full.", "Use a bigger stick"
    if isinstance(err, ExportError):
        return f"Export: {err}", ACK
    if isinstance(cause, OSError) and cause.errno == errno.ENOSPC:
        return "Storage full on the device.", "Export, free space"
    if isinstance(cause, LedWatchdogError):
        return "LED watchdog tripped: LEDs forced off.", ACK
    if isinstance(cause, LedSafetyError):
        return f"LED safety: {cause}", ACK
    if isinstance(err, SessionError):
        return f"Storage: {_tail(err)}", ACK
    if type(err).__name__ == "CalibrationError":
        return f"Calibration failed: {_tail(err)}", "Hold MODE; try again"
    if type(err).__name__ == "SolveInputError":
        return f"Solve failed: {_tail(err)}", ACK
    return f"{type(err).__name__}: {_tail(err)}", ACK


def _tail(err: BaseException) -> str:
    """The part of a "<file>: <problem>" message that fits a 21-column screen (the whole
    message goes to the log)."""
    return str(err).rsplit(": ", 1)[-1]
