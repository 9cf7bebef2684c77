"""Benchmark of `smartflash batch` on a LocalCluster: throughput with 1 and 2 workers.

Renders one session of 8 JPEGs (bench_solve's textured relief under 8 distant lights, its own
forward model) per size and copies it into N session folders, then for each worker count
starts a cluster (cluster.open_client, as the command does), lets each worker import the
engine once, and times run_batch over the sessions into a fresh output tree. Prints per run:
wall time, sessions per minute, the sum of the tasks' own wall and CPU times on their
workers (CPU / wall: the cores one solve keeps busy), a worker's RSS before any solve and the
largest worker peak RSS; then the scaling efficiency (throughput with 2 workers / twice that
with 1), Dask's overhead per task (batch wall time minus the tasks' own time, per task, on 1
worker; and the round trip of an empty task) and the memory limit's headroom. Usage:
    python bench/bench_batch.py [--small 8] [--large 3] [--method ls] [--keep DIR]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

from bench_solve import render

from smartflash.batch.cluster import WORKER_MEMORY, open_client
from smartflash.batch.run import run_batch

SIZES = {"1296x864": (1296, 864), "18 MP": (5184, 3456)}


def sessions(root: Path, size: tuple[int, int], count: int) -> Path:
    """`count` copies of one rendered session under root/<w>x<h>/s-K."""
    tree = root / f"{size[0]}x{size[1]}"
    first = tree / "s-0"
    if not (first / "7.JPG").exists():
        first.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        render(first, *size)
        print(f"rendered 8 x {size[0]}x{size[1]} JPEGs in {time.perf_counter() - t:.1f} s")
    for k in range(1, count):
        if not (tree / f"s-{k}").exists():
            shutil.copytree(first, tree / f"s-{k}")
    return tree


def warm(client) -> float:
    """Each worker imports the engine once (a cluster that stays up pays this once); returns
    the largest worker RSS then, in MB (what a worker costs before any solve)."""
    def imported() -> float:
        import resource

        import smartflash.pipeline.photometry.api  # noqa: F401
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    return max(client.run(imported).values())


def empty_round_trip(client, count: int = 200) -> float:
    """Seconds per task for `count` tasks that do nothing, submitted together."""
    t = time.perf_counter()
    client.gather(client.map(lambda x: x, range(count), pure=False))
    return (time.perf_counter() - t) / count


def run(tree: Path, workers: int, out: Path, method: str) -> dict:
    with open_client(workers=workers) as client:
        client.wait_for_workers(workers)
        base = warm(client)
        empty = empty_round_trip(client)
        t = time.perf_counter()
        outcome = run_batch([tree], {"method": method}, out=out, client=client)
        wall = time.perf_counter() - t
    failed = outcome.failed
    if failed:
        raise SystemExit(f"failed: {failed[0]['session']}: {failed[0]['error']}")
    rows = outcome.rows
    return {"wall": wall, "rate": len(rows) / wall * 60.0, "n": len(rows),
            "task_s": sum(r["seconds"] for r in rows), "empty_s": empty, "base_mb": base,
            "cpu_s": sum(r["cpu_seconds"] for r in rows),
            "peak_mb": max(r["worker_peak_mb"] for r in rows)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", type=int, default=8, help="sessions at 1296x864")
    parser.add_argument("--large", type=int, default=3, help="sessions at 18 MP (0: skip)")
    parser.add_argument("--method", default="ls", choices=("ls", "robust"))
    parser.add_argument("--keep", type=Path, help="render into (and keep) this folder")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench-batch-"))
    counts = {"1296x864": args.small, "18 MP": args.large}
    print(f"method {args.method}, worker memory limit {WORKER_MEMORY}; the machine may be "
          "shared: figures are noisy")
    for name, size in SIZES.items():
        if not counts[name]:
            continue
        tree = sessions(root, size, counts[name])
        runs = {}
        for workers in (1, 2):
            out = root / f"out-{tree.name}-{workers}"
            shutil.rmtree(out, ignore_errors=True)
            r = runs[workers] = run(tree, workers, out, args.method)
            print(f"{name:9s} {workers} worker{'s' if workers > 1 else ' '}: {r['n']} sessions "
                  f"in {r['wall']:6.1f} s = {r['rate']:6.1f} sessions/min; tasks' own time "
                  f"{r['task_s']:6.1f} s, CPU {r['cpu_s']:6.1f} s ({r['cpu_s'] / r['task_s']:.2f}"
                  f" cores per task); worker RSS {r['base_mb']:4.0f} MB before solving, peak "
                  f"{r['peak_mb']:5.0f} MB")
        one, two = runs[1], runs[2]
        print(f"{name:9s} scaling efficiency 2 workers: {two['rate'] / (2 * one['rate']):.2f}")
        print(f"{name:9s} Dask overhead per task (1 worker, wall - tasks' time): "
              f"{(one['wall'] - one['task_s']) / one['n'] * 1000:.0f} ms; empty task round "
              f"trip {one['empty_s'] * 1000:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
