"""`python3 -m smartflash.deploy`: the installer with only the standard library (bootstrap)."""

import argparse
import sys

from smartflash.deploy.install_cli import add_arguments, run

parser = argparse.ArgumentParser(
    prog="install.sh", description="Install Smart Flash on Raspberry Pi OS (run with sudo).")
add_arguments(parser)
sys.exit(run(parser.parse_args()))
