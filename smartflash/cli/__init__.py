"""The `smartflash` command line: one module per subcommand, each exposing `register()`.

Every module in this package defines `register(subparsers)` which adds its subcommand (named
like the module, `_` spelt `-`) and sets `func` (called with the parsed namespace, returning
the exit code). Modules are discovered, so adding a subcommand means adding one file here.
Only the chosen subcommand's module is imported: importing all of them (OpenCV, the renderer,
the appliance) costs about half a second, which a quick `smartflash solve --preview` notices.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from collections.abc import Sequence

from smartflash import __version__
from smartflash.core.logging import setup_logging


def command_modules() -> dict[str, str]:
    """Subcommand name -> module name, found without importing anything."""
    return {info.name.replace("_", "-"): info.name for info in pkgutil.iter_modules(__path__)}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser with every subcommand, or with just `only` (faster: one module imported)."""
    parser = argparse.ArgumentParser(
        prog="smartflash",
        description="Smart Flash: photometric-stereo capture appliance for a DSLR and an LED ring.")
    parser.add_argument("--version", action="version", version=f"smartflash {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command, module_name in sorted(command_modules().items()):
        if only is None or command == only:
            importlib.import_module(f"{__name__}.{module_name}").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # Before numpy loads: our own threads are the parallelism (solve.py), and OpenBLAS would
    # otherwise start a thread per core that spins ~0.1 s after loading and after every
    # threaded product, against them. A value set by the caller is kept.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    argv = list(sys.argv[1:] if argv is None else argv)
    first = next((arg for arg in argv if not arg.startswith("-")), None)
    parser = build_parser(first if first in command_modules() else None)
    args = parser.parse_args(argv)
    setup_logging(verbose=args.verbose)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
