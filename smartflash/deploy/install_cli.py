"""Arguments and handler of the installer, shared by `smartflash install` and the bootstrap.

The bootstrap (`firmware/install.sh`, i.e. `python3 -m smartflash.deploy`) runs with the
system Python before the venv exists; `smartflash install` runs the same code from the venv.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from smartflash.deploy.installer import InstallError, make_installer


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--root", default="/", metavar="DIR",
                        help="install under DIR instead of the live system (a mounted SD card "
                             "or a test folder): files are laid out, commands only printed")
    parser.add_argument("--source", metavar="DIR",
                        help="project checkout to install (default: the one running this)")
    parser.add_argument("--config", metavar="PATH",
                        help="install PATH as /etc/smartflash/config.toml (default: keep the "
                             "existing one, or write a commented empty one)")
    parser.add_argument("--uninstall", action="store_true",
                        help="remove the units, udev rule, LED-off script and firmware block")
    parser.add_argument("--purge", action="store_true",
                        help="with --uninstall: also remove the venv, /etc/smartflash and the "
                             "service user (recorded sessions are kept)")


def run(args: argparse.Namespace) -> int:
    if args.purge and not args.uninstall:
        print("error: --purge only goes with --uninstall", file=sys.stderr)
        return 2
    try:
        installer = make_installer(Path(args.root), Path(args.source) if args.source else None)
        if args.uninstall:
            installer.uninstall(purge=args.purge)
        else:
            installer.install(Path(args.config) if args.config else None)
    except (InstallError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0
