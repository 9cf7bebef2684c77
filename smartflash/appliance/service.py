"""Assemble the appliance from the configuration and the devices handed in.

The service on the Pi and `smartflash run --simulate` both call `build_appliance`; only the
devices differ (lgpio pins or MockFactory, the gphoto2 camera or the twin's, the I2C OLED or
luma's dummy, /proc/self/mountinfo or the simulation's table).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gpiozero.pins import Factory

from smartflash.appliance.controller import Controller
from smartflash.appliance.display import Display
from smartflash.appliance.export import StickDetector
from smartflash.appliance.notify import Notifier
from smartflash.core.config import Config
from smartflash.rig import safety
from smartflash.rig.assembly import build_ring, build_sync
from smartflash.rig.battery import BatteryError, Gauge, SMBusLike, build_gauge
from smartflash.rig.buttons import Buttons
from smartflash.rig.camera_api import Camera

log = logging.getLogger(__name__)


@dataclass
class Appliance:
    """The running parts: controller (main loop) and the buttons that feed it."""

    controller: Controller
    buttons: Buttons

    def run(self, stop: threading.Event) -> None:
        """The main loop in this thread until `stop` (SIGTERM ends it too, LEDs off)."""
        try:
            self.controller.run(stop)
        finally:
            self.close()

    def start_thread(self, stop: threading.Event) -> threading.Thread:
        """The main loop on a thread of its own (the simulation drives buttons meanwhile)."""
        thread = threading.Thread(target=self.controller.run, args=(stop,),
                                  name="appliance", daemon=True)
        thread.start()
        return thread

    def close(self) -> None:
        self.buttons.close()
        self.controller.ring.close()
        self.controller.sync.close()


def _gauge(config: Config, bus: SMBusLike | None) -> Gauge | None:
    """The configured fuel gauge, or None when it does not answer (logged; the header then
    shows no charge and nothing is refused for lack of it)."""
    try:
        return build_gauge(config.battery, bus)
    except BatteryError as err:
        log.warning("%s; running without a battery reading", err)
        return None


def build_appliance(config: Config, camera: Camera, *, pin_factory: Factory | None = None,
                    oled: Any | None = None, oled_reopen: Callable[[], Any] | None = None,
                    detector: StickDetector | None = None, data_root: Path | None = None,
                    notifier: Notifier | None = None, poses: int | None = None,
                    battery_bus: SMBusLike | None = None,
                    **controller_kwargs: Any) -> Appliance:
    """LED ring (with the process-wide safety hooks), buttons, display, battery gauge
    (`battery_bus` replaces /dev/i2c-N) and controller."""
    ring = build_ring(config, pin_factory)
    safety.install(ring)
    sync = None
    try:
        sync = build_sync(config, pin_factory)
        controller = Controller(config, ring, camera, Display(oled, reopen=oled_reopen),
                                detector or StickDetector(), sync, data_root=data_root,
                                notifier=notifier, poses=poses,
                                gauge=_gauge(config, battery_bus), **controller_kwargs)
        buttons = Buttons(config.buttons.shutter_pin, config.buttons.mode_pin,
                          controller.post, hold_s=config.buttons.hold_s,
                          bounce_s=config.buttons.bounce_s, pin_factory=pin_factory)
    except BaseException:
        ring.close()
        if sync is not None:
            sync.close()
        raise
    return Appliance(controller, buttons)
