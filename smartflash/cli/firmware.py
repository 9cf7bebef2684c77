"""`smartflash firmware`: the config.txt fragment and LED-off script from the config; pin audit."""

from __future__ import annotations

import argparse
import sys

from smartflash.core.atomic import atomic_write_bytes
from smartflash.core.config import Config, ConfigError, load_config
from smartflash.core.outpath import check_output_file
from smartflash.deploy.firmware import (
    FirmwareError,
    boot_warnings,
    config_fragment,
    leds_off_script,
)
from smartflash.deploy.pins import PinError, is_on, read_pins

PROG = "smartflash firmware"   # the one error prefix, as argparse's own


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "firmware", help="print the config.txt fragment generated from the config",
        description="Generate the Raspberry Pi config.txt lines (LED pins driven low from "
                    "power-on, I2C at 400 kHz, UART off) and the LED-off shell script from "
                    "the configured pins, or audit the live pin states with pinctrl.")
    parser.add_argument("--config", metavar="PATH", help="configuration file (TOML)")
    parser.add_argument("--out", metavar="FILE", help="write the fragment to FILE, not stdout")
    parser.add_argument("--leds-off-script", metavar="FILE",
                        help="also write the LED-off shell script to FILE (mode 755)")
    parser.add_argument("--shutdown-pin", type=int, metavar="BCM",
                        help="add the gpio-shutdown overlay on this free pin (not BCM 3)")
    parser.add_argument("--audit", action="store_true",
                        help="read the live LED and button pin states (pinctrl get); exit 1 "
                             "when an LED pin is on or taken by a peripheral")
    parser.set_defaults(func=run)


def audit(config: Config) -> int:
    """Print each LED and button pin's live state; 1 when any LED pin is not safely off."""
    named = [(f"LED {i}", p) for i, p in enumerate(config.leds.pins)]
    named += [("shutter", config.buttons.shutter_pin), ("mode", config.buttons.mode_pin)]
    try:
        states = read_pins([p for _, p in named])
    except PinError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    bad = 0
    for label, pin in named:
        state = states[pin]
        verdict = ""
        if label.startswith("LED"):
            if state.alternate:
                verdict = f"  <- taken by {state.name or state.function}"
            elif is_on(state, config.leds.active_high):
                verdict = "  <- LED ON"
            bad += bool(verdict)
        print(f"{label:8} BCM {pin:2}: {state.function} {state.pull or '--'} {state.level}"
              f"{verdict}")
    return 1 if bad else 0


def run(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
        if args.audit:
            return audit(config)
        fragment = config_fragment(config, shutdown_pin=args.shutdown_pin)
    except (ConfigError, FirmwareError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    try:  # the output rule (core/outpath.py): never a device, FIFO or folder
        out = check_output_file(args.out, FirmwareError) if args.out else None
        script = (check_output_file(args.leds_off_script, FirmwareError)
                  if args.leds_off_script else None)
    except FirmwareError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    for warning in boot_warnings(config):
        print(f"warning: {warning}", file=sys.stderr)
    try:
        if out is not None:
            atomic_write_bytes(out, fragment.encode())
        if script is not None:
            atomic_write_bytes(script, leds_off_script(config).encode(), mode=0o755)
    except OSError as err:
        print(f"error: {err.filename or args.out}: {err.strerror or err}", file=sys.stderr)
        return 1
    if out is None:
        sys.stdout.write(fragment)
    return 0
