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
import logging
import os
import pkgutil
import signal
import sys
from collections.abc import Sequence

from smartflash import __version__
from smartflash.core.errors import SmartFlashError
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
    return run_command(args)


def run_command(args: argparse.Namespace) -> int:
    """Run the chosen subcommand; whatever it does not handle itself ends as one line on
    stderr and an exit code, never a traceback (the traceback goes to the debug log): 1 for
    an explained error or an OS error (naming the file), 130 for Ctrl-C (128 + SIGINT)."""
    name = f"smartflash {args.command}"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 128 + signal.SIGINT
    except SmartFlashError as err:
        logging.getLogger(__name__).debug("%s failed", name, exc_info=True)
        print(f"{name}: error: {err}", file=sys.stderr)
        return 1
    except OSError as err:
        logging.getLogger(__name__).debug("%s failed", name, exc_info=True)
        print(f"{name}: error: {os_error_text(err)}", file=sys.stderr)
        return 1


def os_error_text(err: OSError) -> str:
    """'<file>: <reason>' (both files for a rename), as one line."""
    reason = err.strerror or str(err)
    if err.filename is None:
        return reason
    if err.filename2 is not None:
        return f"{err.filename} -> {err.filename2}: {reason}"
    return f"{err.filename}: {reason}"


if __name__ == "__main__":
    sys.exit(main())
