"""Auto-exposure: one metering frame under one LED, then the shutter from the camera's own list.

The object's brightest usable level should sit near `capture.exposure_target` (0.75) of full
scale: bright enough that shot noise is small against the signal (the noise bound of the
fine mode needs it), with headroom so the other LEDs, which light other parts brighter, do not
clip. The meter reads the 99.5th percentile of the central quarter of the frame (where the rig
is aimed at the object), on the RAW photosites where the frame has a RAW (the sensor's own
full scale), else on the JPEG's brightest channel linearised. Exposure is linear in time, so
the wanted time is t x target / level; the camera's longest speed not above it is chosen (ISO
stays as set, low), and never longer than the LEDs can cover (exposure_check.py). A clipped
meter frame says only "too bright": it is retaken 3 stops shorter, twice at most.
"""

from __future__ import annotations

import io
import logging
import time
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from smartflash.core.config import Config
from smartflash.core.errors import RigError
from smartflash.core.exposure import parse_seconds, shutter_text
from smartflash.core.imagefiles import ROLE_JPEG, ROLE_RAW, file_role
from smartflash.pipeline.photometry.load import SENSOR_ROWS
from smartflash.rig.camera_api import Camera, CameraSettings
from smartflash.rig.exposure_check import led_on_s, longest_exposure_s, watchdog_limit_s
from smartflash.rig.leds import LedRing

log = logging.getLogger(__name__)

PERCENTILE = 99.5
CLIPPED = 0.98
RETRIES = 2
STOPS_DOWN_WHEN_CLIPPED = 3


class AutoExposureError(RigError):
    """The metering frame could not be read."""

    prefix = "Exposure: "


@dataclass(frozen=True)
class Meter:
    """One metering frame: the level of the object's bright end (fraction of full scale),
    the clipped share of the metered area, which file it was read from, and the whole
    frame's median level (what a response bracket is anchored on)."""

    level: float
    clipped: float
    file: str
    median: float = 0.0


def manual_exposure(config: Config, camera: Camera, source: str = "config",
                    note: str | None = None) -> dict[str, Any]:
    """The exposure record of session.json for the configured (or the camera's own) setting."""
    cam = config.camera
    shutter = cam.shutter_speed or (camera.summary().get("settings") or {}).get("shutter_speed")
    record: dict[str, Any] = {"shutter_speed": shutter,
                              "seconds": parse_seconds(shutter) if shutter else None,
                              "iso": cam.iso or None, "aperture": cam.aperture or None,
                              "source": source}
    if note:
        record["note"] = note
    return record


def _central(image: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    return image[h // 4:h - h // 4, w // 4:w - w // 4]


def _meter_raw(data: bytes, name: str) -> Meter:
    import rawpy

    try:
        with rawpy.imread(io.BytesIO(data)) as raw:
            bayer = raw.raw_image_visible.astype(np.float32)
            black = float(np.mean(raw.black_level_per_channel))
            white = float(raw.white_level)
    except (rawpy.LibRawError, OSError, ValueError) as err:
        raise AutoExposureError(f"metering frame {name}: not a RAW LibRaw can read ({err})",
                                fix="Check the camera's image format") from None
    fraction = (bayer - black) / max(white - black, 1.0)
    centre = _central(fraction)
    return Meter(float(np.percentile(centre, PERCENTILE)), float(np.mean(centre >= CLIPPED)),
                 name, float(np.median(fraction)))


def _meter_jpeg(data: bytes, name: str, lut: np.ndarray | None) -> Meter:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR | SENSOR_ROWS)
    if image is None:
        raise AutoExposureError(f"metering frame {name}: not a readable JPEG",
                                fix="Check the camera's image format")
    codes = _central(image).max(axis=2)
    if lut is None:
        v = np.arange(256) / 255.0
        lut = np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)
    else:
        lut = np.asarray(lut, np.float64) / 65535.0
    level = float(np.percentile(lut[codes], PERCENTILE))
    median = float(lut[int(np.median(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)))])
    return Meter(level, float(np.mean(codes >= round(CLIPPED * 255))), name, median)


def meter_frame(ring: LedRing, camera: Camera, led: int, settle_s: float,
                delete: bool = True, lut: np.ndarray | None = None) -> Meter:
    """Expose one frame under LED `led` and read its level (RAW preferred); the frame is
    deleted from the camera and not kept."""
    with ring.exposure(led):
        time.sleep(settle_s)
        files = camera.capture()
    if not files:
        raise AutoExposureError("metering frame: the camera reported no file")
    by_role = {file_role(f.name): f for f in files}
    chosen = by_role.get(ROLE_RAW) or by_role.get(ROLE_JPEG) or files[0]
    data = camera.download(chosen)
    if delete:
        for item in files:
            camera.delete(item)
    if file_role(chosen.name) == ROLE_RAW:
        return _meter_raw(data, chosen.name)
    return _meter_jpeg(data, chosen.name, lut)


def _pick(choices: list[str], wanted_s: float) -> tuple[str, float]:
    """The camera's longest speed not above `wanted_s` (its shortest if all are longer)."""
    timed = sorted((t, c) for c in choices if (t := parse_seconds(c)) is not None)
    if not timed:
        raise _not_manual(choices)
    fitting = [tc for tc in timed if tc[0] <= wanted_s * 1.0001]
    seconds, choice = fitting[-1] if fitting else timed[0]
    return choice, seconds


def _not_manual(choices: list[str]) -> AutoExposureError:
    """A camera in an automatic mode lists only "auto" (or "Bulb") as its shutter speed."""
    shown = ", ".join(choices[:6])
    return AutoExposureError(
        f"the camera's shutter speed (gphoto2 config 'shutterspeed') offers no timed speed "
        f"({shown}): it is not in manual exposure: set its mode dial to M",
        oled="Camera not in M: set its dial to M")


def shutter_choices(camera: Camera) -> list[str]:
    """The camera's timed shutter speeds; AutoExposureError naming the setting and the fix
    when it offers none (no gphoto2 'shutterspeed' widget, a read-only one, or only "auto":
    not in M)."""
    choices = camera.shutter_speeds()
    if choices and not any(parse_seconds(c) is not None for c in choices):
        raise _not_manual(choices)
    if not choices:
        raise AutoExposureError(
            "the camera offers no shutter-speed setting (gphoto2 config 'shutterspeed' "
            "missing or read-only), so it cannot be exposed automatically: set its mode "
            'dial to M (manual), or capture.auto_exposure = "off"',
            oled="Camera has no shutter setting: set its dial to M")
    return [c for c in choices if parse_seconds(c) is not None]


def follow_exposure(ring: LedRing, config: Config, seconds: float) -> None:
    """The watchdog's limit for an exposure of `seconds`: its LED on-time (settle + exposure
    + margin), never above what the LEDs take (exposure_check.py)."""
    cap = longest_exposure_s(config) + config.leds.settle_s + config.leds.on_margin_s
    ring.max_on_s = min(led_on_s(config, seconds) or cap, cap)


def auto_expose(ring: LedRing, camera: Camera, config: Config, led: int = 0,
                lut: np.ndarray | None = None) -> dict[str, Any]:
    """Meter under LED `led`, set the shutter and return session.json's exposure record.
    A camera that refuses the speed chosen keeps its manual exposure (source "camera", with
    a note saying so); one without a shutter setting is an AutoExposureError."""
    choices = shutter_choices(camera)
    current = config.camera.shutter_speed or (camera.summary().get("settings") or {}).get(
        "shutter_speed") or ""
    start_s = parse_seconds(current)
    if start_s is None:
        start_s = 1.0 / 60.0
        camera.configure(CameraSettings(shutter_speed=_pick(choices, start_s)[0]))
    longest = longest_exposure_s(config)
    settle = config.leds.settle_s
    shutter_s = start_s
    tries = []
    for _ in range(RETRIES + 1):
        meter = meter_frame(ring, camera, led, settle)
        tries.append({"shutter_s": round(shutter_s, 6), "level": round(meter.level, 4),
                      "clipped": round(meter.clipped, 5), "file": meter.file})
        if meter.clipped < 0.0005 or shutter_s <= min(parse_seconds(c) or 1 for c in choices):
            break
        shorter, shutter_s = _pick(choices, shutter_s / 2 ** STOPS_DOWN_WHEN_CLIPPED)
        camera.configure(CameraSettings(shutter_speed=shorter))
    target = config.capture.exposure_target
    wanted = shutter_s * target / max(meter.level, 1e-4)
    limited = wanted > longest
    choice, seconds = _pick(choices, min(wanted, longest) if longest > 0 else wanted)
    warnings = camera.configure(CameraSettings(shutter_speed=choice))
    metering = {"led": led, "percentile": PERCENTILE, "target": target, "tries": tries,
                "wanted_s": round(wanted, 6), "expected_level": round(
                    meter.level * seconds / shutter_s, 4),
                "limited_by_leds": limited, "longest_led_exposure_s": round(longest, 4)}
    if warnings:
        note = (f"auto-exposure: the camera refused shutter speed {choice} "
                f"({'; '.join(warnings)}); it keeps its manual exposure")
        log.warning("%s", note)
        record = manual_exposure(config, camera, "camera", note)
        record["metering"] = metering
        return record
    follow_exposure(ring, config, seconds)
    if limited:
        log.warning("auto-exposure: %s wanted, the LEDs cover %s at most: the object sits at "
                    "%.2f of full scale", shutter_text(wanted), shutter_text(longest),
                    metering["expected_level"])
    log.info("auto-exposure: %s (object at %.2f of full scale under LED %d at %s)",
             choice, meter.level, led, shutter_text(shutter_s))
    return {"shutter_speed": choice, "seconds": round(seconds, 6),
            "iso": config.camera.iso or None, "aperture": config.camera.aperture or None,
            "source": "auto", "metering": metering}


def calibrated_exposure(ring: LedRing, camera: Camera, config: Config,
                        record: dict[str, Any] | None, source: str | None) -> dict[str, Any]:
    """The exposure metered once per calibration (on the white card, capture.auto_exposure =
    "calibration"), set on the camera: session.json's record, source "calibration". Without
    one (`source` None: no calibration; or one without a metered card), or where the camera
    refuses it, the manual exposure with a note saying why."""
    shutter = (record or {}).get("shutter_speed")
    seconds = parse_seconds(shutter) if shutter else None
    if seconds is None:
        where = "there is no calibration" if source is None else f"{source} holds none"
        note = (f"auto-exposure: no metered exposure ({where}; the white card of a "
                "calibration sets it): the manual exposure is used")
        log.warning("%s", note)
        return _manual(ring, camera, config, note)
    warnings = camera.configure(CameraSettings(shutter_speed=shutter))
    if warnings:
        note = (f"auto-exposure: the camera refused the calibration's shutter speed "
                f"{shutter} ({'; '.join(warnings)}); it keeps its manual exposure")
        log.warning("%s", note)
        return manual_exposure(config, camera, "camera", note)
    follow_exposure(ring, config, seconds)
    log.info("exposure: %s, metered on the white card of %s", shutter, source)
    return {"shutter_speed": shutter, "seconds": round(seconds, 6),
            "iso": config.camera.iso or None, "aperture": config.camera.aperture or None,
            "source": "calibration", "calibration": source,
            **({"metering": record["metering"]} if "metering" in record else {})}


def exposure_for(ring: LedRing, camera: Camera, config: Config, mode: str,
                 wanted: bool, lut: np.ndarray | None = None,
                 calibration: tuple[dict[str, Any] | None, str | None] | None = None
                 ) -> dict[str, Any]:
    """session.json's exposure record for a capture in `mode`: auto-exposure when `wanted`
    (assembly.wants_auto_exposure), the calibration's metered exposure where
    capture.auto_exposure = "calibration" (`calibration`: its record and file name), else
    the configured setting, put back on the camera (an earlier auto-exposure may have
    changed it) with the watchdog's limit for it. The ring must be armed."""
    if wanted:
        return auto_expose(ring, camera, config, lut=lut)
    if config.capture.auto_exposure == "calibration":
        record, source = calibration or (None, None)
        return calibrated_exposure(ring, camera, config, record, source)
    return _manual(ring, camera, config)


def _manual(ring: LedRing, camera: Camera, config: Config,
            note: str | None = None) -> dict[str, Any]:
    """The configured exposure put back on the camera, with the watchdog's limit for it."""
    if config.camera.shutter_speed:
        camera.configure(CameraSettings(shutter_speed=config.camera.shutter_speed))
    ring.max_on_s = watchdog_limit_s(config)
    return manual_exposure(config, camera, note=note)

