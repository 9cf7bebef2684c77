"""The parts of `smartflash batch` that run without a cluster: finding sessions, one job (the
worker's task) with its up-to-date check, the progress line and the report."""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from batchdata import session_tree

from smartflash.batch.discover import find_sessions
from smartflash.batch.job import FAILED, SOLVED, UP_TO_DATE, Job, one_line, run_job
from smartflash.batch.progress import Progress, duration
from smartflash.batch.report import COLUMNS, report_paths, write_report


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> tuple[Path, dict[str, list[Path]]]:
    root = tmp_path_factory.mktemp("batch-parts") / "root"
    return root, session_tree(root)


def test_finds_sessions_and_skips_calibration_captures(tree):
    root, kinds = tree
    found = find_sessions([root])
    assert [f.path for f in found] == sorted(kinds["sound"] + kinds["corrupt"], key=str)
    assert {f.layout for f in found} == {"session", "plain"}
    assert [f.layout for f in found].count("plain") == 2
    for pose in kinds["calibration"]:
        assert pose not in [f.path for f in found]
    # a root that is itself a session, listed twice, gives it once
    one = kinds["sound"][0]
    assert [f.path for f in find_sessions([one, one])] == [one]


def test_results_mirror_the_tree_under_out(tree, tmp_path):
    root, kinds = tree
    found = {f.path: f for f in find_sessions([root])}
    session = found[kinds["sound"][0]]
    assert session.out_dir(None) == session.path / "results"
    assert session.out_dir(tmp_path) == \
        tmp_path / "root" / session.path.relative_to(root) / "results"
    # an output tree inside the root is not searched
    out = root / "out"
    shutil.copytree(kinds["sound"][3], out / "root" / "prototype" / "a")
    try:
        assert len(find_sessions([root], exclude=out)) == 6
        assert len(find_sessions([root])) == 7
    finally:
        shutil.rmtree(out)


def test_job_solves_reports_and_resumes(tree, tmp_path):
    _, kinds = tree
    session = kinds["sound"][0]
    job = Job(session, tmp_path / "out", {"method": "ls"}, resume=True)
    first = run_job(job)
    assert first["status"] == SOLVED, first["error"]
    assert first["width"] == 324 and first["height"] == 216 and first["method"] == "ls"
    assert 0.9 < first["coverage"] <= 1.0
    assert 0.0 < first["residual"] < 0.2
    normal = np.load(job.out_dir / "normal.npy")
    result = json.loads((job.out_dir / "result.json").read_text())
    manifest = json.loads((session / "session.json").read_text())
    recorded = {r["file"]: r["sha256"] for r in manifest["images"]}
    assert {k: v for k, v in result["inputs"].items() if k in recorded} == recorded
    assert set(result["inputs"]) == {*recorded, "lights.txt"}
    assert result["options"]["auto_mask"] == "threshold" and result["calibration"] is None

    again = run_job(job)
    assert again["status"] == UP_TO_DATE
    assert again["coverage"] == first["coverage"] and again["residual"] == first["residual"]
    assert np.array_equal(np.load(job.out_dir / "normal.npy"), normal)

    # compact results (no .npy maps) are found up to date as well
    compact = Job(session, tmp_path / "compact", {"method": "ls", "full_maps": False}, True)
    assert run_job(compact)["status"] == SOLVED
    assert not (compact.out_dir / "normal.npy").exists()
    assert run_job(compact)["status"] == UP_TO_DATE
    # another option, or changed lights, is not up to date
    other = Job(session, job.out_dir, {"method": "ls", "auto_mask_mode": "none"}, resume=True)
    assert run_job(other)["status"] == SOLVED
    assert run_job(other)["status"] == UP_TO_DATE
    lights = session / "lights.txt"
    saved = lights.read_bytes()
    try:
        lights.write_bytes(saved.replace(b"0", b"1", 1))
        assert run_job(other)["status"] == SOLVED
    finally:
        lights.write_bytes(saved)


def test_job_reports_a_corrupt_session_in_one_line(tree, tmp_path):
    _, kinds = tree
    session = kinds["corrupt"][0]
    row = run_job(Job(session, tmp_path / "out", {"method": "ls"}))
    assert row["status"] == FAILED
    assert row["error"] == (f"{session / '3.jpg'}: sha256 does not match "
                            "session.json (damaged or changed since the capture)")
    assert row["coverage"] is None and not (tmp_path / "out" / "result.json").exists()


def test_one_line_errors():
    assert one_line(FileNotFoundError(2, "No such file or directory", "/x/0.jpg")) == \
        "/x/0.jpg: No such file or directory"
    assert one_line(RuntimeError("two\nlines")) == "RuntimeError: two lines"
    assert one_line(MemoryError()) == "out of memory"


def test_progress_line_counts_throughput_and_eta():
    now = [100.0]
    stream = io.StringIO()
    progress = Progress(10, stream, clock=lambda: now[0])
    now[0] = 160.0
    for status in (SOLVED, SOLVED, FAILED, UP_TO_DATE):
        progress.update({"status": status})
    line = progress.line()
    assert line.startswith("[#########...............] 4/10: done 3 (1 up to date), failed 1, "
                           "remaining 6")
    # 3 computed in 60 s: 3/min, 6 left -> 2 minutes
    assert "| 3.0 sessions/min | ETA 2m00s | 1m00s elapsed" in line
    assert stream.getvalue().count("\n") == 1  # not a terminal: at most a line per 10 s
    for _ in range(6):
        progress.update({"status": SOLVED})
    assert stream.getvalue().splitlines()[-1].startswith("[" + "#" * 24 + "] 10/10")
    assert duration(3 * 3600 + 7 * 60) == "3h07m" and duration(5) == "5s"


def test_report_csv_and_json(tmp_path):
    rows = [{"session": "/a", "status": SOLVED, "seconds": 1.5, "method": "ls", "error": None,
             "residual": 0.0123456789, "coverage": 1.0, "width": 3, "height": 2,
             "out": "/a/results", "worker": "h:1", "worker_peak_mb": 100},
            {"session": "/b", "status": FAILED, "error": "/b/0.jpg: broken"}]
    csv_path, json_path = write_report(tmp_path / "r.csv", rows, {"sessions": 2})
    assert (csv_path, json_path) == report_paths(tmp_path / "r")
    table = list(csv.DictReader(csv_path.open()))
    assert tuple(table[0]) == COLUMNS
    assert table[0]["residual"] == "0.0123457" and table[1]["error"] == "/b/0.jpg: broken"
    assert table[1]["coverage"] == ""
    data = json.loads(json_path.read_text())
    assert data["summary"] == {"sessions": 2} and data["sessions"][1]["seconds"] is None


def test_report_is_rewritten_while_rows_come_in(tmp_path, monkeypatch):
    from smartflash.batch import run

    monkeypatch.setattr(run, "REPORT_EVERY_S", 0.0)
    collect = run.Collector(tmp_path / "r", {"sessions": 3}, None)
    collect({"session": "/a", "status": SOLVED})
    collect({"session": "/b", "status": FAILED, "error": "x"})
    data = json.loads((tmp_path / "r.json").read_text())  # as an interrupted batch leaves it
    assert data["summary"]["finished"] is False and data["summary"]["sessions_done"] == 2
    assert data["summary"]["failed"] == 1 and len(data["sessions"]) == 2
