"""The batch report: one row per session, as CSV (for a spreadsheet) and JSON (for tools).

Columns: session, status (solved, up-to-date, failed), seconds and cpu_seconds (the task's
wall and CPU time on its worker: CPU over wall is the cores one solve kept busy), method,
error (one line), residual and coverage (pipeline/photometry/quality.py), width, height, out
(the result folder), worker (host:pid) and worker_peak_mb (the worker process's peak RSS so
far). The JSON adds a summary: counts, wall time, options, cluster. Both files are written
atomically.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

from smartflash.core.atomic import atomic_write_bytes, atomic_write_json

COLUMNS = ("session", "status", "seconds", "cpu_seconds", "method", "error", "residual",
           "coverage", "width", "height", "out", "worker", "worker_peak_mb")


def report_paths(path: Path) -> tuple[Path, Path]:
    """FILE -> (FILE.csv, FILE.json); a .csv or .json suffix given is replaced."""
    stem = path.with_suffix("") if path.suffix.lower() in (".csv", ".json") else path
    return stem.with_name(stem.name + ".csv"), stem.with_name(stem.name + ".json")


def _cell(value: Any) -> str:
    if value is None:
        return ""
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def write_report(path: Path, rows: list[dict[str, Any]], summary: dict[str, Any]
                 ) -> tuple[Path, Path]:
    """Write the CSV and the JSON report next to each other; returns their paths."""
    csv_path, json_path = report_paths(path)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow([_cell(row.get(column)) for column in COLUMNS])
    atomic_write_bytes(csv_path, buffer.getvalue().encode("utf-8"))
    atomic_write_json(json_path, {"summary": summary,
                                  "sessions": [{c: row.get(c) for c in COLUMNS}
                                               for row in rows]})
    return csv_path, json_path
