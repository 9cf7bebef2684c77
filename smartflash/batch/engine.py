"""Run jobs on a Dask client: one task per session, rows collected as tasks finish.

A session's own failure comes back as a "failed" row (job.py). What the worker cannot report
is turned into a row here: a task whose workers died on every try (KilledWorker, after the
scheduler's bounded retries, cluster.py) and any error of Dask itself for that task. Either
way the batch goes on with the other sessions.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from smartflash.batch.job import Job, failed_row, one_line, run_job


def run_jobs(client: Any, jobs: list[Job], on_row: Callable[[dict[str, Any]], None]
             ) -> list[dict[str, Any]]:
    """Submit every job to `client`, call `on_row` with each row as its task finishes and
    return the rows in the jobs' order."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    futures = [client.submit(run_job, job, key=f"solve-{i}-{job.session.name}", pure=False)
               for i, job in enumerate(jobs)]
    index = {future.key: i for i, future in enumerate(futures)}
    rows: list[dict[str, Any] | None] = [None] * len(jobs)
    try:
        for future in as_completed(futures):
            job = jobs[index[future.key]]
            try:
                row = future.result()
            except KilledWorker:
                row = failed_row(job, "every worker that ran it died (out of memory or killed); "
                                      "gave up after the retries")
            except Exception as err:  # Dask's own error for this task: report it, go on
                row = failed_row(job, one_line(err))
            future.release()
            rows[index[future.key]] = row
            on_row(row)
    finally:
        client.cancel([f for f in futures if not f.done()])
    return [row for row in rows if row is not None]
