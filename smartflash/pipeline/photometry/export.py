"""Result files, each written atomically (core/atomic.py): maps as .npy and PNG, depth, a PLY
mesh and the light-position file of RTI tools.

- normal.png: 16-bit RGB = (n + 1) / 2, green up (DESIGN.md); zero normals (unsolved) stay 0.
- albedo.png: 8-bit sRGB colour, linear albedo scaled so the 99.5th percentile inside the mask is
  white (for viewing; albedo.npy keeps the linear luminance albedo).
- mesh.ply: binary little-endian PLY, one vertex (x, y, z, nx, ny, nz) per kept pixel and two
  triangles per grid square inside the mask (what MeshLab and Blender import).
- lights.lp: the light file of RTIBuilder and Relight: the image count on the first line, then
  one line per image, "file lx ly lz" (unit direction, x right, y up, z toward the viewer).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np

from smartflash.core.atomic import atomic_write_bytes, atomic_write_with
from smartflash.pipeline.photometry.load import LUMA_BGR
from smartflash.pipeline.photometry.png import write_png_bands

STORE_ABOVE = 1_000_000  # samples; deflate (level 1) costs ~40 ns a byte to save ~10 %: store


STREAM_ROWS = 128  # rows per write when streaming a map that is still being solved
Ready = Callable[[int], None]  # ready(r1) blocks until rows 0:r1 may be read


def write_npy(path: Path, array: np.ndarray, ready: Ready | None = None) -> Path:
    """`array` as .npy (the bytes np.save writes); with `ready`, rows are written as they become
    ready (stream.py), so the file grows while later rows are still being solved."""
    if ready is None or array.ndim == 0:
        return atomic_write_with(path, lambda handle: np.save(handle, array, allow_pickle=False))
    if not array.flags.c_contiguous:
        raise ValueError(f"{path}: streaming needs a C-contiguous array")

    def writer(handle) -> None:
        np.lib.format.write_array_header_1_0(
            handle, np.lib.format.header_data_from_array_1_0(array))
        for r0 in range(0, array.shape[0], STREAM_ROWS):
            r1 = min(r0 + STREAM_ROWS, array.shape[0])
            ready(r1)
            handle.write(memoryview(array[r0:r1]).cast("B"))

    return atomic_write_with(path, writer)


def encode_normal_band(normal: np.ndarray, inliers: np.ndarray) -> np.ndarray:
    """(n + 1) / 2 as 16-bit RGB, rounded to nearest (OpenCV's saturating conversion, computed
    in more than float32 precision: within 1 code of the float32 formula it replaced, and
    closer to the exact value); pixels with fewer than 3 inliers (unsolved) are black. Three
    OpenCV passes instead of five numpy ones (a quarter of the CPU time)."""
    solved = cv2.compare(inliers, 3, cv2.CMP_GE)
    coded = cv2.addWeighted(normal, 32767.5, normal, 0.0, 32767.5, dtype=cv2.CV_16U)
    return cv2.bitwise_and(coded, coded, mask=solved)


def _png_level(shape: tuple[int, ...]) -> int:
    return 0 if int(np.prod(shape)) > STORE_ABOVE else 1


def write_normal_png(path: Path, normal: np.ndarray, inliers: np.ndarray,
                     ready: Ready | None = None) -> Path:
    """normal.png, encoded band by band while it is written; pixels with fewer than 3 inliers
    are unsolved (black). With `ready`, each band waits until its rows are solved."""
    level = _png_level(normal.shape)

    def band(r0: int, r1: int) -> np.ndarray:
        if ready is not None:
            ready(r1)
        return encode_normal_band(normal[r0:r1], inliers[r0:r1])

    return atomic_write_with(path, lambda handle: write_png_bands(
        handle, normal.shape, np.uint16, band, level))


_SRGB8 = np.round(255 * np.where(np.arange(65536) / 65535 <= 0.0031308,
                                 12.92 * np.arange(65536) / 65535,
                                 1.055 * (np.arange(65536) / 65535) ** (1 / 2.4) - 0.055)
                  ).astype(np.uint8)


def _albedo_scale(albedo: np.ndarray, mask: np.ndarray) -> float:
    inside = albedo[::4, ::4][mask[::4, ::4]]
    scale = float(np.percentile(inside, 99.5)) if inside.size else 1.0
    return scale if scale > 0 else 1.0


def albedo_srgb_band(albedo: np.ndarray, colour: np.ndarray, r0: int, full_height: int,
                     scale: float) -> np.ndarray:
    """8-bit sRGB RGB rows of the albedo starting at full-size row r0: luminance albedo x the
    mean colour's chromaticity. `colour` is the stack's linear mean colour (BGR) at 1/k of the
    full size (k = 1 or 2): the chromaticity is worked out at that size, where there are k^2
    times fewer pixels, then replicated to full size (cv2.resize, nearest) band by band."""
    h, w = albedo.shape
    k = max(1, int(round(full_height / colour.shape[0])))
    c0, c1 = r0 // k, min(colour.shape[0], -(-(r0 + h) // k))
    part = colour[c0:c1, :, ::-1].astype(np.float32)  # RGB from here on
    y = cv2.transform(part, LUMA_BGR[:, ::-1])
    np.maximum(y, 1.0, out=y)
    part *= (np.float32(65535.0 / scale) / y)[..., None]
    if k > 1:
        part = cv2.resize(part, (part.shape[1] * k, part.shape[0] * k),
                          interpolation=cv2.INTER_NEAREST)
    top = r0 - c0 * k
    c = part[top:top + h, :w]
    c *= albedo[..., None]
    np.minimum(c, 65535.0, out=c)
    return np.take(_SRGB8, c.astype(np.uint16))


def write_albedo_png(path: Path, albedo: np.ndarray, colour: np.ndarray,
                     mask: np.ndarray) -> Path:
    """albedo.png, 8-bit sRGB colour scaled so the 99.5th percentile in the mask is white."""
    scale = _albedo_scale(albedo, mask)
    shape = (*albedo.shape, 3)
    level = _png_level(shape)
    return atomic_write_with(path, lambda handle: write_png_bands(
        handle, shape, np.uint8,
        lambda r0, r1: albedo_srgb_band(albedo[r0:r1], colour, r0, albedo.shape[0], scale),
        level))


def write_ply(path: Path, points: np.ndarray, normals: np.ndarray, mask: np.ndarray) -> Path:
    """Mesh over the grid: points and normals (H, W, 3), triangles where a square is in mask."""
    h, w = mask.shape
    index = -np.ones((h, w), np.int64)
    index[mask] = np.arange(int(mask.sum()))
    a, b = index[:-1, :-1], index[:-1, 1:]
    c, d = index[1:, :-1], index[1:, 1:]
    quad = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    tri = np.concatenate([np.stack([a[quad], c[quad], b[quad]], axis=1),
                          np.stack([b[quad], c[quad], d[quad]], axis=1)])
    vertex = np.zeros(int(mask.sum()), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                              ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")])
    for k, name in enumerate(("x", "y", "z")):
        vertex[name] = points[..., k][mask]
        vertex["n" + name] = normals[..., k][mask]
    faces = np.zeros(tri.shape[0], dtype=[("n", "u1"), ("v", "<i4", (3,))])
    faces["n"] = 3
    faces["v"] = tri
    header = ("ply\nformat binary_little_endian 1.0\ncomment smartflash photometric mesh\n"
              f"element vertex {vertex.size}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property float nx\nproperty float ny\nproperty float nz\n"
              f"element face {faces.size}\nproperty list uchar int vertex_indices\n"
              "end_header\n").encode("ascii")

    def writer(handle) -> None:
        handle.write(header)
        handle.write(vertex.tobytes())
        handle.write(faces.tobytes())

    return atomic_write_with(path, writer)


def write_lp(path: Path, images: Sequence[Path], lights: np.ndarray) -> Path:
    """RTI light-position file; image names relative to the .lp file's folder."""
    lines = [str(len(images))]
    for image, light in zip(images, lights, strict=True):
        name = Path(os.path.relpath(Path(image).resolve(), Path(path).resolve().parent))
        lines.append(f"{name.as_posix()} {light[0]:.6f} {light[1]:.6f} {light[2]:.6f}")
    return atomic_write_bytes(path, ("\n".join(lines) + "\n").encode("utf-8"))
