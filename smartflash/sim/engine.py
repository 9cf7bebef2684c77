"""The twin camera's image engine: what it makes of one exposure's sensor signal.

A DSLR records its raw photosites (raw channels of different sensitivity) and, for its JPEG,
white-balances them (clipping what white balance pushes past full scale), converts them to
sRGB and applies its picture style's tone curve: the sRGB transfer curve plus a contrast
S-curve whose strength depends on the camera, the style and the firmware. The solver may not
assume sRGB for such a JPEG (issue: 0.4 deg -> 3.4 deg on a sphere); it needs RAW or a
measured response curve.

Profiles (`TONE_PROFILES`): "neutral" is the pure sRGB curve (IEC 61966-2-1), "mild" and
"standard" add the S-curve c(v) = v - k sin(2 pi v) / (2 pi) on the sRGB-encoded value v
(fixed black and white, monotonic for k < 1, slope 1 - k in the shadows and highlights and
1 + k in the mid-tones, as a contrast-raising picture style; Canon publishes no curve, so this
is a smooth stand-in of comparable strength, not a fit to a camera). The same curve acts on
every channel, as a camera's JPEG engine does.
"""

from __future__ import annotations

import functools

import numpy as np

from smartflash.sim.camera_model import srgb_encode
from smartflash.sim.dng import RawFormat, mosaic, write_dng

TONE_PROFILES = {"neutral": 0.0, "mild": 0.12, "standard": 0.3}
ENGINE_FORMATS = ("jpeg", "linear", "raw", "raw+jpeg")
_LUT_SIZE = 1 << 16


def tone_curve(linear: np.ndarray, profile: str) -> np.ndarray:
    """Encoded [0, 1] values of linear [0, 1] values under `profile`."""
    strength = _strength(profile)
    v = srgb_encode(linear).astype(np.float64)
    return v - strength * np.sin(2 * np.pi * v) / (2 * np.pi)


def _strength(profile: str) -> float:
    try:
        return TONE_PROFILES[profile]
    except KeyError:
        raise ValueError(f"tone profile must be one of {', '.join(TONE_PROFILES)}, "
                         f"got {profile!r}") from None


@functools.cache
def jpeg_lut(profile: str) -> np.ndarray:
    """8-bit code of each 16-bit linear level under `profile`, as a JPEG engine tabulates."""
    levels = np.arange(_LUT_SIZE) / (_LUT_SIZE - 1)
    return np.round(tone_curve(levels, profile) * 255.0).astype(np.uint8)


def files_of(image_format: str) -> tuple[str, ...]:
    """The files one exposure makes in `image_format`, by extension (RAW first, as Canon)."""
    return {"jpeg": ("JPG",), "linear": ("PNG",), "raw": ("DNG",),
            "raw+jpeg": ("DNG", "JPG")}[image_format]


class Development:
    """One exposure developed band by band into the files of `image_format`."""

    def __init__(self, shape: tuple[int, ...], image_format: str, profile: str,
                 raw: RawFormat) -> None:
        if image_format not in ENGINE_FORMATS:
            raise ValueError(f"image format must be one of {ENGINE_FORMATS}, "
                             f"got {image_format!r}")
        _strength(profile)
        self.image_format, self.profile, self.raw = image_format, profile, raw
        h, w = shape[:2]
        want = files_of(image_format)
        self.cfa = np.empty((h, w), np.uint16) if "DNG" in want else None
        self.jpeg = np.empty(shape, np.uint8) if "JPG" in want else None
        self.linear = np.empty(shape, np.uint16) if "PNG" in want else None

    def band(self, top: int, signal: np.ndarray) -> None:
        """Develop rows top:top+len(signal) of the camera signal ([0, 1], 1 = full well; raw
        channel sensitivities included for colour)."""
        rows = slice(top, top + signal.shape[0])
        if self.cfa is not None:
            rgb = signal if signal.ndim == 3 else np.repeat(signal[..., None], 3, axis=2)
            self.cfa[rows] = mosaic(rgb, self.raw)
        if self.jpeg is None and self.linear is None:
            return
        balanced = signal / np.asarray(self.raw.sensitivity, np.float32) if signal.ndim == 3 \
            else signal                      # the camera's as-shot white balance
        codes = np.round(np.clip(balanced, 0.0, 1.0) * (_LUT_SIZE - 1)).astype(np.uint16)
        if self.jpeg is not None:
            self.jpeg[rows] = jpeg_lut(self.profile)[codes]
        if self.linear is not None:
            self.linear[rows] = codes

    def files(self, encode_samples, quality: int) -> list[tuple[str, bytes]]:
        """(extension, bytes) of each file, RAW first."""
        out = []
        if self.cfa is not None:
            out.append(("DNG", write_dng(self.cfa, self.raw)))
        if self.jpeg is not None:
            out.append(("JPG", encode_samples(self.jpeg, quality)))
        if self.linear is not None:
            out.append(("PNG", encode_samples(self.linear, quality)))
        return out
