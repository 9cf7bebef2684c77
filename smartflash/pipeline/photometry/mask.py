"""Solve masks: read a given one, or make one from the lit-minus-ambient images.

The automatic mask keeps pixels whose brightest sample over all lights exceeds `fraction` of
the frame's 99th percentile of that maximum (a dark or distant background never gets bright
under any LED), then opens and closes with a disc about 1/200 of the image size to drop specks
and fill pin-holes, and optionally keeps only the largest connected component.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from smartflash.core.safe_read import read_regular
from smartflash.pipeline.decode_guard import check_header, is_jpeg
from smartflash.pipeline.image_read import imdecode
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.stack import Stack

AUTO_MODES = ("threshold", "largest", "none")
JPEG_HALF = 128  # a JPEG mask marks its pixels from half of full code: it keeps no exact zero


def decode_mask(path: str | Path) -> np.ndarray:
    """The mask file's pixels as booleans (non-zero = solve; a JPEG's from half its full code)
    at the file's own size; fit_mask then sizes it for the images. Apart, so that it can run
    while the images decode (an 18 MP mask PNG takes 0.1-0.15 s)."""
    path = Path(path)
    data = read_regular(path, SolveInputError, "mask file")
    if data.size:
        check_header(path, data, SolveInputError)
    if not data.size:
        raise SolveInputError(f"{path}: corrupt or unreadable mask image")
    image = imdecode(path, data, cv2.IMREAD_UNCHANGED, SolveInputError, "mask image")[0]
    mask = _solve_pixels(image, lossy=is_jpeg(data))
    if not mask.any():
        raise SolveInputError(f"{path}: mask is empty (no non-zero pixel)")
    return mask


def _solve_pixels(image: np.ndarray, lossy: bool = False) -> np.ndarray:
    """The pixels a mask image marks: non-zero ones, or of a `lossy` one (JPEG: its black is
    0-3 codes of ringing) those from half its full code; of an image with transparency (alpha
    below full somewhere, as a cut-out exported from an editor) the ones not fully
    transparent. A fully opaque alpha channel says nothing: a white-on-black mask saved
    with one would otherwise mark every pixel."""
    if lossy:
        return (image if image.ndim == 2 else image[..., :3].max(axis=2)) >= JPEG_HALF
    if image.ndim == 2:
        return image != 0
    if image.shape[2] == 4:
        alpha = image[..., 3]
        if alpha.min() < np.iinfo(image.dtype).max:
            return alpha != 0
        image = image[..., :3]
    return image.any(axis=2)


def fit_mask(mask: np.ndarray, path: str | Path, shape: tuple[int, int]) -> np.ndarray:
    """`mask` (decode_mask's) at the images' `shape` (H, W): as it is, or reduced where it is
    an integer multiple of it; SolveInputError naming `path` otherwise."""
    h, w = shape
    mh, mw = mask.shape
    if (mh, mw) == (h, w):
        return mask
    if mh % h or mw % w or mh // h != mw // w:
        raise SolveInputError(f"{path}: mask size {mw}x{mh} does not match the images' "
                              f"{w}x{h}")
    mask = cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    if not mask.any():
        raise SolveInputError(f"{path}: mask is empty (no non-zero pixel)")
    return mask


def brightest(stack: Stack) -> np.ndarray:
    """Per-pixel maximum luminance over the images (uint16): the loader's, else computed in
    bands."""
    if stack.peak is not None:
        return stack.peak
    out = np.empty(stack.shape, np.uint16)
    for i in range(stack.band_count):
        r0, r1 = stack.rows(i)
        np.max(stack.band(i), axis=0, out=out[r0:r1])
    return out


def auto_mask(stack: Stack, mode: str = "threshold", fraction: float = 0.1) -> np.ndarray:
    """Automatic mask from the images (mode "threshold", "largest" or "none" = every pixel)."""
    if mode not in AUTO_MODES:
        raise ValueError(f"unknown mask mode {mode!r}; choose from {', '.join(AUTO_MODES)}")
    h, w = stack.shape
    if mode == "none":
        return np.ones((h, w), bool)
    peak = brightest(stack)
    level = fraction * float(np.percentile(peak[::4, ::4], 99))
    mask = (peak > max(level, 1.0)).astype(np.uint8)
    del peak
    # Morphology at <= 1000 px on the short side: the same shapes, a fraction of the time.
    shrink = max(1, min(h, w) // 1000)
    small = (cv2.resize(mask, (w // shrink, h // shrink), interpolation=cv2.INTER_AREA)
             if shrink > 1 else mask)
    radius = max(1, round(min(small.shape) / 200))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    small = cv2.morphologyEx(small, cv2.MORPH_OPEN, disc)
    small = cv2.morphologyEx(small, cv2.MORPH_CLOSE, disc)
    if shrink > 1:
        cleaned = cv2.resize(small * np.uint8(255), (w, h), interpolation=cv2.INTER_LINEAR)
        mask = (cleaned >= 128).astype(np.uint8)
    else:
        mask = small
    if mode == "largest":
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if count > 1:
            keep = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            mask = (labels == keep).astype(np.uint8)
    if not mask.any():
        raise SolveInputError(f"{stack.paths[0].parent}: automatic mask is empty "
                              "(images too dark); give --mask")
    return mask.astype(bool)
