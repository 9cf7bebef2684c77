"""A solved result as the format writers take it: full-size (or reduced) arrays and units.

`read_results` reads a results folder as either solve writes it (the float maps or the
compact PNGs, export.py), `from_reduced` takes the maps the solve already reduced for the
viewer (no result file decoded again on the device), and `reduce` brings either to a long
side. Everything the writers need to state units comes with it (`Maps.depth_mm`,
`Maps.units`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from smartflash.core.errors import PipelineError
from smartflash.pipeline.image_read import read_image
from smartflash.pipeline.photometry import export
from smartflash.pipeline.photometry.load import FULL_SCALE, LUMA_BGR, SRGB_LUT16
from smartflash.pipeline.photometry.result_doc import read_result

MIN_SOLVED = 3  # inliers a pixel needs to count as solved (export.encode_normal_band)


class FormatsError(PipelineError, ValueError):
    """A result cannot be converted; the message names the file and the problem."""

    prefix = "Convert: "
    fix = "Solve the session again (smartflash solve), then convert its results"


@dataclass
class Maps:
    """A result's maps: unit normals (H, W, 3, photometric frame, zero where unsolved), the
    solved pixels, linear colour albedo (H, W, 3 RGB, the solve's albedo units, or None),
    depth (H, W, None where there is none: camera z, in `depth_units`), and `scale`: how many
    full-resolution pixels one pixel here spans (a preview or a reduction)."""

    normal: np.ndarray
    solved: np.ndarray
    albedo: np.ndarray | None
    depth: np.ndarray | None
    depth_units: str
    meta: dict[str, Any]
    scale: float = 1.0
    albedo_note: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def depth_mm(self) -> bool:
        """Depth in millimetres (a calibrated near-light solve), else in pixel widths."""
        return self.depth_units.startswith("mm")

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.solved.shape[0]), int(self.solved.shape[1])


def depth_units(meta: dict[str, Any]) -> str:
    """result.json's depth units, in plain words for the files that hold depth."""
    units = str(meta.get("depth_units") or "")
    if units.startswith("mm"):
        return "mm, camera z (distance along the optical axis)"
    return ("pixel widths (full-resolution pixels; uncalibrated distant-light solve), camera z "
            "(larger is farther), mean zero over the solved pixels")


def read_meta(results: Path) -> dict[str, Any]:
    """result.json, bounded and checked (photometry/result_doc.py): a stick's copy may be
    anyone's."""
    path = results / "result.json"
    if not os.path.lexists(path):
        raise FormatsError(f"{path}: not found; is {results} a results folder?")
    return read_result(path, FormatsError)


def _png(path: Path, dtypes: tuple[type, ...]) -> np.ndarray:
    """A result PNG through the guarded reader (image_read.read_image)."""
    image = read_image(path, cv2.IMREAD_UNCHANGED, FormatsError, "map")
    if image.dtype not in dtypes:
        raise FormatsError(f"{path}: not a readable PNG of this result")
    return image


def srgb_to_linear8(codes: np.ndarray) -> np.ndarray:
    """Linear values in [0, 1] (float32) of 8-bit sRGB codes (IEC 61966-2-1)."""
    return SRGB_LUT16[codes].astype(np.float32) / np.float32(FULL_SCALE)


def albedo_white(meta: dict[str, Any]) -> float | None:
    """albedo.png's white level (the linear albedo shown as code 255) where result.json
    records it."""
    value = meta.get("albedo_png_white")
    return float(value) if isinstance(value, int | float) and value > 0 else None


def _colour_albedo(results: Path, meta: dict[str, Any], solved: np.ndarray,
                   luminance: np.ndarray | None) -> tuple[np.ndarray, str]:
    """Linear RGB albedo: albedo.png's chromaticity (sRGB codes made linear) times the
    luminance albedo of albedo.npy where the full maps are there, else times albedo.png's
    white level; without either the albedo is relative (1 = albedo.png's white)."""
    bgr = _png(results / "albedo.png", (np.uint8,))
    rgb = srgb_to_linear8(np.ascontiguousarray(bgr[..., ::-1]))
    if luminance is not None:
        y = cv2.transform(rgb, LUMA_BGR[:, ::-1].astype(np.float32))
        ratio = np.where(y > 1e-4, luminance / np.maximum(y, 1e-4), 0.0).astype(np.float32)
        rgb *= ratio[..., None]
        note = "linear, the solve's albedo units (albedo.npy's luminance, albedo.png's colour)"
    elif (white := albedo_white(meta)) is not None:
        rgb *= np.float32(white)
        note = "linear, the solve's albedo units (albedo.png x its white level)"
    else:
        note = ("linear but relative: 1 = albedo.png's white (this result.json does not "
                "record the white level; solve again for absolute albedo)")
    rgb[~solved] = 0.0
    return rgb, note


def read_results(results: str | Path) -> Maps:
    """The maps of a results folder (normal.npy or normal.png, inliers, albedo, depth)."""
    results = Path(results)
    meta = read_meta(results)
    h, w = int(meta["height"]), int(meta["width"])
    try:
        normal, _ = export.read_normal_map(results)
    except (ValueError, OSError) as err:
        raise FormatsError(f"{results / 'normal.png'}: {err}") from None
    if normal.shape[:2] != (h, w):
        raise FormatsError(f"{results}: the normal map is not the {w}x{h} of result.json")
    if (results / "inliers.npy").is_file():
        inliers = np.load(results / "inliers.npy")
    elif (results / "inliers.png").is_file():
        inliers = _png(results / "inliers.png", (np.uint8, np.uint16))
    else:
        inliers = None
    solved = inliers >= MIN_SOLVED if inliers is not None else np.any(normal != 0, axis=2)
    luminance = np.load(results / "albedo.npy") if (results / "albedo.npy").is_file() \
        else None
    albedo, note = _colour_albedo(results, meta, solved, luminance)
    depth = None
    if (results / "depth.npy").is_file():
        depth = np.load(results / "depth.npy").astype(np.float32)
    elif (results / "depth.png").is_file() and isinstance(meta.get("depth_png"), dict):
        try:
            depth = export.read_depth_png(results / "depth.png", meta["depth_png"])
        except ValueError as err:
            raise FormatsError(str(err)) from None
    if depth is not None and depth.shape != (h, w):
        raise FormatsError(f"{results}: the depth map is not the {w}x{h} of result.json")
    return Maps(np.asarray(normal, np.float32), solved, albedo, depth, depth_units(meta), meta,
                float(meta.get("preview_scale") or 1), note)


def from_reduced(small: Any, meta: dict[str, Any]) -> Maps:
    """The maps the solve reduced for the viewer (viewer/reduced.Reduced: mean normals,
    albedo.png's picture, solved share, depth) as Maps at that size."""
    solved = np.asarray(small.share) >= 0.5
    normal = np.asarray(small.normal, np.float32)
    length = np.linalg.norm(normal, axis=2, keepdims=True)
    normal = np.where(solved[..., None] & (length > 1e-6), normal / np.maximum(length, 1e-6),
                      0.0).astype(np.float32)
    rgb = srgb_to_linear8(np.ascontiguousarray(np.asarray(small.albedo)[..., ::-1]))
    white = albedo_white(meta)
    rgb *= np.float32(white or 1.0)
    rgb[~solved] = 0.0
    depth = None if small.depth is None else np.where(solved, small.depth, 0.0).astype(
        np.float32)
    scale = float(meta.get("preview_scale") or 1) * small.full[0] / small.size[0]
    note = ("linear, the solve's albedo units (albedo.png x its white level)" if white
            else "linear but relative: 1 = albedo.png's white")
    return Maps(normal, solved, rgb, depth, depth_units(meta), meta, scale, note)


def reduce(maps: Maps, long_side: int | None) -> Maps:
    """`maps` reduced by a whole factor to at most `long_side` (None: as they are): area
    means over the solved pixels of each footprint, normals renormalised."""
    h, w = maps.shape
    if long_side is None or max(h, w) <= long_side:
        return maps
    factor = -(-max(h, w) // long_side)
    size = (max(1, w // factor), max(1, h // factor))

    def area(a: np.ndarray) -> np.ndarray:
        return cv2.resize(a, size, interpolation=cv2.INTER_AREA)

    share = area(maps.solved.astype(np.float32))
    solved = share >= 0.5
    inv = np.where(solved, 1.0 / np.maximum(share, 1e-6), 0.0).astype(np.float32)
    normal = area(np.where(maps.solved[..., None], maps.normal, 0).astype(np.float32))
    length = np.linalg.norm(normal, axis=2, keepdims=True)
    normal = np.where(solved[..., None], normal / np.maximum(length, 1e-6), 0).astype(
        np.float32)
    albedo = None if maps.albedo is None else area(maps.albedo) * inv[..., None]
    depth = None
    if maps.depth is not None:
        depth = area(np.where(maps.solved, maps.depth, 0).astype(np.float32)) * inv
    return replace(maps, normal=normal, solved=solved, albedo=albedo, depth=depth,
                   scale=maps.scale * factor)
