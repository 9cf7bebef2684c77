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

import numpy as np

from smartflash.pipeline.calibration.images import read_linear

DARK_LEVEL = 0.1        # an LED frame whose bright end stays below this is "nearly black"
LIT_SHARE = 0.25        # pixels lit to at least this share of the LED frame's bright end


@dataclass(frozen=True)
class LightMeasure:
    """The first LED frame against the ambient frame."""

    led_level: float      # 99th percentile of (LED - ambient), fraction of full scale
    led_to_room: float    # LED light over room light on the lit pixels (inf: a dark room)

    def warnings(self, min_led_to_room: float) -> list[str]:
        """Short lines for the OLED and the log; empty when the light is fine."""
        out = []
        if self.led_level < DARK_LEVEL:
            out.append(f"LED frames nearly black ({100 * self.led_level:.0f} % of full "
                       "scale): lengthen the exposure or fit brighter LEDs")
        if self.led_to_room < min_led_to_room:
            out.append(f"dim the room: LED light is {self.led_to_room:.1f}x the room light")
        return out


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
    """LightMeasure of two image files (JPEG through the inverse sRGB curve, 16-bit linear)."""
    return measure(read_linear(ambient), read_linear(lit))
