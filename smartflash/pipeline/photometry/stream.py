"""Rows solved so far, for writers that stream the maps into their files while the solver is
still working on later rows.

The solver marks bands done in whatever order its threads finish them; `RowWatermark` keeps
the contiguous prefix of solved rows and wakes the writers waiting for it. Solving is mostly
numpy kernels and writing mostly system calls (copying into the page cache, fsync), so the two
overlap instead of the writes waiting for the whole solve. `abort()` makes every waiting
writer raise StreamAborted, so atomic_write_with removes its temp file and no partial result
is left behind. The last rows are handed out only after `seal()`: the caller's final check
(e.g. for a cancel request) comes before any file is renamed into place.
"""

from __future__ import annotations

import heapq
import threading


class StreamAborted(RuntimeError):
    """The rows a writer waits for will never come (the solve failed or was cancelled)."""


class RowWatermark:
    """Contiguous prefix of solved rows of an image of `height` rows in bands of `band_rows`."""

    def __init__(self, band_rows: int, height: int) -> None:
        self.band_rows = max(1, band_rows)
        self.height = height
        self._bands = -(-height // self.band_rows)
        self._done: set[int] = set()
        self._next = 0
        self._aborted = False
        self._sealed = False
        self._cond = threading.Condition()
        self._targets: list[int] = []  # rows each waiting writer waits for (a heap)

    @property
    def rows(self) -> int:
        """Rows 0:rows are solved."""
        return min(self.height, self._next * self.band_rows)

    def done(self, index: int) -> None:
        """Band `index` is solved."""
        with self._cond:
            self._done.add(index)
            advanced = False
            while self._next in self._done:
                self._done.discard(self._next)
                self._next += 1
                advanced = True
            # Wake the writers only once the first of them can go on: with a dozen writer
            # threads and hundreds of bands, waking all on every band cost more than it did.
            if advanced and self._targets and self.rows >= self._targets[0]:
                self._cond.notify_all()

    def seal(self) -> None:
        """Every band is done and the result stands: release the final rows."""
        with self._cond:
            self._sealed = True
            self._cond.notify_all()

    def abort(self) -> None:
        with self._cond:
            self._aborted = True
            self._cond.notify_all()

    def wait(self, rows: int) -> None:
        """Block until rows 0:rows are solved (the last rows: and sealed); StreamAborted if
        they never will be."""
        rows = min(rows, self.height)
        with self._cond:
            while self.rows < rows or (rows == self.height and not self._sealed):
                if self._aborted:
                    raise StreamAborted("solve stopped before these rows were solved")
                heapq.heappush(self._targets, rows)
                try:
                    self._cond.wait()
                finally:
                    self._targets.remove(rows)
                    heapq.heapify(self._targets)
