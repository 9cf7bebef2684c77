"""One session as one task: what a batch worker runs.

`run_job` solves the session with `solve_folder`, the code `smartflash solve` runs, with the
same keyword arguments, into the job's output folder (written atomically, as by solve). With
`resume`, a session whose result.json records the same inputs (sha256), method, options and
calibration hash (provenance.py) is left as it is. It never raises for a bad session: the row
it returns says "failed" with the one-line error, and the batch goes on.
"""

from __future__ import annotations

import os
import resource
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from smartflash.pipeline.photometry.result_doc import try_read_result

if TYPE_CHECKING:
    from smartflash.pipeline.viewer.reduced import Reduced

SOLVED = "solved"
UP_TO_DATE = "up-to-date"
FAILED = "failed"
RESULT = "result.json"


@dataclass(frozen=True)
class Job:
    """A session folder, where its results go, `solve_folder`'s keyword arguments, whether
    an up-to-date result is left alone and whether the session gets its viewer page."""

    session: Path
    out_dir: Path
    solve: dict[str, Any] = field(default_factory=dict)
    resume: bool = False
    viewer: bool = False


def engine_version() -> str:
    """The smartflash version a worker runs (checked before a batch starts)."""
    from smartflash import __version__

    return __version__


def one_line(err: BaseException) -> str:
    """The error as one line: our errors already name the file; OSErrors get their file."""
    from smartflash.core.errors import SmartFlashError

    if isinstance(err, SmartFlashError):
        text = str(err)
    elif isinstance(err, OSError):
        text = f"{err.filename or 'file'}: {err.strerror or err}"
    elif isinstance(err, MemoryError):
        text = "out of memory"
    else:
        text = f"{type(err).__name__}: {err}"
    return " ".join(text.split())


def _read_result(out_dir: Path) -> dict[str, Any] | None:
    """The result.json a solve left, bounded and checked (None: solve it again)."""
    return try_read_result(out_dir / RESULT)


def _now() -> tuple[float, float]:
    """Wall and process CPU time (every thread of the worker: the solve runs its own)."""
    return time.perf_counter(), time.process_time()


def _row(job: Job, status: str, started: tuple[float, float],
         meta: dict[str, Any] | None = None,
         error: str | None = None) -> dict[str, Any]:
    from smartflash.pipeline.photometry.quality import quality_figures

    meta = meta or {}
    figures = quality_figures(job.out_dir, meta) if meta else {"coverage": None,
                                                               "residual": None}
    return {"session": str(job.session), "status": status,
            "seconds": round(time.perf_counter() - started[0], 3),
            "cpu_seconds": round(time.process_time() - started[1], 3),
            "method": meta.get("method", job.solve.get("method", "ls")), "error": error,
            "residual": figures["residual"], "coverage": figures["coverage"],
            "width": meta.get("width"), "height": meta.get("height"),
            "out": str(job.out_dir), "worker": f"{socket.gethostname()}:{os.getpid()}",
            "worker_peak_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)}


def failed_row(job: Job, error: str) -> dict[str, Any]:
    """The row of a session whose task could not report (its workers died): no figures."""
    return {**_row(job, FAILED, _now(), error=error), "seconds": None, "cpu_seconds": None,
            "worker": None, "worker_peak_mb": None}


def up_to_date(job: Job) -> dict[str, Any] | None:
    """The result.json of a finished result that records what a solve would now use, else
    None (computes the inputs' sha256, checking them against session.json)."""
    from smartflash.pipeline.photometry.api import expected_provenance
    from smartflash.pipeline.photometry.provenance import same_provenance

    result = _read_result(job.out_dir)
    if result is None or not (job.out_dir / "normal.png").is_file():  # full or compact maps
        return None
    return result if same_provenance(result, expected_provenance(job.session, **job.solve)) \
        else None


def write_viewer_page(job: Job, fresh: bool, reduced: Reduced | None = None) -> str | None:
    """The session's viewer page (pipeline/viewer/page.py, as `smartflash solve --viewer`
    writes it) when the job asks for one: after a solve, or where the page is missing or
    older than the result; from `reduced`, the maps a solve just reduced, where given.
    Returns the one-line error of a page that could not be written (the result itself
    stands)."""
    from smartflash.pipeline.viewer.page import DATA_FILE, VIEWER_DIR, write_viewer

    if not job.viewer:
        return None
    data = job.out_dir / VIEWER_DIR / DATA_FILE
    if not fresh and data.is_file() and \
            data.stat().st_mtime_ns >= (job.out_dir / RESULT).stat().st_mtime_ns:
        return None
    try:
        write_viewer(job.out_dir, job.session, reduced=reduced)
    except Exception as err:  # the page is an extra: report it, keep the result
        return f"viewer: {one_line(err)}"
    return None


def run_job(job: Job) -> dict[str, Any]:
    """Solve one session (or find it up to date with `resume`), and write its viewer page if
    asked; a report row, never raises for a bad session."""
    from smartflash.pipeline.photometry.api import solve_folder
    from smartflash.pipeline.viewer.page import DEFAULT_LONG_SIDE

    started = _now()
    try:
        if job.resume:
            current = up_to_date(job)
            if current is not None:
                return _row(job, UP_TO_DATE, started, current, write_viewer_page(job, False))
        result = solve_folder(job.session, job.out_dir, **job.solve,
                              viewer_side=DEFAULT_LONG_SIDE if job.viewer else None)
        return _row(job, SOLVED, started, result.meta,
                    write_viewer_page(job, True, result.viewer))
    except Exception as err:  # any failure of one session is its row's error, not the batch's
        return _row(job, FAILED, started, error=one_line(err))
