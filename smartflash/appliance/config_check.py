"""Configuration combinations that pass each key's own range but cannot work together.

`load_config` checks every key alone (core/config.py). Some values only fail in combination,
and used to be found when the hardware was already moving (issue 12): an LED held on for
`leds.settle_s` before an exposure that the watchdog cuts at `leds.max_on_s` trips it on
every frame (the exposure arithmetic is rig/exposure_check.py's), and a board whose markers
are larger than its squares, whose mirror window is wider than the board or whose ArUco
dictionary is unknown or too small for its markers fails only at calibration
(pipeline/calibration/board.py). `smartflash config --check` and the appliance's start run
these checks, so such a file is refused before anything moves.
"""

from __future__ import annotations

from smartflash.core.config import Config, ConfigError
from smartflash.core.exposure import parse_seconds
from smartflash.pipeline.calibration.board import spec_from_config
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.rig.exposure_check import check_exposure, exposure_s, longest_exposure_s


def check_combinations(config: Config) -> None:
    """Raise a SmartFlashError naming the file and the keys when values cannot work
    together: the LED on-time against the watchdog, the board's geometry and dictionary."""
    check_rig_sanity(config)
    if exposure_s(config) is not None:
        check_exposure(config)
    elif longest_exposure_s(config) <= 0:
        # The camera keeps its own shutter time: even a zero exposure must fit.
        leds = config.leds
        cap, key = ((leds.pulse_max_s, "leds.pulse_max_s") if leds.pulse_max_s <= leds.max_on_s
                    else (leds.max_on_s, "leds.max_on_s"))
        raise ConfigError(f"{config.source}: leds.settle_s {leds.settle_s:g} s + "
                          f"leds.on_margin_s {leds.on_margin_s:g} s keep each LED on longer "
                          f"than any exposure leaves room for: more than {key} = {cap:g} s "
                          "allows, so the watchdog would trip on every frame; lower settle_s "
                          "or on_margin_s")
    try:
        spec_from_config(config)
    except CalibrationError as err:
        message = str(err).removeprefix("board: ")
        raise ConfigError(f"{config.source}: [calibration.board] {message}") from None


MIN_LEDS = 3  # photometric stereo solves 3 unknowns per pixel (Woodham 1980)


def check_rig_sanity(config: Config) -> None:
    """A shutter speed that is no time ("1/0" would silently leave the camera's own) and a
    ring too small to solve normals from are refused (issue 27)."""
    shutter = config.camera.shutter_speed
    if shutter.strip() and parse_seconds(shutter) is None:
        raise ConfigError(f"{config.source}: camera.shutter_speed = {shutter!r} is not an "
                          'exposure time; write it as the camera does ("1/25", "0.5", "2") or '
                          '"" for the camera\'s own setting')
    if len(config.leds.pins) < MIN_LEDS:
        raise ConfigError(f"{config.source}: leds.pins lists {len(config.leds.pins)} LED(s); "
                          f"photometric stereo needs at least {MIN_LEDS} lights")
