"""The `smartflash` command line: one module per subcommand, each exposing `register()`.

Every module in this package defines `register(subparsers)` which adds its subcommand and sets
`func` (called with the parsed namespace, returning the exit code). Modules are discovered, so
adding a subcommand means adding one file here.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from smartflash import __version__
from smartflash.core.logging import setup_logging


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="smartflash",
        description="Smart Flash: photometric-stereo capture appliance for a DSLR and an LED ring.")
    parser.add_argument("--version", action="version", version=f"smartflash {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{__name__}.{info.name}")
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(verbose=args.verbose)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
