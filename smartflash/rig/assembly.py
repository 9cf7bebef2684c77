"""Build the rig's parts from the configuration; the devices themselves come from outside.

On the Pi the pin factory is gpiozero's default (lgpio) and the camera the python-gphoto2
adapter; in the simulation they are MockFactory pins and a rendering camera. This module is the
one place that maps config sections to device arguments, for the CLI and the appliance alike.
"""

from __future__ import annotations

from typing import cast

import numpy as np
from gpiozero.pins import Factory

from smartflash.core.config import Config
from smartflash.core.exposure import parse_seconds
from smartflash.core.rigfile import nominal_positions
from smartflash.core.session import Session
from smartflash.rig.burst import BurstCamera, BurstError, BurstTiming, run_burst_cycle
from smartflash.rig.camera import GPhotoCamera
from smartflash.rig.camera_api import Camera, CameraSettings
from smartflash.rig.capture import (
    CycleSettings,
    OnLight,
    Progress,
    measure_light,
    mode_leds,
    run_capture_cycle,
)
from smartflash.rig.exposure_check import check_exposure, watchdog_limit_s
from smartflash.rig.leds import LedRing
from smartflash.rig.release import WiredRelease
from smartflash.rig.sync import XSync


def build_ring(config: Config, pin_factory: Factory | None = None) -> LedRing:
    """The LED ring on the configured pins, every LED created low; its watchdog's limit
    follows the exposure (settle + exposure + margin), capped by max_on_s and the LED's
    pulse rating (rig.exposure_check)."""
    leds = config.leds
    return LedRing(leds.pins, pin_factory=pin_factory, active_high=leds.active_high,
                   max_on_s=watchdog_limit_s(config), max_simultaneous=leds.max_simultaneous)


def camera_settings(config: Config) -> CameraSettings:
    """What to ask of the camera; an empty string in the config leaves the camera's value.
    Always a fixed white balance (Daylight where it is Auto: auto white balance changes the
    colour gains between frames) and manual focus (autofocus refocuses between frames)."""
    cam = config.camera
    return CameraSettings(capture_target=cam.capture_target or None,
                          image_format=cam.image_format or None,
                          shutter_speed=cam.shutter_speed or None,
                          iso=cam.iso or None, aperture=cam.aperture or None,
                          white_balance="daylight", focus="manual")


def cycle_settings(config: Config, mode: str | None = None,
                   light_check: bool = False) -> CycleSettings:
    """The capture cycle of capture mode `mode` (default: capture.mode): its LEDs and frames
    per LED; ExposureError (saying what to change) when the LEDs cannot cover the exposure,
    so no cycle starts that the watchdog would cut short. `light_check`: measure LED against
    room light after the first LED frame (object captures; a mirror pose's spots are too
    small to measure)."""
    check_exposure(config)
    mode = mode or config.capture.mode
    cap = config.capture
    return CycleSettings(settle_s=config.leds.settle_s,
                         delete_after_download=config.camera.delete_after_download,
                         leds=mode_leds(mode, len(config.leds.pins)),
                         frames_per_led=cap.fine_frames_per_led if mode == "fine"
                         else cap.frames_per_led, mode=mode,
                         min_led_to_room=config.leds.min_led_to_room if light_check else None)


def wants_auto_exposure(config: Config, mode: str | None = None) -> bool:
    """Whether a capture in `mode` meters first (capture.auto_exposure)."""
    setting = config.capture.auto_exposure
    return setting == "always" or (setting == "fine" and (mode or config.capture.mode) == "fine")


def build_sync(config: Config, pin_factory: Factory | None = None) -> XSync:
    """The hot shoe's X-sync contact on its configured pin."""
    return XSync(config.capture.xsync_pin, pin_factory=pin_factory)


def burst_timing(config: Config, exposure_s: float | None = None) -> BurstTiming:
    """The burst's rhythm from the config, for `exposure_s` (auto-exposure's choice) or else
    the configured shutter time, which must then be set, not the camera's."""
    exposure = exposure_s
    if exposure is None and config.camera.shutter_speed:
        exposure = parse_seconds(config.camera.shutter_speed)
    if exposure is None:
        raise BurstError(f"{config.source}: a burst needs camera.shutter_speed set (the LEDs "
                         "switch after each exposure), not the camera's own")
    cap = config.capture
    return BurstTiming(frame_rate=cap.burst_frame_rate, exposure_s=exposure,
                       margin_s=cap.sync_margin_s, jitter_s=cap.sync_jitter_s)


def ring_azimuths(config: Config) -> np.ndarray:
    """Each LED's direction around the lens in image coordinates (the burst's image check)."""
    positions = nominal_positions(config.rig, len(config.leds.pins))
    return np.arctan2(positions[:, 1], positions[:, 0])


def run_cycle(config: Config, ring: LedRing, camera: Camera, session: Session,
              sync: XSync | None, progress: Progress | None = None, *,
              settings: CycleSettings | None = None, on_light: OnLight | None = None) -> None:
    """One capture cycle into `session`, as `capture.trigger` says: a burst paced by the
    X-sync pulses ("burst", or "auto" where the camera offers continuous drive over USB and
    the format is JPEG),
    else one trigger per frame. `settings` default to `cycle_settings(config)`; where they ask
    for the light check, `on_light` hears a warning (during a single-frame cycle, after a
    burst)."""
    settings = settings or cycle_settings(config)
    trigger = config.capture.trigger
    # "auto" bursts JPEG only: a RAW+JPEG burst overruns the camera's buffer (burst.py)
    if trigger == "burst" or (trigger == "auto" and camera.supports_burst()
                              and config.camera.image_format == "jpeg"):
        if sync is None:
            raise BurstError('capture.trigger asks for a burst but this rig has no X-sync '
                             'input: set capture.trigger = "single"')
        sync.clear()
        chosen = (session.manifest.get("exposure") or {}).get("seconds")
        run_burst_cycle(ring, cast(BurstCamera, camera), sync, session,
                        burst_timing(config, chosen), settings, ring_azimuths(config),
                        progress=progress)
        minimum = settings.min_led_to_room
        light = measure_light(session, minimum) if minimum is not None else None
        if light is not None:
            session.save()
            if on_light and light.warnings(minimum):
                on_light(light)
    else:
        run_capture_cycle(ring, camera, session, settings, progress=progress, on_light=on_light)


def build_camera(config: Config, pin_factory: Factory | None = None) -> GPhotoCamera:
    """The USB camera through python-gphoto2 (not opened yet), with the wired remote release
    where `capture.release_pin` says one is fitted."""
    pin = config.capture.release_pin
    wired = WiredRelease(pin, pin_factory=pin_factory) if pin >= 0 else None
    return GPhotoCamera(margin_s=config.camera.capture_timeout_s, wired_release=wired)
