"""One capture into a new session, for the appliance and `smartflash capture` alike.

An object capture, in order: the cycle's settings (refused before the camera is touched where
the LEDs cannot cover the exposure), the camera connected where it is not, the exposure chosen
(rig.autoexposure: a metering frame read through the calibration's response curve, the
calibration's metered exposure, the camera's own or the configured one), the session created
with its record, then the cycle (a burst where `capture.trigger` allows, rig.assembly). This
service alone writes a capture's session record, so a command-line capture and a device
capture of one scene write the same one (docs/session-format.md). The calibration steps use
its parts: the cycle into a folder of theirs, the white card's exposure and its bracket.

The drivers differ only in how they drive it and what they show: a `CaptureListener` hears
the camera's state (which the appliance takes on its event thread, never from the worker),
the metering step, the exposure chosen, each frame and a light warning. The driver arms the
ring (the appliance in the states that may expose, DESIGN.md invariant 1) and hands in the
calibration file (core.calibration_files).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from smartflash.core.config import Config
from smartflash.core.session import Session, SessionStore
from smartflash.pipeline.calibration.response import load_response, read_calibration
from smartflash.rig.assembly import camera_settings, cycle_settings, run_cycle, wants_auto_exposure
from smartflash.rig.autoexposure import auto_expose, exposure_for
from smartflash.rig.bracket import capture_bracket
from smartflash.rig.camera_api import Camera, CameraClaimedError, CameraError
from smartflash.rig.capture import CycleSettings, Progress, run_capture_cycle
from smartflash.rig.leds import LedRing
from smartflash.rig.light_check import LightMeasure
from smartflash.rig.sync import XSync

log = logging.getLogger(__name__)

CONNECTED = "connected"
NOT_CONNECTED = "not connected"
IN_USE = "in use by app"


@dataclass(frozen=True)
class CameraState:
    """The camera after a connection attempt: its status (as the ready page shows it), whether
    a session with it is open (the next attempt reconnects instead of opening), the error
    where it failed, and what the user should know (drive mode, focus)."""

    status: str
    opened: bool
    error: CameraError | None = None
    notices: tuple[str, ...] = ()


@dataclass(frozen=True)
class CaptureRequest:
    """One object capture's inputs, fixed by its driver before it starts: the capture mode,
    the calibration file (exposure, response curve; None: none), and whether the camera must
    be connected first (`connect`), by a reconnect where a session was open (`reopen`)."""

    mode: str
    calibration: Path | None = None
    connect: bool = True
    reopen: bool = False


class CaptureListener:
    """What a driver hears of a capture, on the capturing thread; here every hook is silent."""

    def camera(self, state: CameraState) -> None:
        """The camera was (re)connected, or failed to be."""

    def metering(self, mode: str, auto: bool) -> None:
        """The exposure is being chosen (`auto`: from a metering frame)."""

    def exposed(self, exposure: dict[str, Any]) -> None:
        """The exposure chosen (session.json's `exposure`)."""

    def frame(self, done: int, total: int, label: str) -> None:
        """`done` of `total` exposures taken; `label` names the next."""

    def light(self, light: LightMeasure, minimum: float) -> None:
        """The room light is too bright or the frames nearly black (below `minimum`)."""


SILENT = CaptureListener()


class CaptureService:
    """The capture steps on one rig: its ring, camera, X-sync input (None: single frames
    only) and the store new sessions go into."""

    def __init__(self, config: Config, ring: LedRing, camera: Camera, store: SessionStore,
                 sync: XSync | None = None) -> None:
        self.config, self.ring, self.camera = config, ring, camera
        self.store, self.sync = store, sync

    def connect(self, reopen: bool = False) -> CameraState:
        """Open the camera (reconnect where `reopen`) and apply the config's settings; the
        outcome is returned, never raised: the caller decides who takes it."""
        opened = reopen
        try:
            if reopen:
                self.camera.reconnect()
            else:
                self.camera.open()
            opened = True
            for warning in self.camera.configure(camera_settings(self.config)):
                log.warning("camera: %s", warning)
        except CameraClaimedError as err:
            return CameraState(IN_USE, opened, err)
        except CameraError as err:
            log.info("camera: %s", err)
            return CameraState(NOT_CONNECTED, opened, err)
        return CameraState(CONNECTED, True,
                           notices=tuple(getattr(self.camera, "notices", ())))  # drive, focus

    def exposure(self, mode: str, calibration: Path | None) -> dict[str, Any]:
        """session.json's exposure for a capture in `mode`: metered under LED 0 where the mode
        auto-exposes (the meter frame read through `calibration`'s response curve where it
        has one), the calibration's (metered on its white card) where capture.auto_exposure
        = "calibration", else the configured one. The ring must be armed."""
        response = load_response(calibration)
        metered = None
        if self.config.capture.auto_exposure == "calibration":
            metered = (None, None) if calibration is None else (
                read_calibration(calibration).get("exposure"), calibration.name)
        return exposure_for(self.ring, self.camera, self.config, mode,
                            wants_auto_exposure(self.config, mode),
                            lut=None if response is None else response.luma_lut,
                            calibration=metered)

    def card_exposure(self) -> dict[str, Any]:
        """The gain step's exposure: metered on the white card under LED 0 where
        capture.auto_exposure = "calibration" (the calibration keeps it for every capture),
        else the configured one."""
        if self.config.capture.auto_exposure == "calibration":
            return auto_expose(self.ring, self.camera, self.config)
        return exposure_for(self.ring, self.camera, self.config, "full", False)

    def record(self, exposure: dict[str, Any]) -> dict[str, Any]:
        """What a capture's session.json starts with (the cycle adds `capture`, `images` and
        `light`): the config, the camera, whether the rig is cross-polarised (the solver
        reads it: no specular highlights to reject) and the exposure."""
        return {"config": self.config.to_dict(), "camera": self.camera.summary(),
                "cross_polarised": self.config.capture.cross_polarised, "exposure": exposure}

    def capture(self, request: CaptureRequest, listener: CaptureListener = SILENT) -> Session:
        """One object capture into a new session (see the module's docstring); CaptureError
        names the partial session a failed cycle leaves."""
        settings = cycle_settings(self.config, request.mode, light_check=True)  # refuses first
        if request.connect:
            state = self.connect(request.reopen)
            listener.camera(state)
            if state.error is not None:
                raise state.error
        listener.metering(request.mode, wants_auto_exposure(self.config, request.mode))
        exposure = self.exposure(request.mode, request.calibration)
        listener.exposed(exposure)
        session = self.store.create(info=self.record(exposure))
        self.capture_into(session, listener, settings=settings, burst=True)
        return session

    def capture_into(self, session: Session, listener: CaptureListener = SILENT, *,
                     settings: CycleSettings | None = None, burst: bool = False) -> Path:
        """One capture cycle into `session`: as one burst paced by the X-sync pulses where
        `burst` is asked and `capture.trigger` allows (calibration poses are always single
        frames); `settings` default to every LED, one frame each, what calibration needs."""
        settings = settings or replace(cycle_settings(self.config, "full"), frames_per_led=1)
        minimum = settings.min_led_to_room or 0.0

        def on_light(light: LightMeasure) -> None:
            listener.light(light, minimum)

        if burst:
            run_cycle(self.config, self.ring, self.camera, session, self.sync, listener.frame,
                      settings=settings, on_light=on_light)
        else:
            run_capture_cycle(self.ring, self.camera, session, settings,
                              progress=listener.frame, on_light=on_light)
        return session.path

    def wants_bracket(self) -> bool:
        """Whether the gain step brackets the card (calibration.response_bracket), which a
        camera shooting RAW only does not need (linear: no curve to measure)."""
        return self.config.calibration.response_bracket and \
            self.config.camera.image_format != "raw"

    def bracket(self, session: Session, shutter: str | None,
                progress: Progress | None = None) -> Path:
        """The white card's response bracket (rig.bracket) into `session`, around `shutter`,
        the speed in force."""
        capture_bracket(self.ring, self.camera, session, self.config, shutter,
                        progress=progress)
        return session.path
