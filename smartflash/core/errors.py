"""The one error family of Smart Flash and its one cancellation exception.

Every failure the appliance or the command line can explain is a `SmartFlashError`: its str()
is one line naming the file (or device) and the problem, `oled` is the short text the error
page shows, and `fix` the one line telling a person what to do. Each layer has its own
subclass (core, pipeline, rig, appliance, deploy), and each module's errors derive from its
layer's, so the error page and the command line pick their text by type (isinstance), never by
class name. The classes keep their old builtin bases (ValueError, RuntimeError) as second
parents, so callers that catch those still work.

`Cancelled` is the only way a long job (capture, solve, locate, gains, export, batch) reports
that its caller asked it to stop: it is not an error and carries no fix.
"""

from __future__ import annotations

from typing import Protocol

ACK = "Hold MODE: continue"


class SmartFlashError(Exception):
    """Root of every explained failure: one-line message, OLED text and a human fix line."""

    oled: str | None = None  # short text for the error page; None: prefix + the problem
    prefix: str = ""
    fix: str = ACK

    def __init__(self, message: str = "", *, fix: str | None = None,
                 oled: str | None = None) -> None:
        super().__init__(message)
        if fix is not None:
            self.fix = fix
        if oled is not None:
            self.oled = oled

    def __str__(self) -> str:
        # One line, always: a message built from a multi-line library error stays one line.
        return " ".join(super().__str__().split())

    @property
    def tail(self) -> str:
        """The problem part of "<file>: <problem>" (the file part rarely fits an OLED)."""
        return str(self).rsplit(": ", 1)[-1]

    def page_text(self) -> str:
        """What the error page says about this error."""
        return self.oled if self.oled is not None else self.prefix + self.tail


class CoreError(SmartFlashError):
    """Configuration, session store, rig files: the message names the file and the key."""


class PipelineError(SmartFlashError):
    """Calibration and photometry inputs: the message names the file, pose or LED."""


class RigError(SmartFlashError):
    """Camera, LEDs, OLED and the capture cycle: the message names the device."""


class ApplianceError(SmartFlashError):
    """The appliance's own jobs (export to the stick, job control)."""


class DeployError(SmartFlashError):
    """Installing on the Pi, firmware settings, pins."""


class Cancelled(Exception):
    """The caller asked a long job to stop; what it had finished is kept, nothing is half
    written."""


class CancelFlag(Protocol):
    """What a long job checks: anything with is_set(), e.g. threading.Event."""

    def is_set(self) -> bool: ...


def check_cancel(cancel: CancelFlag | None, what: str) -> None:
    """Raise Cancelled("<what> cancelled") when `cancel` is set."""
    if cancel is not None and cancel.is_set():
        raise Cancelled(f"{what} cancelled")
