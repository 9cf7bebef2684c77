"""Run independent jobs (row bands, images) on a few threads; the first failure wins.

numpy's large array operations and OpenCV's calls release the GIL, so threads keep the Pi's
(and a desktop's) cores busy without the memory cost of processes.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

MAX_WORKERS = 4  # each decoding thread holds a decoded 18 MP frame (about 60 MB)


def cpu_workers() -> int:
    """Threads for the decode, solve and encode pools: the CPUs this process may run on (a
    Pi 4 or 5 has 4), at most MAX_WORKERS, and at most OMP_NUM_THREADS where it is set (the
    usual cap on a process's compute threads: the batch's one-per-core worker processes set
    it to 1)."""
    try:
        count = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        count = os.cpu_count() or 1
    cap = os.environ.get("OMP_NUM_THREADS", "")
    if cap.isdigit() and int(cap) > 0:
        count = min(count, int(cap))
    return max(1, min(MAX_WORKERS, count))


def run_parallel(job: Callable[[int], None], count: int, workers: int | None = None) -> None:
    """Call `job(i)` for i in range(count) on `workers` threads (None: cpu_workers()); re-raise
    the first error (e.g. Cancelled) after cancelling the jobs not yet started."""
    with ThreadPoolExecutor(max_workers=max(1, workers or cpu_workers())) as pool:
        futures = [pool.submit(job, i) for i in range(count)]
        try:
            for future in futures:
                future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise
