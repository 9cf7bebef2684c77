"""The batch's progress line: sessions done, failed and remaining, throughput and ETA.

On a terminal the line is redrawn in place; into a file or a pipe (a cluster job's log) a
line is written at most every LOG_EVERY_S seconds and at the end. Throughput counts the
sessions that were solved or failed, not those found up to date (they cost no solve and
would make the ETA of the rest far too short).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TextIO

from smartflash.batch.job import FAILED, UP_TO_DATE

BAR = 24
LOG_EVERY_S = 10.0


def duration(seconds: float) -> str:
    """3h07m, 4m05s or 12s."""
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


class Progress:
    """Counts rows as they come (`update`) and draws the line on `stream`."""

    def __init__(self, total: int, stream: TextIO,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.total = total
        self.stream = stream
        self.clock = clock
        self.started = clock()
        self.done = self.failed = self.up_to_date = 0
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.logged = float("-inf")

    @property
    def finished(self) -> int:
        return self.done + self.failed

    def line(self) -> str:
        """The progress line as it stands now."""
        remaining = self.total - self.finished
        filled = BAR * self.finished // max(1, self.total)
        text = (f"[{'#' * filled}{'.' * (BAR - filled)}] {self.finished}/{self.total}: "
                f"done {self.done}")
        if self.up_to_date:
            text += f" ({self.up_to_date} up to date)"
        text += f", failed {self.failed}, remaining {remaining}"
        computed = self.finished - self.up_to_date
        elapsed = self.clock() - self.started
        if computed and elapsed > 0:
            rate = computed / elapsed * 60.0
            text += f" | {rate:.1f} sessions/min"
            if remaining:
                text += f" | ETA {duration(remaining / rate * 60.0)}"
        return text + f" | {duration(elapsed)} elapsed"

    def update(self, row: dict) -> None:
        """Count one finished session and redraw (or log) the line."""
        if row["status"] == FAILED:
            self.failed += 1
        else:
            self.done += 1
            self.up_to_date += row["status"] == UP_TO_DATE
        self.draw(final=self.finished == self.total)

    def draw(self, final: bool = False) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K" + ("\n" if final else ""))
        elif final or self.clock() - self.logged >= LOG_EVERY_S:
            self.stream.write(self.line() + "\n")
            self.logged = self.clock()
        self.stream.flush()
