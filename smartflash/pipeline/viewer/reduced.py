"""A result at the viewer's size: the small arrays the page's pictures are made from.

Made either from the solve's own arrays while they are still in memory (`from_solution`, the
writing step of photometry/api.py: no result file is decoded again; at 18 MP decoding the
compact PNGs cost 2.8 s of CPU) or from the result files of an earlier solve (`from_files`,
`smartflash report`). Both reduce the same way (maps.py): area averages over the solved part
of each footprint, colours averaged in linear light, so a page shows the same either way.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from smartflash.core.errors import PipelineError
from smartflash.pipeline.image_read import read_image
from smartflash.pipeline.photometry import export
from smartflash.pipeline.photometry.load import LUMA_BGR
from smartflash.pipeline.viewer import maps

STEP = 8                   # every STEP-th pixel of every STEP-th row sets a map's range
NORMAL_HALF = 32767.5      # normal.png: code = (n + 1) x NORMAL_HALF (export.encode_normal_band)


class ViewerError(PipelineError, RuntimeError):
    """The viewer cannot be written (no result to show); the message names the file."""

    prefix = "Viewer: "
    fix = "Solve the session again, then write its viewer (smartflash report SESSION)"


@dataclass
class Reduced:
    """A result reduced to `size` (w, h) from `full` (w, h): the solved share of each
    footprint, the mean normal directions (photometric frame, any length), albedo.png's picture
    (8-bit sRGB, BGR), the mean sample count, the mean residual and depth over the solved
    pixels (None where the result has none) and samples of both for the legends."""

    size: tuple[int, int]
    full: tuple[int, int]
    share: np.ndarray
    normal: np.ndarray
    albedo: np.ndarray
    coverage: np.ndarray
    top_inliers: int
    residual: np.ndarray | None = None
    residual_sample: np.ndarray | None = None
    depth: np.ndarray | None = None
    depth_sample: np.ndarray | None = None
    frames: dict[str, np.ndarray] = field(default_factory=dict)  # name -> frame picture
    # the solve's full-size normals and sample counts, for the viewer's tiles (tiles.py)
    # without decoding normal.png again; write_viewer lets go of them
    full_normal: np.ndarray | None = None
    full_inliers: np.ndarray | None = None

    def add_depth(self, z: np.ndarray, solved: np.ndarray) -> None:
        """Reduce the full-size depth `z` (valid where `solved`)."""
        self.depth = maps.reduce_coded(cv2.copyTo(z, solved.view(np.uint8)), self.share)
        grid = (slice(None, None, STEP), slice(None, None, STEP))
        self.depth_sample = np.asarray(z[grid][solved[grid]], np.float32)


def from_solution(normal: np.ndarray, albedo: np.ndarray, colour: np.ndarray,
                  residual: np.ndarray, inliers: np.ndarray, white: float,
                  long_side: int, frames: dict[str, np.ndarray] | None = None) -> Reduced:
    """The solve's maps, still in memory, reduced for the viewer: `colour` is the stack's
    linear mean colour (BGR, full or half size) and `white` albedo.png's white level, so the
    albedo picture is albedo.png's (export.albedo_srgb_band) averaged in linear light; the
    luminance is clipped at white before averaging, as albedo.png's pixels are. The
    normals are zero where unsolved (solve.Solution), so their plain area mean points where
    the solved pixels' mean does; the residual is masked first. `frames`: the captured
    frames' pictures the decode made (Stack.pictures)."""
    h, w = inliers.shape
    size = maps.viewer_size(w, h, long_side)
    solved = cv2.compare(inliers, maps.MIN_SOLVED, cv2.CMP_GE)
    share = cv2.resize(solved, size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255
    with ThreadPoolExecutor(max_workers=2) as pool:
        small_normal = pool.submit(cv2.resize, normal, size, interpolation=cv2.INTER_AREA)
        small_residual = pool.submit(lambda: maps.reduce_coded(cv2.copyTo(residual, solved),
                                                               share))
        luminance = cv2.resize(cv2.min(albedo, float(white)), size,
                               interpolation=cv2.INTER_AREA) / float(white)
        chroma = cv2.resize(colour, size, interpolation=cv2.INTER_AREA).astype(np.float32)
        coverage = cv2.resize(inliers, size, interpolation=cv2.INTER_AREA).astype(np.float32)
        grid = (slice(None, None, STEP), slice(None, None, STEP))
        sample = np.asarray(residual[grid][inliers[grid] >= maps.MIN_SOLVED], np.float32)
        result = Reduced(size, (w, h), share, small_normal.result(),
                         _albedo_picture(luminance, chroma), coverage,
                         int(inliers.max()) if inliers.size else 0,
                         small_residual.result(), sample, frames=dict(frames or {}),
                         full_normal=normal, full_inliers=inliers)
    return result


def _albedo_picture(luminance: np.ndarray, chroma: np.ndarray) -> np.ndarray:
    """8-bit sRGB BGR of luminance albedo (relative to white) x the colour's chromaticity,
    as albedo.png codes it (export.albedo_srgb_band)."""
    y = np.maximum(cv2.transform(chroma, LUMA_BGR), 1.0)
    linear = chroma * (np.maximum(luminance, 0.0) / y)[..., None]
    return maps.linear_to_srgb8(linear)


# -- from the files of an earlier solve -------------------------------------------------------

@dataclass
class Stored:
    """A full-size map as its file holds it: float values (.npy) or PNG codes, with
    value = offset + (code - base) x step, 0 outside the solved pixels (export.py); `bgr`:
    channels in OpenCV's order (a PNG read by OpenCV)."""

    data: np.ndarray
    base: float = 0.0
    step: float = 1.0
    offset: float = 0.0
    bgr: bool = False

    def values(self, codes: np.ndarray) -> np.ndarray:
        return self.offset + (np.asarray(codes, np.float32) - self.base) * self.step

    def reduced(self, share: np.ndarray) -> np.ndarray:
        small = maps.reduce_coded(self.data, share, self.base, self.step, self.offset)
        return small[..., ::-1] if self.bgr else small


def from_files(results: Path, meta: dict[str, Any], long_side: int) -> Reduced:
    """The result files in `results` (float maps or compact PNGs) read and reduced, every
    file decoded at once on two threads, the largest first (OpenCV and zlib release the GIL)."""
    width, height = int(meta.get("width") or 0), int(meta.get("height") or 0)
    size = maps.viewer_size(width, height, long_side)
    with ThreadPoolExecutor(max_workers=2) as pool:
        reads = {"normal": pool.submit(_normals, results),
                 "albedo": pool.submit(_albedo, results / "albedo.png", (width, height), size),
                 "depth": pool.submit(_depth, results, meta),
                 "residual": pool.submit(_residual, results),
                 "inliers": pool.submit(_inliers, results)}
        normal, inliers = reads["normal"].result(), reads["inliers"].result()
        if normal.data.shape[:2] != (height, width) or inliers.shape != (height, width):
            raise ViewerError(f"{results}: the normal and inliers maps are not the "
                              f"{width}x{height} of result.json; solve the session again")
        share = maps.solved_share(inliers, size)
        grid = (slice(None, None, STEP), slice(None, None, STEP))
        sample = np.asarray(inliers[grid]) >= maps.MIN_SOLVED
        jobs: dict[str, Any] = {
            "normal": lambda: normal.reduced(share),
            "coverage": lambda: Stored(inliers).reduced(np.ones(share.shape, np.float32))}
        residual, depth = reads["residual"].result(), reads["depth"].result()
        if residual is not None:
            jobs["residual"] = lambda: residual.reduced(share)
        if depth is not None:
            jobs["depth"] = lambda: depth.reduced(share)
        small = dict(zip(jobs, pool.map(lambda job: job(), jobs.values()), strict=True))
        result = Reduced(size, (width, height), share, small["normal"],
                         reads["albedo"].result(), small["coverage"], int(np.max(inliers)))
    if residual is not None:
        result.residual = small["residual"]
        result.residual_sample = residual.values(residual.data[grid][sample])
    if depth is not None:
        result.depth = small["depth"]
        result.depth_sample = depth.values(depth.data[grid][sample])
    return result


def _load(path: Path) -> np.ndarray:
    try:
        return np.load(path, mmap_mode="r", allow_pickle=False)
    except FileNotFoundError:
        raise ViewerError(f"{path}: not found; solve the session again") from None
    except OSError as err:
        raise ViewerError(f"{path}: unreadable ({err.strerror or err})") from None
    except ValueError:
        raise ViewerError(f"{path}: not a .npy array; solve the session again") from None


def guarded_imread(path: Path, flags: int) -> np.ndarray | None:
    """The image at `path` through the guarded reader (decode_guard.read_image: a regular
    file, its header checked before decoding, the codecs' stderr kept out of the terminal),
    or None where it is missing or unreadable."""
    try:
        return read_image(path, flags, ViewerError, "map")
    except ViewerError:
        return None


def _png(path: Path, channels: int, dtype: type) -> np.ndarray:
    image = guarded_imread(path, cv2.IMREAD_UNCHANGED)
    shape_ok = image is not None and (image.ndim == 2 if channels == 1
                                      else image.ndim == 3 and image.shape[2] == channels)
    if not shape_ok or image.dtype != dtype:
        raise ViewerError(f"{path}: missing, unreadable or not a {np.dtype(dtype).itemsize * 8}"
                          f"-bit {channels}-channel map; solve the session again")
    return image


def _normals(results: Path) -> Stored:
    """normal.npy (full results) or normal.png (compact ones, the device's default)."""
    if (results / "normal.npy").is_file():
        normal = _load(results / "normal.npy")
        if normal.ndim != 3 or normal.shape[2] != 3:
            raise ViewerError(f"{results / 'normal.npy'}: not an H x W x 3 normal map")
        return Stored(normal)
    return Stored(_png(results / "normal.png", 3, np.uint16), NORMAL_HALF, 1 / NORMAL_HALF,
                  bgr=True)


def _inliers(results: Path) -> np.ndarray:
    if (results / "inliers.npy").is_file():
        return _load(results / "inliers.npy")
    return _png(results / "inliers.png", 1, np.uint8)


def _residual(results: Path) -> Stored | None:
    if (results / "residual.npy").is_file():
        return Stored(_load(results / "residual.npy"))
    if not (results / "residual.png").is_file():
        return None
    return Stored(_png(results / "residual.png", 1, np.uint8), 1.0, export.RESIDUAL_STEP)


def _depth(results: Path, meta: dict[str, Any]) -> Stored | None:
    if (results / "depth.npy").is_file():
        return Stored(_load(results / "depth.npy"))
    info = meta.get("depth_png")
    if not (results / "depth.png").is_file() or not isinstance(info, dict):
        return None
    try:
        offset, step = float(info["offset"]), float(info["step"])
    except (KeyError, TypeError, ValueError):
        raise ViewerError(f"{results / 'result.json'}: depth_png lacks its offset and "
                          "step") from None
    return Stored(_png(results / "depth.png", 1, np.uint16), 1.0, step, offset)


def _albedo(path: Path, full: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    """albedo.png reduced to the viewer's size."""
    image = guarded_imread(path, cv2.IMREAD_COLOR)
    if image is None or (image.shape[1], image.shape[0]) != full:
        raise ViewerError(f"{path}: missing, unreadable or not {full[0]}x{full[1]}")
    return maps.reduce_srgb(image, size)
