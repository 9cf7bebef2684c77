"""How long an LED may stay on for the configured exposure, and refusing what it cannot cover.

During a frame the capture cycle holds its LED on for `leds.settle_s`, the exposure, and
whatever the camera takes past the exposure before it reports the file (`leds.on_margin_s`:
shutter lag, mirror, writing). The watchdog's limit follows that sum, so a stuck LED is cut
off soon after the frame should have ended; it never exceeds `leds.max_on_s` (the ceiling of
DESIGN.md's invariant 3) nor `leds.pulse_max_s` (the LED and driver's pulse rating at their
drive current, hardware/wiring.md). An exposure that needs more than those caps is refused
before any LED goes on, with the shutter time that would fit.
"""

from __future__ import annotations

import math

from smartflash.core.config import Config
from smartflash.core.errors import RigError
from smartflash.core.exposure import LightBudget, light_budget, parse_seconds, shutter_text


class ExposureError(RigError, ValueError):
    """The configured exposure needs an LED on for longer than its rating or max_on_s."""

    prefix = "Exposure: "


def exposure_s(config: Config) -> float | None:
    """The configured shutter time in seconds; None when the camera keeps its own."""
    return parse_seconds(config.camera.shutter_speed) if config.camera.shutter_speed else None


def _cap(config: Config) -> tuple[float, str]:
    """The smaller of the two caps on one LED pulse, and the key that sets it."""
    leds = config.leds
    if leds.pulse_max_s <= leds.max_on_s:
        return leds.pulse_max_s, "leds.pulse_max_s (the LED's pulse rating)"
    return leds.max_on_s, "leds.max_on_s"


def led_on_s(config: Config, exposure: float | None = None) -> float | None:
    """Longest time one LED is on per frame: settle + exposure + the camera's margin."""
    exposure = exposure_s(config) if exposure is None else exposure
    if exposure is None:
        return None
    return config.leds.settle_s + exposure + config.leds.on_margin_s


def longest_exposure_s(config: Config) -> float:
    """The longest shutter time the LEDs can cover (0 when even none fits)."""
    cap, _ = _cap(config)
    return max(0.0, cap - config.leds.settle_s - config.leds.on_margin_s)


def watchdog_limit_s(config: Config) -> float:
    """The watchdog's `max_on_s` for this exposure: the LED's on-time, capped."""
    cap, _ = _cap(config)
    need = led_on_s(config)
    return cap if need is None else min(need, cap)


def check_exposure(config: Config, exposure: float | None = None) -> None:
    """Raise ExposureError, saying what to change, if the LEDs cannot cover the exposure."""
    need = led_on_s(config, exposure)
    cap, key = _cap(config)
    if need is None or need <= cap:
        return
    leds = config.leds
    longest = longest_exposure_s(config)
    shown = shutter_text(need - leds.settle_s - leds.on_margin_s)
    fix = (f"use {shutter_text(longest)} or shorter and open the aperture or raise the ISO "
           "(smartflash exposure), or fit brighter LEDs" if longest > 0
           else "lower leds.settle_s or leds.on_margin_s")
    if key == "leds.max_on_s" and leds.pulse_max_s > leds.max_on_s:
        fix += f", or raise leds.max_on_s up to the LED's rating of {leds.pulse_max_s:g} s"
    raise ExposureError(
        f"{config.source}: a {shown} exposure keeps each LED on for {need:.2f} s "
        f"(leds.settle_s {leds.settle_s:g} s + exposure + leds.on_margin_s "
        f"{leds.on_margin_s:g} s), more than {key} = {cap:g} s allows; {fix}",
        fix=fix[0].upper() + fix[1:],
        oled=f"Exposure {shown} too long for the LEDs (max {shutter_text(longest)})"
        if longest > 0 else "LED on-time too long")


def _setting(value: str | float | None, key: str) -> float:
    try:
        number = float(value) if value not in (None, "") else math.nan
    except ValueError:
        number = math.nan
    if not math.isfinite(number) or number <= 0:
        raise ExposureError(f"{key} = {value!r} is not a number the light budget can use; "
                            "set it in the config or pass it on the command line")
    return number


def config_budget(config: Config, *, distance_mm: float | None = None,
                  aperture: float | None = None, iso: float | None = None,
                  shutter_s: float | None = None, reflectance: float = 0.9,
                  room_lux: float = 20.0) -> LightBudget:
    """The light budget of the configured LEDs and exposure; arguments override the config
    (distance: rig.working_distance_mm)."""
    rig, camera = config.rig, config.camera
    try:
        return light_budget(
            config.leds.intensity_cd,
            distance_mm=distance_mm if distance_mm is not None else rig.working_distance_mm,
            ring_radius_mm=rig.ring_radius_mm, ring_offset_mm=rig.ring_offset_mm,
            aperture=_setting(aperture if aperture is not None else camera.aperture,
                              "camera.aperture"),
            iso=_setting(iso if iso is not None else camera.iso, "camera.iso"),
            shutter_s=shutter_s if shutter_s is not None else exposure_s(config),
            reflectance=reflectance, room_lux=room_lux)
    except ValueError as err:
        if isinstance(err, ExposureError):
            raise
        raise ExposureError(str(err)) from None


def on_time_line(config: Config, exposure: float | None = None) -> str:
    """The LED on-time per frame against its caps, in one line."""
    need = led_on_s(config, exposure)
    cap, key = _cap(config)
    longest = shutter_text(longest_exposure_s(config)) if longest_exposure_s(config) else "none"
    head = ("LED on-time: the camera's own shutter, watchdog at the cap" if need is None
            else f"LED on-time {need:.2f} s per frame (leds.settle_s + exposure + "
                 f"leds.on_margin_s)")
    return f"{head}; cap {cap:g} s ({key}); longest exposure the LEDs cover: {longest}"
