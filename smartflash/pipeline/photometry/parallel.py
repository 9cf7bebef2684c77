"""Run independent jobs (row bands, images) on a few threads; the first failure wins.

numpy's large array operations and OpenCV's calls release the GIL, so two threads keep the
Pi's (and a desktop's) cores busy without the memory cost of processes.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor


def run_parallel(job: Callable[[int], None], count: int, workers: int) -> None:
    """Call `job(i)` for i in range(count) on `workers` threads; re-raise the first error
    (e.g. Cancelled) after cancelling the jobs not yet started."""
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        futures = [pool.submit(job, i) for i in range(count)]
        try:
            for future in futures:
                future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise
