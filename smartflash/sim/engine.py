"""The twin camera's image engine: what it makes of one exposure's sensor signal.

A DSLR records its raw photosites (raw channels of different sensitivity) and, for its JPEG,
white-balances them (clipping what white balance pushes past full scale), converts them to
sRGB and applies its picture style's tone curve: the sRGB transfer curve plus a contrast
S-curve whose strength depends on the camera, the style and the firmware. The solver may not
assume sRGB for such a JPEG (issue: 0.4 deg -> 3.4 deg on a sphere); it needs RAW or a
measured response curve.

Profiles (`TONE_PROFILES`, tone_profiles.py): real cameras' base curves measured from their
JPEGs (darktable's presets), and the analytic ones: "neutral" is the pure sRGB curve
(IEC 61966-2-1), "mild" and "standard" add the S-curve c(v) = v - k sin(2 pi v) / (2 pi) on
the sRGB-encoded value v (fixed black and white, monotonic for k < 1, slope 1 - k in the
shadows and highlights and 1 + k in the mid-tones: a smooth stand-in, not a fit to a camera).

A colour JPEG is developed from the Bayer mosaic, as in a camera: demosaiced (OpenCV's
edge-aware demosaic, not the bilinear one the solver's RAW reader uses), white-balanced,
clipped, tone-mapped. So its noise is the interpolated photosites' noise, not an independent
draw per pixel and channel.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from smartflash.sim.dng import RawFormat, mosaic, write_dng
from smartflash.sim.tone_profiles import TONE_PROFILES
from smartflash.sim.tone_profiles import profile as tone_profile

__all__ = ["TONE_PROFILES", "Development", "develop_frame", "jpeg_lut", "tone_curve"]
ENGINE_FORMATS = ("jpeg", "linear", "raw", "raw+jpeg")
_LUT_SIZE = 1 << 16


def tone_curve(linear: np.ndarray, profile: str) -> np.ndarray:
    """Encoded [0, 1] values of linear [0, 1] values under `profile`."""
    return tone_profile(profile).encode(linear)


def _strength(profile: str) -> None:
    """ValueError unless `profile` is a known tone profile."""
    tone_profile(profile)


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
        self.colour = len(shape) == 3
        # A colour JPEG is developed from the mosaic (files()); a grey one directly.
        self.demosaic_jpeg = "JPG" in want and self.colour
        self.save_dng = "DNG" in want
        self.cfa = np.empty((h, w), np.uint16) if self.save_dng or self.demosaic_jpeg \
            else None
        self.jpeg = np.empty(shape, np.uint8) if "JPG" in want else None
        self.linear = np.empty(shape, np.uint16) if "PNG" in want else None

    def band(self, top: int, signal: np.ndarray) -> None:
        """Develop rows top:top+len(signal) of the camera signal ([0, 1], 1 = full well; raw
        channel sensitivities included for colour)."""
        rows = slice(top, top + signal.shape[0])
        if self.cfa is not None:
            rgb = signal if signal.ndim == 3 else np.repeat(signal[..., None], 3, axis=2)
            self.cfa[rows] = mosaic(rgb, self.raw)
        if (self.jpeg is None or self.demosaic_jpeg) and self.linear is None:
            return
        balanced = signal / np.asarray(self.raw.sensitivity, np.float32) if signal.ndim == 3 \
            else signal                      # the camera's as-shot white balance
        codes = np.round(np.clip(balanced, 0.0, 1.0) * (_LUT_SIZE - 1)).astype(np.uint16)
        if self.jpeg is not None and not self.demosaic_jpeg:
            self.jpeg[rows] = jpeg_lut(self.profile)[codes]
        if self.linear is not None:
            self.linear[rows] = codes

    def _develop_jpeg(self) -> None:
        """The camera's JPEG pipeline on the whole mosaic: demosaic, white balance, tone."""
        raw = self.raw
        signal = cv2.demosaicing(self.cfa, cv2.COLOR_BayerBG2BGR_EA).astype(np.float32)
        signal -= np.float32(raw.black)
        scale = np.float32(_LUT_SIZE - 1) / np.float32(raw.white - raw.black)
        wb = scale / np.asarray(raw.sensitivity[::-1], np.float32)   # BGR order
        signal *= wb
        np.clip(signal, 0.0, _LUT_SIZE - 1, out=signal)
        codes = np.rint(signal).astype(np.uint16)[..., ::-1]          # back to RGB
        self.jpeg[...] = jpeg_lut(self.profile)[codes]

    def files(self, encode_samples, quality: int) -> list[tuple[str, bytes]]:
        """(extension, bytes) of each file, RAW first."""
        out = []
        if self.demosaic_jpeg:
            self._develop_jpeg()
        if self.save_dng:
            out.append(("DNG", write_dng(self.cfa, self.raw)))
        if self.jpeg is not None:
            out.append(("JPG", encode_samples(self.jpeg, quality)))
        if self.linear is not None:
            out.append(("PNG", encode_samples(self.linear, quality)))
        return out


def develop_frame(luminance: np.ndarray, sensor, exposure, rng: np.random.Generator | None,
                  image_format: str, profile: str, raw: RawFormat,
                  encode_samples, quality: int = 95) -> list[tuple[str, bytes]]:
    """One whole frame through the raw channel sensitivities, `sensor` (camera_model.Sensor at
    `exposure`, noise from `rng`) and the engine: (extension, bytes) of each file."""
    rgb = luminance if luminance.ndim == 3 else np.repeat(luminance[..., None], 3, axis=2)
    signal = sensor.expose(rgb * np.asarray(raw.sensitivity, np.float32), exposure, rng=rng)
    development = Development(signal.shape, image_format, profile, raw)
    development.band(0, signal)
    return development.files(encode_samples, quality)
