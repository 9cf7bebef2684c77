"""`smartflash config`: print the documented defaults, or check a configuration file."""

from __future__ import annotations

import argparse
import sys

from smartflash.core.config import ConfigError, default_config_text, load_config

PROG = "smartflash config"   # the one error prefix, as argparse's own


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "config", help="print the default configuration or check a file",
        description="Without options, print the shipped default configuration (every key "
                    "commented). With --check, validate the file that would be used.")
    parser.add_argument("--check", nargs="?", const="", metavar="PATH",
                        help="validate PATH (default: the file the appliance would read)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.check is None:
        sys.stdout.write(default_config_text())
        return 0
    from smartflash.appliance.config_check import check_combinations
    from smartflash.core.errors import SmartFlashError

    try:
        config = load_config(args.check or None)
        check_combinations(config)
    except (ConfigError, SmartFlashError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    print(f"{config.source}: OK")
    return 0
