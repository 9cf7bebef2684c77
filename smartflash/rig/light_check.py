"""How bright the LEDs are against the room, measured from a capture's first two frames.

After ambient subtraction the room's light is gone from the signal but not from its noise,
and anything that changes between frames (mains flicker, daylight, a person moving) stays in:
an error of a fraction d of the room light becomes an error d / ratio of the LED signal. So
the capture measures, on the pixels the first LED lights, the LED-to-room ratio
sum(LED - ambient) / sum(ambient), and the LED frame's level (the 99th percentile of
LED - ambient, as a fraction of full scale), and warns when the room is too bright or the
frames are nearly black (the LEDs too weak for the exposure).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from smartflash.core.errors import RigError, SmartFlashError
from smartflash.core.imagefiles import RAW_SUFFIXES
from smartflash.pipeline.calibration.images import read_linear, srgb_to_linear
from smartflash.pipeline.image_read import read_image
from smartflash.pipeline.photometry.load import SENSOR_ROWS
from smartflash.pipeline.photometry.raw import FULL_SCALE as RAW_FULL_SCALE
from smartflash.pipeline.photometry.raw import decode_raw

DARK_LEVEL = 0.1        # an LED frame whose bright end stays below this is "nearly black"
LIT_SHARE = 0.25        # pixels lit to at least this share of the LED frame's bright end
REDUCE = 4              # measured on a quarter-size decode: a full 18 MP frame is not needed
# RAW first: linear in the light whatever the camera's tone curve (a JPEG is read through
# inverse sRGB, which a camera's own curve can put a factor of 3 off the LED-to-room ratio)
MEASURABLE = (*sorted(RAW_SUFFIXES), ".jpg", ".jpeg", ".png", ".tif", ".tiff")


class LightCheckError(RigError, ValueError):
    """A frame to measure cannot be read."""


@dataclass(frozen=True)
class LightMeasure:
    """The first LED frame against the ambient frame."""

    led_level: float      # 99th percentile of (LED - ambient), fraction of full scale
    led_to_room: float    # LED light over room light on the lit pixels (inf: a dark room)

    def warnings(self, min_led_to_room: float) -> list[str]:
        """Short lines for the OLED and the log; empty when the light is fine."""
        out = []
        if self.led_level < DARK_LEVEL:
            out.append(f"LED frames nearly black ({100 * self.led_level:.2g} % of full "
                       "scale): lengthen the exposure or fit brighter LEDs")
        if self.led_to_room < min_led_to_room:
            out.append(f"dim the room: LED light is {self.led_to_room:.1f}x the room light")
        return out

    def short(self, min_led_to_room: float) -> str:
        """The first warning in at most 10 characters (a result page's row); "" when fine."""
        if self.led_level < DARK_LEVEL:
            return "LEDs dark"
        return f"room {self.led_to_room:.1f}x" if self.led_to_room < min_led_to_room else ""

    def oled_rows(self, min_led_to_room: float) -> list[str]:
        """The first warning in two rows of at most 21 characters; empty when fine."""
        if self.led_level < DARK_LEVEL:
            return ["LED frames too dark", f"({100 * self.led_level:.1g}%): expose longer"]
        if self.led_to_room < min_led_to_room:
            return ["Dim the room: LED", f"light {self.led_to_room:.1f}x the room"]
        return []


def _read(path: Path) -> np.ndarray:
    """Linear grey at 1/REDUCE size (RAW decoded linearly, JPEG decoded reduced, others
    subsampled)."""
    if path.suffix.lower() in RAW_SUFFIXES:
        try:
            grey = decode_raw(path, REDUCE, (1.0, 1.0, 1.0)).grey
        except SmartFlashError as err:
            raise LightCheckError(str(err)) from None
        return grey.astype(np.float32) / np.float32(RAW_FULL_SCALE)
    if path.suffix.lower() in (".jpg", ".jpeg"):
        codes = read_image(path, cv2.IMREAD_REDUCED_GRAYSCALE_4 | SENSOR_ROWS,
                           LightCheckError, "JPEG")
        return srgb_to_linear(codes / 255.0)
    return read_linear(path)[::REDUCE, ::REDUCE]


def measure(ambient: np.ndarray, lit: np.ndarray) -> LightMeasure:
    """LightMeasure of two linear grey frames (H x W, fraction of full scale)."""
    if ambient.shape != lit.shape:
        raise ValueError(f"frames differ in size: {ambient.shape} and {lit.shape}")
    diff = lit.astype(np.float32) - ambient.astype(np.float32)
    level = float(np.percentile(diff, 99.0))
    if level <= 0:
        return LightMeasure(max(level, 0.0), 0.0)
    lit_px = diff > LIT_SHARE * level
    room = float(np.sum(ambient[lit_px], dtype=np.float64))
    led = float(np.sum(diff[lit_px], dtype=np.float64))
    return LightMeasure(level, led / room if room > 0 else math.inf)


def measure_files(ambient: str | os.PathLike[str], lit: str | os.PathLike[str]) -> LightMeasure:
    """LightMeasure of two image files (RAW linear, JPEG through the inverse sRGB curve,
    16-bit linear)."""
    return measure(_read(Path(ambient)), _read(Path(lit)))
