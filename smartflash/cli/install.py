"""`smartflash install`: install (or with --uninstall remove) Smart Flash on the Pi."""

from __future__ import annotations

import argparse

from smartflash.deploy.install_cli import add_arguments, run


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "install", help="install the service, units, udev rule and firmware settings",
        description="Create the service user and venv, install the systemd units, the udev "
                    "rule and the LED-off script, add the firmware fragment to config.txt "
                    "(keeping a backup) and enable the service. Safe to run again; "
                    "--uninstall undoes it.")
    add_arguments(parser)
    parser.set_defaults(func=run)
