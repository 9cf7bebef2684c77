"""The response bracket: the white card under one LED at a run of the camera's shutter speeds.

A camera's JPEG tone curve (its picture style) is measured from frames of a static scene at
several exposure times (Debevec & Malik 1997; pipeline.calibration.response fits it). The
gain step's white card is such a scene: lit by one LED, nothing moves, and the card is nearly
even, so the bracket itself must span the codes: from the time that puts the card at 1.4 x
full scale down 8 stops in third stops where the camera lists them (rig/bracket_plan.py),
never longer than the LEDs can cover. The frame's median level at the exposure in force is
metered first (one frame, not kept), which anchors the bracket (the fit wants the frames'
median code from below 40 to above 215); each frame is kept (RAW+JPEG: both files) as
`bracket-NN.*` in a session folder, with `bracket.json` listing the JPEG, the camera's label
and its time by the APEX rule (core/shutter.py) for the fit, and the shutter speed in force
before is set again afterwards.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from typing import Any

from smartflash.core.atomic import atomic_write_bytes
from smartflash.core.config import Config
from smartflash.core.imagefiles import ROLE_JPEG
from smartflash.core.session import Session
from smartflash.core.shutter import Shutter, grid_of
from smartflash.core.shutter import speeds as shutter_speeds
from smartflash.rig.autoexposure import (
    AutoExposureError,
    follow_exposure,
    meter_frame,
    shutter_choices,
)
from smartflash.rig.bracket_plan import bracket_speeds
from smartflash.rig.camera_api import Camera, CameraError, CameraSettings
from smartflash.rig.capture import extension_of
from smartflash.rig.exposure_check import longest_exposure_s
from smartflash.rig.leds import LedRing

log = logging.getLogger(__name__)

INDEX = "bracket.json"
Progress = Callable[[int, int, str], None]


def capture_bracket(ring: LedRing, camera: Camera, session: Session, config: Config,
                    shutter: str | None, led: int = 0,
                    progress: Progress | None = None) -> list[dict[str, Any]]:
    """Expose the card under LED `led` at the bracket's speeds into `session`; returns the
    index records ({"file", "shutter_speed", "shutter_s"}). `shutter` is the speed in force
    (the meter's and the one set again at the end). The ring must be armed."""
    choices = shutter_choices(camera)
    grid = grid_of(choices)                  # the camera's dial: its labels' true times
    start = Shutter.from_label(shutter, grid) if shutter else None
    start_s = start.seconds if start is not None else None
    if start_s is None:
        raise AutoExposureError("response bracket: the exposure in force is not a timed "
                                f"shutter speed ({shutter!r})",
                                fix="Set camera.shutter_speed, e.g. \"1/25\"")
    follow_exposure(ring, config, start_s)
    meter = meter_frame(ring, camera, led, config.leds.settle_s)
    cover = longest_exposure_s(config)       # no speed the LEDs cannot cover is offered
    covered = [s.label for s in shutter_speeds(choices, grid) if s.seconds <= cover]
    speeds = bracket_speeds(covered, start_s / max(meter.median, 1e-3), longest_s=cover,
                            grid=grid)
    index: list[dict[str, Any]] = []
    try:
        for k, speed in enumerate(speeds):
            choice, seconds = speed.label, speed.seconds
            if progress:
                progress(k, len(speeds), f"{choice} s")
            refused = camera.configure(CameraSettings(shutter_speed=choice))
            if refused:
                raise CameraError(f"response bracket: the camera refused shutter speed "
                                  f"{choice} ({'; '.join(refused)})")
            follow_exposure(ring, config, seconds)
            records = _expose(ring, camera, session, led, k, config)
            jpeg = next((r for r in records if r["role"] == ROLE_JPEG), None)
            if jpeg is not None:
                index.append({"file": jpeg["file"], "shutter_speed": choice,
                              "shutter_s": seconds})
    finally:
        camera.configure(CameraSettings(shutter_speed=shutter))
        follow_exposure(ring, config, start_s)
    session.manifest["bracket"] = {"led": led, "median_level": round(meter.median, 4),
                                   "shutter_grid": grid, "frames": index}
    session.mark_complete()
    atomic_write_bytes(session.path / INDEX, json.dumps(
        {"led": led, "shutter_grid": grid, "frames": index},
        indent=1).encode("ascii"))
    log.info("response bracket: %d frames from %s to %s", len(speeds), speeds[0].label,
             speeds[-1].label)
    return index


def _expose(ring: LedRing, camera: Camera, session: Session, led: int, k: int,
            config: Config) -> list[dict[str, Any]]:
    """One bracket frame: LED on, settle, capture, LED off, then each file stored."""
    with ring.exposure(led):
        time.sleep(config.leds.settle_s)
        captured = camera.capture()
    if not captured:
        raise CameraError("response bracket: the camera reported no file")
    records = []
    for item in captured:
        records.append(session.add_image(f"bracket-{k:02d}{extension_of(item)}",
                                         camera.download(item), led, frame=k, save=False))
        if config.camera.delete_after_download:
            camera.delete(item)
    session.save(sync_folder=False)
    return records
