"""The Dask cluster a batch runs on: a LocalCluster by default, or an existing scheduler.

Local workers are processes with one thread each: a solve holds the GIL in stretches and runs
its own two threads (stack.py, solve.py), so tasks in threads of one process would contend;
BLAS is kept to one thread (the solve's threads are its parallelism, api.py). The memory
limit per worker is set with headroom over the solver's measured peak (WORKER_MEMORY): Dask
pauses a worker at 80 % of its limit and restarts it at 95 % (distributed's
worker.memory.pause / terminate), so the peak must stay under 80 %. Nothing is spilled to
disk: a task keeps no data in the worker, its result is a small report row.

A worker that dies (killed, out of memory, crashed) is replaced by its nanny, and the
scheduler retries the tasks it was running on another worker: at most DEAD_WORKER_RETRIES
times (distributed.scheduler.allowed-failures), then the task fails with KilledWorker and the
batch reports the session. Against an existing scheduler (`--scheduler`) that cluster's own
settings apply.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from smartflash.batch.errors import BatchError

# A worker process solving 18 MP sessions (8 JPEGs) peaked at 651-778 MB RSS with ls and
# 646 MB with robust, Dask and the imports included; it holds 100 MB before any solve
# (bench/bench_batch.py). The solver's own ceiling is 1.0 GB: with the worker's 100 MB that
# is 1.1 GB, 51 % of 2 GiB, clear of the 80 % pause; the largest measured peak is 36 %.
WORKER_MEMORY = "2GiB"
DEAD_WORKER_RETRIES = 2
LOST_WORKER_TIMEOUT = "10 minutes"
ONE_THREAD = {"OMP_NUM_THREADS": 1, "MKL_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1,
              "MALLOC_TRIM_THRESHOLD_": 65536}


def default_workers(memory_limit_bytes: int) -> int:
    """One worker per core, fewer where the memory would not hold each worker's limit."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError):
        return max(1, cores or 1)
    return max(1, min(cores or 1, memory // memory_limit_bytes))


@contextlib.contextmanager
def open_client(workers: int | None = None, scheduler: str | None = None,
                memory_limit: str = WORKER_MEMORY) -> Iterator[object]:
    """A distributed.Client: connected to `scheduler` (an address such as tcp://host:8786,
    or the JSON file `dask scheduler --scheduler-file` writes), else to a new LocalCluster of
    `workers` (default_workers) one-thread processes."""
    import dask
    from dask.utils import parse_bytes
    from distributed import Client, LocalCluster

    if scheduler is not None:
        where = ({"scheduler_file": scheduler} if Path(scheduler).is_file()
                 else {"address": scheduler})
        try:
            client = Client(**where)
        except (OSError, ValueError) as err:  # unreachable, refused, not a scheduler file
            raise BatchError(f"{scheduler}: cannot connect to a Dask scheduler ({err})") \
                from None
        with client:
            yield client
        return
    settings = {"distributed.scheduler.allowed-failures": DEAD_WORKER_RETRIES,
                # A nanny restarts its dead worker; the cluster hard-closes a worker not back
                # within this time, and a timer of an earlier death can fire during a later
                # restart (seen at 15 s, dask's default, on a loaded machine): the pool would
                # shrink for good.
                "distributed.deploy.lost-worker-timeout": LOST_WORKER_TIMEOUT,
                "distributed.worker.memory.target": False,
                "distributed.worker.memory.spill": False,
                "distributed.nanny.pre-spawn-environ": ONE_THREAD}
    with dask.config.set(settings):
        count = workers or default_workers(parse_bytes(memory_limit))
        with LocalCluster(n_workers=count, threads_per_worker=1, processes=True,
                          memory_limit=memory_limit, dashboard_address="127.0.0.1:0") as cluster, \
                Client(cluster) as client:
            yield client
