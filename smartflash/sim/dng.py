"""The twin's camera RAW: a Bayer DNG as a camera's raw converter (LibRaw) reads it.

A real sensor records one colour per photosite through its colour filter array (RGGB on
Canon), with a black-level offset and a 14-bit ADC whose white level lies below 2^14; the
channels' sensitivities differ (green most), which is why a raw converter multiplies red and
blue by the white balance. The file is a single-IFD DNG (Adobe DNG Specification 1.4):
uncompressed uint16 CFA data (PhotometricInterpretation 32803), CFARepeatPatternDim /
CFAPattern, BlackLevel, WhiteLevel, ColorMatrix1 (XYZ -> camera, D65), AsShotNeutral and
CalibrationIlluminant1, written with tifffile (tags checked against LibRaw in
PLATFORM-NOTES.md "RAW files without a camera").
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

# sRGB (D65) linear -> XYZ, IEC 61966-2-1.
SRGB_TO_XYZ = np.array([[0.4124, 0.3576, 0.1805],
                        [0.2126, 0.7152, 0.0722],
                        [0.0193, 0.1192, 0.9505]])
_CFA_RGGB = bytes([0, 1, 1, 2])
_D65 = 21  # EXIF LightSource code of D65


@dataclass(frozen=True)
class RawFormat:
    """A camera's raw encoding: black and white level (ADC codes of 14 bits in 16) and the
    raw channels' sensitivities relative to green under the scene's white light (so the
    as-shot white balance multipliers are their inverses). Defaults are of the order of an
    EOS 1200D's (black 2048, white about 13600, as-shot red about 2x and blue 1.5x)."""

    black: int = 2048
    white: int = 13584
    sensitivity: tuple[float, float, float] = (0.5, 1.0, 0.67)   # R, G, B

    @property
    def as_shot_neutral(self) -> tuple[float, float, float]:
        """Camera raw values of a neutral (white) object, green = 1 (DNG AsShotNeutral)."""
        return tuple(s / self.sensitivity[1] for s in self.sensitivity)

    def camera_signal(self, rgb: np.ndarray) -> np.ndarray:
        """Linear scene RGB -> what each raw channel's photosites collect (before clipping)."""
        return rgb * np.asarray(self.sensitivity, dtype=np.float32)

    def color_matrix(self) -> np.ndarray:
        """XYZ (D65) -> camera raw for a camera whose raw channels are the sRGB primaries
        scaled by `sensitivity` (DNG ColorMatrix1)."""
        return np.diag(self.sensitivity) @ np.linalg.inv(SRGB_TO_XYZ)


def mosaic(signal: np.ndarray, fmt: RawFormat) -> np.ndarray:
    """RGGB Bayer mosaic (H, W) uint16 of a camera signal (H, W, 3) in [0, 1] (1 = full
    well): black + signal x (white - black), one colour per photosite."""
    h, w = signal.shape[:2]
    cfa = np.empty((h, w), np.float32)
    cfa[0::2, 0::2] = signal[0::2, 0::2, 0]
    cfa[0::2, 1::2] = signal[0::2, 1::2, 1]
    cfa[1::2, 0::2] = signal[1::2, 0::2, 1]
    cfa[1::2, 1::2] = signal[1::2, 1::2, 2]
    np.clip(cfa, 0.0, 1.0, out=cfa)
    cfa *= np.float32(fmt.white - fmt.black)
    cfa += np.float32(fmt.black)
    return np.rint(cfa).astype(np.uint16)


def _srational(values: np.ndarray, denominator: int = 10000) -> list[int]:
    out: list[int] = []
    for value in np.ravel(values):
        frac = Fraction(float(value)).limit_denominator(denominator)
        out += [frac.numerator, frac.denominator]
    return out


def write_dng(cfa: np.ndarray, fmt: RawFormat, model: str = "Smart Flash twin") -> bytes:
    """DNG bytes of an RGGB mosaic `cfa` (H, W) uint16."""
    import tifffile  # the twin's dependency only (extra "sim")

    if cfa.dtype != np.uint16 or cfa.ndim != 2 or cfa.shape[0] % 2 or cfa.shape[1] % 2:
        raise ValueError(f"need an even-sized 2-D uint16 mosaic, got {cfa.dtype} {cfa.shape}")
    name = model.encode("ascii") + b"\x00"
    tags = [
        (50706, "B", 4, (1, 4, 0, 0), True),                          # DNGVersion
        (50708, "s", len(name), name, True),                          # UniqueCameraModel
        (33421, "H", 2, (2, 2), True),                                # CFARepeatPatternDim
        (33422, "B", 4, _CFA_RGGB, True),                             # CFAPattern
        (50714, "H", 1, (fmt.black,), True),                          # BlackLevel
        (50717, "H", 1, (fmt.white,), True),                          # WhiteLevel
        (50721, "2i", 9, _srational(fmt.color_matrix()), True),   # ColorMatrix1
        (50728, "2I", 3, _srational(np.asarray(fmt.as_shot_neutral)), True),  # AsShotNeutral
        (50778, "H", 1, (_D65,), True),                               # CalibrationIlluminant1
    ]
    buffer = io.BytesIO()
    tifffile.imwrite(buffer, cfa, photometric=32803, bitspersample=16,
                     extratags=tags, software="smartflash twin")
    return buffer.getvalue()
