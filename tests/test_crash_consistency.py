"""Crash consistency (issue 12): SIGKILL at random points during capture, solve and export,
then every session on the SD card and the stick is checked (tests/crash_worker.py says how).
Each session must be complete and verifying, or incomplete with valid checksums; no file under
a final name may be partial; every result.json must have whole maps beside it; every stick
file without `.part` must equal its original.

SIGKILL does not test power loss (the page cache survives a killed process): the fsync
ordering that power loss needs is checked in test_durability.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

KILLS = int(os.environ.get("SMARTFLASH_CRASH_KILLS", "210"))
SEEDS = (11, 23, 37)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_sigkill_at_random_points_loses_nothing_and_leaves_nothing_lying(tmp_path, seed):
    kills = -(-KILLS // len(SEEDS))
    worker = Path(__file__).with_name("crash_worker.py")
    run = subprocess.run([sys.executable, str(worker), str(tmp_path / "data"),
                          str(tmp_path / "stick"), str(kills), str(seed)],
                         capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, run.stderr[-3000:]
    reports = [json.loads(line) for line in run.stdout.splitlines()]
    assert len(reports) == kills
    assert all(r["killed"] for r in reports)
    lying = [(r["kill"], r["phase"], p) for r in reports for p in r["problems"]]
    assert lying == []
    last = reports[-1]
    # the kills landed in every phase and left work of every kind to check
    assert last["sessions"] >= 5 and last["complete"] >= 2 and last["incomplete"] >= 1
    assert last["solved"] >= 1 and last["exported"] >= 1
    # How many kills cut a copy is chance (exports of small files are brief):
    # test_a_kill_in_the_middle_of_a_copy cuts one on purpose.
    print(f"seed {seed}: {kills} kills, {last}, "
          f"{sum(bool(r['part_files']) for r in reports)} left a .part file")


def test_a_kill_in_the_middle_of_a_copy_leaves_only_a_part_file_and_the_next_export_ends_it(
        tmp_path):
    worker = Path(__file__).with_name("crash_worker.py")
    run = subprocess.run([sys.executable, str(worker), str(tmp_path / "data"),
                          str(tmp_path / "stick"), "--mid-copy"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    killed, again = (json.loads(line) for line in run.stdout.splitlines())
    assert killed["stalled"] and killed["killed"]
    assert killed["problems"] == [] and killed["part_files"] >= 1   # the cut copy: .part only
    assert killed["complete"] >= 1 and killed["exported"] == 0
    assert again["exit"] == 0 and again["problems"] == []
    assert again["part_files"] == 0 and again["exported"] >= 1
