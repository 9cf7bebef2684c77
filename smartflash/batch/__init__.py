"""Batch re-processing of many sessions on Dask (`smartflash batch`, `pip install
smartflash[batch]`).

    discover   finds the sessions under the roots (appliance folders, prototype layout) and
               skips calibration captures
    job        one session as one task, run on a worker: up-to-date check, `solve_folder`
               (the code `smartflash solve` runs), a report row; never raises for a bad session
    cluster    the Dask cluster: a LocalCluster of one-thread worker processes, or an address
    engine     submits the jobs, records failures, bounds the retries of dead workers
    progress   the progress line (done, failed, remaining, throughput, ETA)
    report     the CSV and JSON report, one row per session

Only `cluster` and `engine` import dask: the rest runs (and is tested) without it.
"""
