"""What the error page says: a short message and what to do, chosen by the error's type.

Every explained failure is a SmartFlashError carrying its own page text and fix line
(core/errors.py); a wrapper such as CaptureError shows the camera, LED or storage error it was
raised from, since that is what the person can act on.
"""

from __future__ import annotations

import errno

from smartflash.core.errors import ACK, SmartFlashError

DISK_FULL = ("Storage full on the device.", "Export, free space")


def _root_cause(err: BaseException) -> BaseException:
    """The deepest explained error (or OS error) `err` was raised from, else `err` itself."""
    found, seen = err, err.__cause__
    while seen is not None:
        if isinstance(seen, SmartFlashError | OSError):
            found = seen
        seen = seen.__cause__
    return found


def describe(err: BaseException) -> tuple[str, str]:
    """(message, action) for the error page."""
    cause = _root_cause(err)
    if isinstance(cause, OSError) and cause.errno == errno.ENOSPC:
        return DISK_FULL
    for candidate in (cause, err):
        if isinstance(candidate, SmartFlashError):
            return candidate.page_text(), candidate.fix
    return f"{type(err).__name__}: {_tail(err)}", ACK


def _tail(err: BaseException) -> str:
    """The part of a "<file>: <problem>" message that fits a 21-column screen (the whole
    message goes to the log)."""
    return str(err).rsplit(": ", 1)[-1]
