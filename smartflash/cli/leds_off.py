"""`smartflash leds-off`: drive every configured LED pin to its off level, now."""

from __future__ import annotations

import argparse
import sys

from smartflash.core.config import ConfigError, load_config
from smartflash.deploy.pins import PinError, drive_leds_off

PROG = "smartflash leds-off"   # the one error prefix, as argparse's own


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "leds-off", help="drive every LED pin low (pinctrl, else gpiozero)",
        description="Force every configured LED pin to its off level with `pinctrl set PIN "
                    "op dl` (Raspberry Pi OS), or through gpiozero where pinctrl is missing. "
                    "The installed service uses the generated shell script instead, which "
                    "needs no Python.")
    parser.add_argument("--config", metavar="PATH", help="configuration file (TOML)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
        method, _held = drive_leds_off(config)
    except (ConfigError, PinError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    pins = ",".join(map(str, config.leds.pins))
    print(f"LED pins BCM {pins} off ({method})")
    return 0
