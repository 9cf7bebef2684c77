"""What the error page says: a short message and what to do, chosen by the error's type.

Every explained failure is a SmartFlashError carrying its own page text and fix line
(core/errors.py); a wrapper such as CaptureError shows the camera, LED or storage error it was
raised from, since that is what the person can act on.
"""

from __future__ import annotations

import errno
import re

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
            if candidate.oled is not None:
                return candidate.oled, candidate.fix
            return candidate.prefix + problem(str(candidate)), candidate.fix
    return f"{type(err).__name__}: {problem(str(err))}", ACK


PATHLIKE = re.compile(r"[/\\]|\.[A-Za-z0-9]{2,4}$")


def problem(message: str) -> str:
    """The problem of a "<file>: <problem>[: what to do]" message, all of it (the page wraps
    and pages it), with the pose or view its file names ("pose 3: ..."): the file's path
    itself is for the log, not for a 128-pixel screen."""
    parts = message.split(": ")
    where = ""
    while len(parts) > 1 and PATHLIKE.search(parts[0]):
        found = re.search(r"(pose|view)-(\d+)", parts[0])
        if found:
            where = f"{found.group(1)} {int(found.group(2)) + 1}: "
        parts.pop(0)
    return where + ": ".join(parts)


# What a job's progress message means to a person holding the camera (the pipeline's own
# words, "decoded 7-0.jpg", "near solve rows 0-108", "near pass 17: distance 301.2 mm", name
# its internals; the log keeps them). First matching pattern wins; None drops the message.
PLAIN_PROGRESS: tuple[tuple[str, str | None], ...] = (
    (r"^decoded ", "reading the photos"),
    (r"^(loading|reading|read) ", "reading the photos"),
    (r"^near pass \d+", "finding the distance"),
    (r"^near solve rows", "computing the shape"),
    (r"rows \d+-\d+$", "computing the shape"),
    (r"^writing maps|^wrote maps", "saving the result"),
    (r"^writing the viewer", "making the viewer"),
    (r"^pose (\d+)/(\d+): finding spots", r"pose \1/\2: LED spots"),
    (r"^one pose: directions only", "one pose: no distances"),
    (r"^intersecting reflected rays", "placing the LEDs"),
    (r"^joint refinement", "refining the LEDs"),
    (r"^measuring LED beams", "measuring LED beams"),
    (r"^camera response", "measuring JPEG curve"),
    (r"^finding the board", "finding the board"),
    (r"^rms ([\d.]+) px", r"lens fit error \1 px"),
    (r"^done$", "done"),
)
BUSY: dict[str, str] = {
    "starting": "Busy: starting up", "capturing": "Busy: taking photos",
    "intrinsics_capture": "Busy: taking the view", "intrinsics_solving": "Busy: lens fit",
    "calibrating": "Busy: taking the pose", "gain_capture": "Busy: taking the card",
    "exporting": "Busy: copying to USB", "idle": "Not now",
}


def plain_progress(message: str) -> str:
    """`message` (a job's progress text) in the words the OLED shows."""
    for pattern, replacement in PLAIN_PROGRESS:
        match = re.search(pattern, message)
        if match:
            return match.expand(replacement) if replacement else ""
    return message


def busy_hint(state: str) -> str:
    """What a press the state `state` refuses shows (where the state has no hint)."""
    return BUSY.get(state, "Busy: " + state.replace("_", " "))
