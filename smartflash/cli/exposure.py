"""`smartflash exposure`: the light budget of the configured LEDs (hardware/light-budget.md)."""

from __future__ import annotations

import argparse
import math

from smartflash.core.config import ConfigError, load_config
from smartflash.core.exposure import parse_seconds
from smartflash.rig.exposure_check import (
    ExposureError,
    check_exposure,
    config_budget,
    on_time_line,
)


def _number(high: float, low: float = 0.0, *, zero: bool = False):
    """An argparse type: a finite number above `low` (or equal with `zero`), at most `high`
    (`nan` or `1e308` would print nonsense or overflow: issue 27)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if value < low or (value == low and not zero):
            raise argparse.ArgumentTypeError(f"{text!r} must be {'at least' if zero else 'above'}"
                                             f" {low:g}")
        if value > high:
            raise argparse.ArgumentTypeError(f"{text!r} is above {high:g}")
        return value
    return parse


def _shutter(text: str) -> float:
    seconds = parse_seconds(text)
    if seconds is None:
        raise argparse.ArgumentTypeError(f"{text!r} is not a time like 1/30 or 0.5")
    return seconds


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "exposure", help="print the shutter time the LEDs need, LED over room light, noise",
        description="The light budget of the configured LEDs (leds.intensity_cd) for a white "
                    "object facing the camera: the lux one LED gives it, its level at the "
                    "configured shutter, the shutter that puts it at 0.75 of full scale, "
                    "the LED light over the room light, the noise per pixel after ambient "
                    "subtraction, and the LED on-time against leds.max_on_s and the LED's "
                    "pulse rating. Options override the config.")
    parser.add_argument("--config", metavar="PATH", help="configuration file (TOML)")
    parser.add_argument("--distance", type=_number(100_000.0), metavar="MM",
                        help="camera to object, mm (default: rig.working_distance_mm)")
    parser.add_argument("--aperture", type=_number(256.0), metavar="N",
                        help="f-number (default: camera.aperture)")
    parser.add_argument("--iso", type=_number(10_000_000.0), metavar="S",
                        help="ISO speed (default: camera.iso)")
    parser.add_argument("--shutter", type=_shutter, metavar="T",
                        help="shutter time, e.g. 1/30 (default: camera.shutter_speed)")
    parser.add_argument("--reflectance", type=_number(1.0), default=0.9, metavar="R",
                        help="object reflectance, 0-1 (default 0.9: white paper)")
    parser.add_argument("--room-lux", type=_number(1_000_000.0, zero=True), default=20.0,
                        metavar="LUX",
                        help="room light on the object (default 20: a dim room; an office "
                             "is 300-500)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
        budget = config_budget(config, distance_mm=args.distance, aperture=args.aperture,
                               iso=args.iso, shutter_s=args.shutter,
                               reflectance=args.reflectance, room_lux=args.room_lux)
    except (ConfigError, ExposureError) as err:
        print(f"smartflash exposure: {err}")
        return 2
    print(f"exposure: {budget.line()}")
    print(on_time_line(config, args.shutter))
    try:
        check_exposure(config, args.shutter)
    except ExposureError as err:
        print(f"refused: {err}")
        return 1
    return 0
