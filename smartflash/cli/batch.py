"""`smartflash batch ROOT...`: solve every session under some folders on a Dask cluster."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from smartflash.cli.solve import METHOD_HELP, add_method_options, method_kwargs

PROG = "smartflash batch"
EPILOG = """Finds every session under the ROOTs (appliance session folders and the prototype
layout; calibration pose folders are skipped) and solves each as one task with the code of
`smartflash solve`, on a local cluster of --workers processes (one thread each; default one
per core, as far as memory holds WORKER_MEMORY each) or on the Dask cluster at --scheduler.
Results go to each session's results/ or to OUT/<root name>/<path below the root>/results/;
result.json records the inputs' sha256, the method, the options, the calibration's sha256 and
its response curve's (for every method: the curve linearises 8-bit frames; without one, sRGB).
--resume leaves alone the sessions whose result records exactly what this run would use and
solves the rest (new, changed, failed before). A failed session is reported with its error
and the batch goes on; the exit status is 1 when any session failed.
Report: FILE.csv and FILE.json, a row per session (default batch-report in OUT, else in the
first ROOT). The worker memory limit has headroom over the solver's peak: see the README.

""" + METHOD_HELP


def register(subparsers: argparse._SubParsersAction) -> None:
    from smartflash.batch.cluster import WORKER_MEMORY

    parser = subparsers.add_parser(
        "batch", help="re-process every session under some folders on a Dask cluster",
        description="Batch photometric stereo on Dask (pip install 'smartflash[batch]').",
        epilog=EPILOG.replace("WORKER_MEMORY", WORKER_MEMORY),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("roots", nargs="+", metavar="ROOT", help="folder to search for sessions")
    add_method_options(parser)
    parser.add_argument("--out", metavar="TREE", type=Path,
                        help="results into a mirrored tree under TREE (default: each session's "
                             "results/)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="local worker processes (default: one per core)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="use the Dask cluster at ADDRESS (tcp://host:8786, or the file "
                            "of dask scheduler --scheduler-file)")
    parser.add_argument("--memory-limit", default=WORKER_MEMORY, metavar="SIZE",
                        help=f"memory limit per local worker (default {WORKER_MEMORY})")
    parser.add_argument("--resume", action="store_true",
                        help="skip sessions whose result is up to date; retry failed ones")
    parser.add_argument("--report", metavar="FILE", type=Path,
                        help="report path without suffix (writes FILE.csv and FILE.json)")
    parser.add_argument("--viewer", action="store_true",
                        help="a viewer page per session (as solve --viewer) and "
                             "collection.html over them beside the report")
    parser.set_defaults(func=run)


def memory_limit_problem(text: str) -> str | None:
    """What is wrong with a --memory-limit (Dask's sizes: "4GiB", "3.5 GB", "auto"), or None;
    Dask's own parse raises a traceback-bound ValueError on "lots" (issue 27)."""
    from dask.utils import parse_bytes

    try:
        size = parse_bytes(text)
    except (ValueError, TypeError):
        return f"--memory-limit {text!r} is not a size; write it like 4GiB or 3.5GB"
    if size < 64 << 20:
        return f"--memory-limit {text!r} is less than the 64 MiB a worker needs"
    return None


def _fail(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 1


def _check_outputs(args: argparse.Namespace, error: type[Exception]) -> None:
    """The output rule (core/outpath.py) before any session is solved: --out a folder, the
    report's two files neither folders nor special files."""
    from smartflash.batch.report import report_paths
    from smartflash.core.outpath import check_output_file, check_output_folder

    if args.out is not None:
        check_output_folder(args.out, error)
    if args.report is not None:
        for path in report_paths(args.report):
            check_output_file(path, error)


def run(args: argparse.Namespace) -> int:
    try:
        import distributed  # noqa: F401 - only to tell a missing extra apart
    except ImportError:
        return _fail("needs dask.distributed: pip install 'smartflash[batch]'")
    from smartflash.batch.errors import BatchError
    from smartflash.batch.run import run_batch

    # Dask's scheduler and nannies log every connection at INFO: keep their warnings (a
    # worker that died, memory pressure) unless -v.
    logging.getLogger("distributed").setLevel(logging.INFO if args.verbose else logging.WARNING)
    if args.workers is not None and args.workers < 1:
        return _fail("--workers must be at least 1")
    if (problem := memory_limit_problem(args.memory_limit)) is not None:
        print(f"{PROG}: error: {problem}", file=sys.stderr)
        return 2
    solve = method_kwargs(args)
    try:
        _check_outputs(args, BatchError)
        outcome = run_batch([Path(r) for r in args.roots], solve, out=args.out,
                            workers=args.workers, scheduler=args.scheduler,
                            memory_limit=args.memory_limit, resume=args.resume,
                            report=args.report, viewer=args.viewer, stream=sys.stderr)
    except BatchError as err:
        return _fail(str(err))
    for row in outcome.rows:
        if row["error"]:
            what = "failed" if row in outcome.failed else "warning"
            print(f"{PROG}: {what}: {row['session']}: {row['error']}", file=sys.stderr)
    print(outcome.summary_line(), file=sys.stderr)
    return 1 if outcome.failed else 0
