"""Reading calibration frames: grey 8-bit for detection, linear float for spot photometry.

Linearisation follows DESIGN.md: 8-bit JPEG/PNG through the inverse of the camera's measured
response curve where the calibration has one, else the inverse sRGB curve (IEC 61966-2-1);
16-bit PNG/TIFF read as already linear.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.image_read import read_image

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


def _read(path: Path) -> np.ndarray:
    image = read_image(path, cv2.IMREAD_UNCHANGED, CalibrationError)
    if image.ndim == 3:
        image = cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2GRAY)
    return image


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """Inverse sRGB transfer function on values in [0, 1]."""
    v = np.asarray(values, dtype=np.float32)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)


_SRGB_LUT = srgb_to_linear(np.arange(256) / 255.0)


def read_linear(path: str | os.PathLike[str], lut: np.ndarray | None = None) -> np.ndarray:
    """Grey linear intensity in [0, 1] (float32, H x W); 8-bit codes through `lut` (256
    uint16: the camera's measured response, response.py) where given, else inverse sRGB."""
    image = _read(Path(path))
    if image.dtype == np.uint8:
        if lut is not None:
            return (np.asarray(lut, np.float32) / np.float32(65535.0))[image]
        return _SRGB_LUT[image]
    if image.dtype == np.uint16:
        return (image / 65535.0).astype(np.float32)
    return image.astype(np.float32)


def read_grey8(path: str | os.PathLike[str]) -> np.ndarray:
    """Grey 8-bit image for marker detection (16-bit linear is sRGB-encoded first)."""
    image = _read(Path(path))
    if image.dtype == np.uint8:
        return image
    linear = np.clip(read_linear(path), 0.0, 1.0)
    encoded = np.where(linear <= 0.0031308, 12.92 * linear,
                       1.055 * linear ** (1 / 2.4) - 0.055)
    return np.round(encoded * 255).astype(np.uint8)


def find_frame(folder: Path, stem: str) -> Path:
    """The single image named `stem` + any image suffix (any case) in `folder`."""
    hits = [p for p in folder.iterdir()
            if p.stem == stem and p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    if not hits:
        raise CalibrationError(f"{folder}: no image named {stem}.* (jpg/png/tif)")
    if len(hits) > 1:
        raise CalibrationError(f"{folder}: several images named {stem}.*: "
                               f"{', '.join(sorted(p.name for p in hits))}")
    return hits[0]


def list_images(folder: Path) -> list[Path]:
    """All images in `folder`, sorted by name."""
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: not a folder")
    return sorted(p for p in folder.iterdir()
                  if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
