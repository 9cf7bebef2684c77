"""Decode one image into linear intensities (DESIGN.md "Conventions").

8-bit JPEG/PNG/TIFF pass through the inverse sRGB curve (IEC 61966-2-1) by a look-up table;
16-bit PNG/TIFF are already linear; float TIFF is linear in [0, 1]; camera RAW (CR2, DNG, ...)
is demosaiced linearly by LibRaw (rawpy) with gamma (1, 1), no auto-brightening, 16 bits.
Everything is handed on as linear uint16 BGR (65535 = full scale), which halves the memory of
float32 and converts to float per tile. JPEG previews use libjpeg's own DCT scaling
(IMREAD_REDUCED_*), which decodes 1/2, 1/4, 1/8 size several times faster than full size.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from smartflash.pipeline.photometry.errors import SolveInputError

FULL_SCALE = 65535
RAW_SUFFIXES = frozenset({".cr2", ".cr3", ".dng", ".nef", ".arw", ".orf", ".rw2", ".raf"})
IMAGE_SUFFIXES = frozenset({".jpg", ".jpeg", ".png", ".tif", ".tiff"}) | RAW_SUFFIXES
JPEG_SUFFIXES = frozenset({".jpg", ".jpeg"})
_REDUCED = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
            8: cv2.IMREAD_REDUCED_COLOR_8}
# Rec. 709 / sRGB luminance of linear values, in OpenCV's BGR channel order.
LUMA_BGR = np.array([[0.0722, 0.7152, 0.2126]])


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """Inverse sRGB transfer curve (IEC 61966-2-1) of values in [0, 1]."""
    v = np.asarray(values, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


SRGB_LUT16 = np.round(srgb_to_linear(np.arange(256) / 255.0) * FULL_SCALE).astype(np.uint16)


@dataclass
class Decoded:
    """One decoded image: `code` is the file's own pixel values (BGR), `linear` what they mean.

    For 8-bit files `linear` is None and is made band by band with `linear_band` (the full-size
    uint16 copy would cost 108 MB at 18 MP); `full_code` is the code value of saturation.
    """

    path: Path
    code: np.ndarray
    full_code: int
    is_srgb: bool

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.code.shape[0]), int(self.code.shape[1])

    def linear_band(self, r0: int, r1: int) -> np.ndarray:
        """Linear uint16 BGR rows r0:r1."""
        band = self.code[r0:r1]
        return cv2.LUT(band, SRGB_LUT16) if self.is_srgb else band

    def saturated_band(self, r0: int, r1: int, level: float) -> np.ndarray:
        """Boolean rows r0:r1: any channel at or above `level` x full code value."""
        limit = max(1, int(np.ceil(level * self.full_code)))
        below = cv2.inRange(self.code[r0:r1], (0, 0, 0), (limit - 1,) * 3)
        return below == 0


def _decode_raw(path: Path, scale: int) -> np.ndarray:
    import rawpy  # imported lazily: LibRaw is only needed for RAW files

    try:
        with rawpy.imread(str(path)) as raw:
            rgb = raw.postprocess(gamma=(1, 1), no_auto_bright=True, output_bps=16,
                                  use_camera_wb=True, half_size=scale >= 2,
                                  demosaic_algorithm=rawpy.DemosaicAlgorithm.LINEAR)
    except (rawpy.LibRawError, OSError, ValueError) as err:
        raise SolveInputError(f"{path}: not a readable RAW image ({err})") from None
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    rest = scale // 2 if scale >= 2 else 1
    return _shrink(bgr, rest)


def _shrink(image: np.ndarray, factor: int) -> np.ndarray:
    if factor <= 1:
        return image
    h, w = image.shape[:2]
    return cv2.resize(image, (max(1, w // factor), max(1, h // factor)),
                      interpolation=cv2.INTER_AREA)


def _check_jpeg_complete(path: Path, data: np.ndarray) -> None:
    """libjpeg decodes a truncated JPEG with only a warning: require the end-of-image marker.

    Trailing padding after the marker (zeros or 0xFF, as some cameras and the virtual camera
    write) is allowed.
    """
    tail = bytes(data[-65536:]).rstrip(b"\x00").rstrip(b"\xff")
    if not tail.endswith(b"\xff\xd9"):
        raise SolveInputError(f"{path}: truncated JPEG (no end-of-image marker)")


def decode_image(path: str | Path, scale: int = 1) -> Decoded:
    """Decode `path` at 1/`scale` size (scale in 1, 2, 4, 8) into BGR code values."""
    path = Path(path)
    if scale not in (1, 2, 4, 8):
        raise ValueError(f"preview scale must be 1, 2, 4 or 8, got {scale}")
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise SolveInputError(f"{path}: unsupported image type {path.suffix!r}")
    if suffix in RAW_SUFFIXES:
        if not path.is_file():
            raise SolveInputError(f"{path}: file not found")
        code = _decode_raw(path, scale)
        return Decoded(path, code, FULL_SCALE, is_srgb=False)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise SolveInputError(f"{path}: cannot read ({err.strerror or err})") from None
    if data.size == 0:
        raise SolveInputError(f"{path}: empty file")
    if suffix in JPEG_SUFFIXES:
        _check_jpeg_complete(path, data)
        flag = _REDUCED.get(scale, cv2.IMREAD_COLOR)
        code = cv2.imdecode(data, flag)
        rest = 1
    else:
        code = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        rest = scale
    if code is None or code.size == 0:
        raise SolveInputError(f"{path}: corrupt or unreadable image")
    code = _to_bgr(path, code)
    code = _shrink(code, rest)
    if code.dtype == np.uint8:
        return Decoded(path, code, 255, is_srgb=True)
    if code.dtype == np.uint16:
        return Decoded(path, code, FULL_SCALE, is_srgb=False)
    if code.dtype == np.float32:
        if not np.all(np.isfinite(code)):
            raise SolveInputError(f"{path}: float image contains NaN or infinity")
        scaled = np.round(np.clip(code, 0.0, 1.0) * FULL_SCALE).astype(np.uint16)
        return Decoded(path, scaled, FULL_SCALE, is_srgb=False)
    raise SolveInputError(f"{path}: unsupported pixel type {code.dtype}")


def _to_bgr(path: Path, image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 4:
        return np.ascontiguousarray(image[..., :3])
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    raise SolveInputError(f"{path}: unsupported channel layout {image.shape}")


def luminance16(linear_bgr: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Linear luminance (Rec. 709 weights) of linear uint16 BGR, as uint16."""
    return cv2.transform(linear_bgr, LUMA_BGR, dst=out)
