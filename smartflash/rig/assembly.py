"""Build the rig's parts from the configuration; the devices themselves come from outside.

On the Pi the pin factory is gpiozero's default (lgpio) and the camera the python-gphoto2
adapter; in the simulation they are MockFactory pins and a rendering camera. This module is the
one place that maps config sections to device arguments, for the CLI and the appliance alike.
"""

from __future__ import annotations

from gpiozero.pins import Factory

from smartflash.core.config import Config
from smartflash.rig.camera import GPhotoCamera
from smartflash.rig.camera_api import CameraSettings
from smartflash.rig.capture import CycleSettings
from smartflash.rig.leds import LedRing


def build_ring(config: Config, pin_factory: Factory | None = None) -> LedRing:
    """The LED ring on the configured pins, every LED created low."""
    leds = config.leds
    return LedRing(leds.pins, pin_factory=pin_factory, active_high=leds.active_high,
                   max_on_s=leds.max_on_s, max_simultaneous=leds.max_simultaneous)


def camera_settings(config: Config) -> CameraSettings:
    """What to ask of the camera; an empty string in the config leaves the camera's value."""
    cam = config.camera
    return CameraSettings(capture_target=cam.capture_target or None,
                          image_format=cam.image_format or None,
                          shutter_speed=cam.shutter_speed or None,
                          iso=cam.iso or None, aperture=cam.aperture or None)


def cycle_settings(config: Config) -> CycleSettings:
    return CycleSettings(settle_s=config.leds.settle_s,
                         delete_after_download=config.camera.delete_after_download)


def build_camera(config: Config) -> GPhotoCamera:
    """The USB camera through python-gphoto2 (not opened yet)."""
    return GPhotoCamera(margin_s=config.camera.capture_timeout_s)
