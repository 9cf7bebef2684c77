"""The RTI export folder: one JPEG per light and the .lp file that names them, and the PTM.

RTIBuilder and Relight read JPEGs, not a camera's RAW files, and expect one image per light
direction. Each light's frames are decoded linearly as the solver decodes them (load.py: RAW
through LibRaw, JPEG through the inverse of the camera's curve), averaged, the ambient
(all-LEDs-off) frames' mean subtracted, and encoded with the sRGB curve at one exposure for
all lights (white = the brightest light's 99.9th percentile x 1.1, recorded), so the images
keep the lights' relative brightness as the RTI fit needs. Full-resolution brightness comes
from the decode's luma, colour from its half-resolution chroma (what a JPEG stores anyway).
`rti/lights.lp` names the images relative to itself (RTIBuilder's and Relight's light file:
the count, then "file lx ly lz" with unit directions, x right, y up, z toward the camera).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from smartflash.core.imagefiles import PREVIEW_PREFERENCE, SOLVE_PREFERENCE
from smartflash.pipeline.formats import ptm as ptm_fit
from smartflash.pipeline.formats.output import Product
from smartflash.pipeline.formats.source import FormatsError, Maps
from smartflash.pipeline.photometry.dataset import read_folder
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.load import (
    DEFAULT_OPTIONS,
    LUMA_BGR,
    DecodeOptions,
    decode_image,
)

JPEG_QUALITY = 95
FULL = 65535.0


@dataclass
class RtiFrames:
    """One sRGB image (H, W, 3 uint8 RGB) per light, their unit directions and the linear
    value shown as white."""

    images: np.ndarray
    lights: np.ndarray
    white: float


def _linear_rgb(path: Path, scale: int, size: tuple[int, int],
                options: DecodeOptions) -> np.ndarray:
    """A frame decoded linearly as (h, w, 3) float32 RGB in [0, 1] at `size` (w, h)."""
    decoded = decode_image(path, scale, options)
    colour = decoded.linear(decoded.colour).astype(np.float32) / np.float32(FULL)
    if size[0] <= colour.shape[1]:
        return cv2.resize(colour, size, interpolation=cv2.INTER_AREA)[..., ::-1]
    grey = decoded.linear(decoded.grey).astype(np.float32) / np.float32(FULL)
    grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    up = cv2.resize(colour, size, interpolation=cv2.INTER_LINEAR)
    y = cv2.transform(up, LUMA_BGR.astype(np.float32))
    up *= (grey / np.maximum(y, 1e-5))[..., None]
    return up[..., ::-1]


def _mean(paths: list[Path], scale: int, size: tuple[int, int],
          options: DecodeOptions) -> np.ndarray:
    total = np.zeros((size[1], size[0], 3), np.float32)
    for path in paths:
        total += _linear_rgb(path, scale, size, options)
    return total / np.float32(len(paths))


def decode_scale(full_long_side: int, long_side: int) -> int:
    """The largest JPEG/RAW decode reduction (1, 2, 4, 8) that keeps `long_side` pixels."""
    scale = 1
    while scale < 8 and full_long_side // (scale * 2) >= long_side:
        scale *= 2
    return scale


def session_frames(session: Path, meta: dict[str, Any], size: tuple[int, int],
                   options: DecodeOptions = DEFAULT_OPTIONS, light_ones: bool = False,
                   cancel: Callable[[], None] | None = None) -> RtiFrames:
    """The RTI images of `session` at `size` (w, h); `light_ones` decodes the JPEG of a
    RAW+JPEG frame (the device's quick export), else the RAW as the solve does."""
    lights_source = str(meta.get("lights_source") or "")
    try:
        inputs = read_folder(session, PREVIEW_PREFERENCE if light_ones else SOLVE_PREFERENCE,
                             lights=lights_source if lights_source.lower().endswith(".lp")
                             else None)
    except SolveInputError as err:
        raise FormatsError(f"{session}: its frames cannot be read for the RTI export "
                           f"({err})") from None
    lights = np.asarray(meta.get("lights") or [], float)
    if lights.shape != (len(inputs.frames), 3):
        raise FormatsError(f"{session}: result.json's lights do not match the session's "
                           f"{len(inputs.frames)} lit frames; solve it again")
    full = max(int(meta["width"]), int(meta["height"])) * int(meta.get("preview_scale") or 1)
    scale = decode_scale(full, max(size))
    ambient = _mean(inputs.ambient_frames, scale, size, options) \
        if inputs.ambient_frames else None
    linear = []
    for paths in inputs.frames:
        if cancel is not None:
            cancel()
        image = _mean(paths, scale, size, options)
        if ambient is not None:
            image = np.maximum(image - ambient, 0.0)
        linear.append(image)
    white = 1.1 * max(float(np.percentile(im[::4, ::4].max(axis=2), 99.9)) for im in linear)
    white = white if white > 0 else 1.0
    images = np.stack([ptm_fit.srgb8(im * np.float32(1.0 / white)) for im in linear])
    return RtiFrames(images, lights, white)


def _jpeg(rgb: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]),
                            [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("OpenCV could not encode a JPEG")
    return data.tobytes()


def folder_products(frames: RtiFrames) -> list[Product]:
    """rti/led-NN.jpg and rti/lights.lp."""
    names = [f"led-{k:02d}.jpg" for k in range(len(frames.images))]
    lp = [str(len(names))] + [f"{name} {x:.6f} {y:.6f} {z:.6f}"
                              for name, (x, y, z) in zip(names, frames.lights, strict=True)]
    about = {"what": "one sRGB JPEG per light: its frames averaged in linear light, the "
                     "ambient frames subtracted, one exposure for all",
             "white_linear": round(frames.white, 6), "for": "RTIBuilder, Relight"}
    products = [Product(f"rti/{name}", about, data=_jpeg(image))
                for name, image in zip(names, frames.images, strict=True)]
    products.append(Product("rti/lights.lp", {"what": "light file naming the JPEGs beside it",
                                              "for": "RTIBuilder, Relight"},
                            data=("\n".join(lp) + "\n").encode("ascii")))
    return products


def ptm_product(frames: RtiFrames, maps: Maps | None) -> Product:
    """rti/smartflash.ptm, the degenerate terms fixed from `maps` (same size as the frames)
    where given."""
    overhead = None
    if maps is not None and maps.albedo is not None and \
            maps.shape == frames.images.shape[1:3]:
        overhead = ptm_fit.overhead_prediction(frames.images, frames.lights, maps.normal,
                                               maps.albedo, maps.solved)
    fitted = ptm_fit.fit(frames.images, frames.lights, overhead)
    return Product("rti/smartflash.ptm", {
        "what": "PTM_FORMAT_LRGB (Malzbender et al. 2001), fitted from the JPEGs' codes",
        "basis_rank": fitted.rank,
        "degenerate_terms": "fixed by the Lambertian prediction of the overhead light"
        if overhead is not None and fitted.rank < 6 else "none" if fitted.rank == 6
        else "minimum norm (no albedo to predict from)",
        "elevations": "exact at the captured lights; other elevations interpolated or "
                      "extrapolated", "for": "RTIViewer"}, data=ptm_fit.ptm_bytes(fitted))
