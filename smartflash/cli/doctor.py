"""`smartflash doctor`: check camera, OLED, LED pins, firmware, space and calibration."""

from __future__ import annotations

import argparse

from smartflash.core.config import ConfigError, load_config
from smartflash.deploy.doctor import run_checks


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "doctor", help="check the rig and print the fix for each problem",
        description="Check that the install is in place, the camera is visible and free, the "
                    "OLED answers on I2C, the LED pins are free and low, the firmware fragment "
                    "is in config.txt, there is free space and a calibration exists. Exit 1 "
                    "when any check fails. Stop the service first for a full check.")
    parser.add_argument("--config", metavar="PATH", help="configuration file (TOML)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
    except ConfigError as err:
        print(f"FAIL  config: {err}. Fix: correct the file, check it with "
              "`smartflash config --check`")
        return 1
    print(f"OK    config: {config.source}")
    findings = run_checks(config)
    for finding in findings:
        print(finding.line(), flush=True)
    failed = sum(not f.ok for f in findings)
    print(f"{failed} of {len(findings) + 1} checks failed" if failed else "all checks passed")
    return 1 if failed else 0
