"""`smartflash batch` on a real Dask LocalCluster of 2 worker processes (cluster.py): a corrupt
session reported while the others solve, a worker killed mid-batch, --resume computing
nothing, the results equal to a plain `smartflash solve`, bounded retries of a task whose
workers keep dying, and the command line end to end."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import dask
import numpy as np
import pytest
from batchdata import session_tree

from smartflash.batch.cluster import DEAD_WORKER_RETRIES, open_client
from smartflash.batch.job import FAILED, SOLVED, UP_TO_DATE
from smartflash.batch.run import run_batch
from smartflash.cli import main
from smartflash.pipeline.photometry.staging import PREVIOUS, STAGING

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> tuple[Path, dict[str, list[Path]]]:
    root = tmp_path_factory.mktemp("batch-cluster") / "root"
    return root, session_tree(root)


@pytest.fixture(scope="module")
def client():
    with open_client(workers=2) as client:
        client.wait_for_workers(2)
        yield client


def worker_pids(client) -> dict[str, int]:
    return client.run(os.getpid)


class Killer(threading.Thread):
    """SIGKILLs the worker processing a matching task as soon as there is one, `times` times
    (a worker that dies mid-task: OOM killer, a crash)."""

    def __init__(self, client, times: int = 1, key_part: str = "") -> None:
        super().__init__(daemon=True)
        self.client, self.times, self.key_part = client, times, key_part
        self.killed: list[tuple[int, list[str]]] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while len(self.killed) < self.times and not self.stop.is_set():
            busy = {addr: [str(k) for k in keys if self.key_part in str(k)]
                    for addr, keys in self.client.processing().items()}
            addr = next((a for a, keys in busy.items() if keys), None)
            if addr is None:
                time.sleep(0.005)
                continue
            pids = worker_pids(self.client)
            if addr in pids:
                os.kill(pids[addr], signal.SIGKILL)
                self.killed.append((pids[addr], busy[addr]))
                while addr in self.client.scheduler_info()["workers"]:
                    time.sleep(0.01)  # until the scheduler has seen it go


def test_worker_killed_mid_batch_still_completes(tree, client):
    root, kinds = tree
    before = set(worker_pids(client).values())
    killer = Killer(client)
    killer.start()
    outcome = run_batch([root], {"method": "ls"}, client=client)
    killer.stop.set()
    assert len(killer.killed) == 1, "no task was caught in flight"
    pid, keys = killer.killed[0]
    rows = {Path(r["session"]): r for r in outcome.rows}
    assert set(rows) == {*kinds["sound"], *kinds["corrupt"]}  # calibration folders skipped
    assert outcome.count(SOLVED) == 5 and outcome.count(FAILED) == 1
    bad = rows[kinds["corrupt"][0]]
    assert bad["status"] == FAILED and "3.jpg: sha256 does not match" in bad["error"]
    # the killed worker's tasks finished elsewhere; its nanny started a new one
    assert all(not r["worker"].endswith(f":{pid}") for r in outcome.rows)
    client.wait_for_workers(2, timeout=60)
    assert set(worker_pids(client).values()) - before
    for session in kinds["sound"]:
        result = json.loads((session / "results" / "result.json").read_text())
        assert result["method"] == "ls" and result["inputs"]
        results = session / "results"                    # nothing half written left
        assert not (results / STAGING).exists() and not (results / PREVIOUS).exists()
    report = json.loads(outcome.report[1].read_text())
    assert report["summary"]["solved"] == 5 and report["summary"]["failed"] == 1
    assert outcome.report[0] == root / "batch-report.csv"


def test_resume_right_after_recomputes_nothing(tree, client):
    root, kinds = tree
    stamps = {s: (s / "results" / "result.json").stat().st_mtime_ns for s in kinds["sound"]}
    outcome = run_batch([root], {"method": "ls"}, resume=True, client=client)
    assert outcome.count(SOLVED) == 0 and outcome.count(UP_TO_DATE) == 5
    assert stamps == {s: (s / "results" / "result.json").stat().st_mtime_ns
                      for s in kinds["sound"]}
    # the failed session was tried again (it ran on a worker) and fails again
    bad = next(r for r in outcome.rows if r["status"] == FAILED)
    assert bad["worker"] and "sha256 does not match" in bad["error"]


def test_results_equal_a_plain_solve(tree, tmp_path):
    _, kinds = tree
    for k, session in enumerate(kinds["sound"]):
        out = tmp_path / f"plain-{k}"
        assert main(["solve", str(session), "--out", str(out)]) == 0
        assert np.array_equal(np.load(out / "normal.npy"),
                              np.load(session / "results" / "normal.npy"))


def test_task_whose_workers_keep_dying_fails_after_bounded_retries(tree, client, tmp_path):
    _, kinds = tree
    doomed, fine = kinds["sound"][3], kinds["sound"][4]
    killer = Killer(client, times=DEAD_WORKER_RETRIES + 1, key_part=f"-{doomed.name}")
    killer.start()
    outcome = run_batch([doomed.parent], {"method": "ls"}, out=tmp_path / "out",
                        client=client)
    killer.stop.set()
    assert len(killer.killed) == DEAD_WORKER_RETRIES + 1
    rows = {Path(r["session"]).name: r for r in outcome.rows}
    assert rows[doomed.name]["status"] == FAILED
    assert "every worker that ran it died" in rows[doomed.name]["error"]
    assert rows[fine.name]["status"] == SOLVED  # the batch went on
    client.wait_for_workers(2, timeout=60)


def test_command_line(tree, tmp_path, capsys):
    root, kinds = tree
    plain = kinds["sound"][3].parent  # prototype/: a, b and the calib/pose-0 folder
    out = tmp_path / "out"
    args = ["batch", str(plain), "--workers", "1", "--out", str(out), "--report",
            str(tmp_path / "report"), "--viewer"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "2 sessions in" in err and "2 solved, 0 up to date, 0 failed" in err
    assert "[########################] 2/2: done 2, failed 0, remaining 0" in err
    assert f"collection page {tmp_path / 'collection.html'}" in err
    viewers = []
    for name in ("a", "b"):
        results = out / "prototype" / name / "results"
        assert (results / "normal.npy").is_file()
        viewers.append(results / "viewer" / "data.js")
    assert not (out / "prototype" / "calib").exists()
    assert (tmp_path / "report.csv").is_file() and (tmp_path / "report.json").is_file()
    # the collection page beside the report links each session's viewer and thumbnail
    page = (tmp_path / "collection.html").read_text()
    for name in ("a", "b"):
        link = f"out/prototype/{name}/results/viewer/"
        back = "../../../../../collection.html"  # the viewer's "all sessions" link
        assert f'href="{link}index.html?from=collection&amp;back={back}"' in page
        assert (tmp_path / link / back).resolve() == tmp_path / "collection.html"
        assert f'src="{link}thumb.jpg"' in page and (tmp_path / link / "thumb.jpg").is_file()
    assert page.count('class="session"') == 2 and "ls \u00b7 coverage" in page
    stamps = [v.stat().st_mtime_ns for v in viewers]
    assert main([*args, "--resume"]) == 0
    assert "0 solved, 2 up to date, 0 failed" in capsys.readouterr().err
    assert [v.stat().st_mtime_ns for v in viewers] == stamps  # computes nothing


def test_command_line_on_an_existing_cluster(tree, client, tmp_path, capsys):
    """--scheduler: by address, and by the file `dask scheduler --scheduler-file` writes."""
    _, kinds = tree
    plain = kinds["sound"][3].parent
    address = client.scheduler.address
    assert main(["batch", str(plain), "--scheduler", address, "--out", str(tmp_path / "a")]) == 0
    assert "2 solved, 0 up to date, 0 failed" in capsys.readouterr().err
    scheduler_file = tmp_path / "scheduler.json"  # what dask scheduler --scheduler-file writes
    scheduler_file.write_text(json.dumps({"type": "Scheduler", "address": address}))
    assert main(["batch", str(plain), "--scheduler", str(scheduler_file), "--out",
                 str(tmp_path / "a"), "--resume"]) == 0
    assert "0 solved, 2 up to date, 0 failed" in capsys.readouterr().err


def test_command_line_errors(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "missing")]) == 1
    assert capsys.readouterr().err.strip() == \
        f"smartflash batch: error: {tmp_path / 'missing'}: not a folder"
    assert main(["batch", str(tmp_path)]) == 1
    assert "no sessions found under" in capsys.readouterr().err
    assert main(["batch", str(tmp_path), "--method", "near"]) == 1
    assert capsys.readouterr().err.strip() == \
        "smartflash batch: error: --method near needs --calibration FILE"
    (tmp_path / "s" / "0.jpg").parent.mkdir()
    (tmp_path / "s" / "0.jpg").write_bytes(b"")
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        assert main(["batch", str(tmp_path), "--scheduler", "tcp://127.0.0.1:9"]) == 1
    assert capsys.readouterr().err.strip().startswith(
        "smartflash batch: error: tcp://127.0.0.1:9: cannot connect to a Dask scheduler (")
