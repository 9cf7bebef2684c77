"""A whole batch: check the options, find the sessions, run them on a cluster, write the
report. `smartflash batch` calls `run_batch`; so can a script or a notebook, with its own
Dask client."""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

from smartflash import __version__
from smartflash.batch.cluster import WORKER_MEMORY, open_client
from smartflash.batch.discover import find_sessions
from smartflash.batch.engine import run_jobs
from smartflash.batch.errors import BatchError
from smartflash.batch.job import FAILED, SOLVED, UP_TO_DATE, Job, engine_version, one_line
from smartflash.batch.progress import Progress, duration
from smartflash.batch.report import write_report

REPORT = "batch-report"
REPORT_EVERY_S = 60.0


@dataclass
class Outcome:
    """The rows of a finished batch, the report files and the wall time."""

    rows: list[dict[str, Any]]
    report: tuple[Path, Path]
    seconds: float
    collection: Path | None = None

    def count(self, status: str) -> int:
        return sum(row["status"] == status for row in self.rows)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [row for row in self.rows if row["status"] == FAILED]

    def summary_line(self) -> str:
        line = (f"{len(self.rows)} sessions in {duration(self.seconds)}: "
                f"{self.count(SOLVED)} solved, {self.count(UP_TO_DATE)} up to date, "
                f"{self.count(FAILED)} failed; report {self.report[0]} and {self.report[1]}")
        return line + (f"; collection page {self.collection}" if self.collection else "")


def _check(roots: list[Path], solve: dict[str, Any], out: Path | None) -> dict[str, Any]:
    """Absolute paths (workers may run elsewhere) and the errors every session would hit."""
    for root in roots:
        if not root.is_dir():
            raise BatchError(f"{root}: not a folder")
    if len({root.resolve().name for root in roots}) < len(roots) and out is not None:
        raise BatchError("two ROOTs have the same name: their trees would mix under --out")
    solve = dict(solve)
    calibration = solve.get("calibration")
    if solve.get("method") == "near" and calibration is None:
        raise BatchError("--method near needs --calibration FILE")
    if calibration is not None:
        path = Path(calibration).resolve()
        if not path.is_file():
            raise BatchError(f"{calibration}: calibration file not found")
        solve["calibration"] = str(path)
    return solve


def check_workers(client: Any) -> None:
    """The workers can import the solver and run the same version of it as this process."""
    try:
        versions = client.run(engine_version)
    except Exception as err:  # whatever failed on a worker: tell how to fix it
        raise BatchError(f"the workers cannot run the solver ({one_line(err)}): install "
                         f"smartflash[batch] {__version__} on them") from None
    other = sorted(set(versions.values()) - {__version__})
    if other:
        raise BatchError(f"the workers run smartflash {', '.join(other)}, this is "
                         f"{__version__}: install the same version on them")


class Collector:
    """Keeps the rows as they come, draws the progress and rewrites the report every
    REPORT_EVERY_S seconds, so a batch of hours that is interrupted still leaves one."""

    def __init__(self, path: Path, summary: dict[str, Any], progress: Progress | None) -> None:
        self.path, self.summary, self.progress = path, summary, progress
        self.rows: list[dict[str, Any]] = []
        self.written = time.monotonic()
        self.t0 = time.perf_counter()

    def __call__(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        if self.progress is not None:
            self.progress.update(row)
        if time.monotonic() - self.written >= REPORT_EVERY_S:
            self.write(finished=False)

    def write(self, finished: bool) -> tuple[Path, Path]:
        self.written = time.monotonic()
        summary = {**self.summary, "finished": finished,
                   "seconds": round(time.perf_counter() - self.t0, 3),
                   "sessions_done": len(self.rows),
                   **{status: sum(r["status"] == status for r in self.rows)
                      for status in (SOLVED, UP_TO_DATE, FAILED)}}
        return write_report(self.path, self.rows, summary)


def run_batch(roots: list[Path], solve: dict[str, Any], out: Path | None = None,
              workers: int | None = None, scheduler: str | None = None,
              memory_limit: str = WORKER_MEMORY, resume: bool = False,
              report: Path | None = None, viewer: bool = False,
              stream: TextIO | None = None, client: Any = None) -> Outcome:
    """Solve every session under `roots` with `solve_folder(**solve)` on `client` (default:
    open_client(workers, scheduler, memory_limit)); progress on `stream`; the report at
    `report` (default OUT or the first root / batch-report), written again as rows come in
    and, if the batch is interrupted, with what was done; with `viewer`, a viewer page per
    session and the collection page beside the report (collection.py)."""
    roots = [Path(root).resolve() for root in roots]
    out = Path(out).resolve() if out is not None else None
    solve = _check(roots, solve, out)
    sessions = find_sessions(roots, exclude=out)
    if not sessions:
        raise BatchError(f"no sessions found under {', '.join(str(r) for r in roots)}")
    jobs = [Job(found.path, found.out_dir(out), solve, resume, viewer) for found in sessions]
    summary = {"started": datetime.now(UTC).isoformat(timespec="seconds"),
               "roots": [str(r) for r in roots], "out": str(out) if out else None,
               "resume": resume, "solve": solve, "scheduler": scheduler,
               "sessions": len(jobs)}
    collect = Collector(report or (out or roots[0]) / REPORT, summary,
                        Progress(len(jobs), stream) if stream is not None else None)
    finished = False
    try:
        with contextlib.ExitStack() as stack:
            if client is None:
                client = stack.enter_context(open_client(workers, scheduler, memory_limit))
            check_workers(client)
            summary["workers"] = len(client.scheduler_info()["workers"])
            rows = collect.rows = run_jobs(client, jobs, collect)  # the report in path order
        finished = True
    finally:
        if collect.rows or finished:
            paths = collect.write(finished)
    page = None
    if viewer:
        from smartflash.batch.collection import write_collection

        page = write_collection(collect.path.parent, rows)
    return Outcome(rows, paths, time.perf_counter() - collect.t0, page)
