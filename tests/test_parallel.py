"""The decode, solve and encode pools size themselves to the CPUs the process may use."""

from __future__ import annotations

import time

import pytest

from smartflash.pipeline.photometry import parallel


@pytest.mark.parametrize("cpus, omp, expected", [(2, None, 2), (8, None, 4), (1, None, 1),
                                                 (8, "1", 1), (8, "3", 3), (2, "16", 2),
                                                 (8, "", 4), (8, "many", 4)])
def test_workers_follow_the_cpus_and_the_thread_cap(monkeypatch, cpus, omp, expected):
    monkeypatch.setattr(parallel.os, "sched_getaffinity", lambda pid: set(range(cpus)),
                        raising=False)
    if omp is None:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("OMP_NUM_THREADS", omp)
    assert parallel.cpu_workers() == expected


def test_the_first_failure_is_raised_and_the_jobs_not_started_are_cancelled():
    started = []

    def job(index):
        started.append(index)
        time.sleep(0.002)
        if index == 0:
            raise KeyError("image 0")

    with pytest.raises(KeyError, match="image 0"):
        parallel.run_parallel(job, 200, workers=1)
    assert started[0] == 0 and len(started) < 50
