"""Result files, each written atomically (core/atomic.py): maps as .npy and PNG, depth, a PLY
mesh and the light-position file of RTI tools.

- normal.png: 16-bit RGB = (n + 1) / 2, green up (DESIGN.md); zero normals (unsolved) stay 0.
- albedo.png: 8-bit sRGB colour, linear albedo scaled so the 99.5th percentile inside the mask is
  white (for viewing; albedo.npy keeps the linear luminance albedo).
- residual.png (compact results): 8-bit, 0 = unsolved, else 1 + the RMS residual relative to
  the albedo in steps of 0.1 % (255: 25.4 % or more).
- inliers.png (compact results): the number of samples each pixel's fit used (8-bit, 16-bit
  above 255 images).
- depth.png (compact results): 16-bit, 0 = unsolved, else z = offset + (code - 1) x step, the
  two numbers in result.json's "depth_png"; the step is negative, so the nearest point is
  white and the farthest dark grey (code 4096), apart from the black background.
- Compact PNGs are deflated (level 1, Sub filter: png.py); the full results store them, and
  keep the float maps as .npy beside them.
- mesh.ply: binary little-endian PLY, one vertex (x, y, z, nx, ny, nz) per kept pixel and two
  triangles per grid square inside the mask (what MeshLab and Blender import).
- lights.lp: the light file of RTIBuilder and Relight: the image count on the first line, then
  one line per image, "file lx ly lz" (unit direction, x right, y up, z toward the viewer).
"""

from __future__ import annotations

import errno
import io
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np

from smartflash.core.atomic import (
    EarlyWriteback,
    Staged,
    atomic_write_with,
    stage_with,
    temp_beside,
)
from smartflash.core.errors import PipelineError
from smartflash.pipeline.image_read import read_image
from smartflash.pipeline.photometry.load import LUMA_BGR
from smartflash.pipeline.photometry.png import write_png_bands

STORE_ABOVE = 1_000_000  # samples; deflate (level 1) costs ~40 ns a byte to save ~10 %: store


STREAM_ROWS = 128  # rows per write when streaming a map that is still being solved
Ready = Callable[[int], None]  # ready(r1) blocks until rows 0:r1 may be read


def _save(path: Path, writer: Callable, stage: bool) -> Path | Staged:
    """atomic_write_with, or with `stage` only stage_with (the caller commits)."""
    return stage_with(path, writer) if stage else atomic_write_with(path, writer)


def write_npy(path: Path, array: np.ndarray) -> Path:
    """`array` as .npy (np.save), written aside, synced and renamed into place. A map still
    being solved is filled in its file instead (MappedNpy)."""
    return atomic_write_with(path, lambda handle: np.save(handle, array, allow_pickle=False))


class MappedNpy:
    """A .npy file filled in place through a memory map: the solver stores its maps straight
    into the file's pages, so a map is neither held a second time in anonymous memory nor
    copied by write() (at 18 MP the four float maps are 378 MB: 0.6-1.4 s of CPU for page
    faults and copies, 0.25 s this way). The bytes are those np.save writes.

    The file's blocks are reserved at once (posix_fallocate): a full disk is an OSError here,
    not a SIGBUS when the solver first touches a page. Staged like stage_with's files, under a
    hidden temporary name until commit; the caller removes the folder on failure."""

    def __init__(self, target: Path, shape: tuple[int, ...], dtype: np.dtype | type) -> None:
        dtype = np.dtype(dtype)
        header = io.BytesIO()
        np.lib.format.write_array_header_1_0(header, {
            "descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
            "shape": tuple(shape)})
        self.offset = len(header.getvalue())
        fd, temp = temp_beside(target)
        self.staged = Staged(temp, target)
        self.fd = fd
        try:
            os.write(fd, header.getvalue())
            _reserve(fd, self.offset + int(np.prod(shape)) * dtype.itemsize)
            self.array = np.memmap(temp, dtype, "r+", self.offset, tuple(shape))
        except BaseException:
            os.close(fd)
            self.staged.discard()
            raise

    def finish(self, ready: Ready | None = None) -> Staged:
        """With `ready`, wait for the rows as they are solved, starting their writeback (the
        final sync then waits only for the last part); then sync the file to disk."""
        try:
            rows = self.array.shape[0]
            row_bytes = self.array[:1].nbytes
            writeback = EarlyWriteback(self.fd)
            if ready is not None:
                for r0 in range(0, rows, STREAM_ROWS):
                    r1 = min(r0 + STREAM_ROWS, rows)
                    ready(r1)
                    writeback(self.offset + r1 * row_bytes)
            self.array.flush()
            os.fsync(self.fd)
        except BaseException:
            self.staged.discard()
            raise
        finally:
            os.close(self.fd)
        return self.staged


def _reserve(fd: int, size: int) -> None:
    """Reserve `size` bytes of disk for the file (a sparse file where the system cannot)."""
    try:
        os.posix_fallocate(fd, 0, size)
    except AttributeError:
        os.ftruncate(fd, size)
    except OSError as err:
        if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
            raise
        os.ftruncate(fd, size)


def encode_normal_band(normal: np.ndarray, inliers: np.ndarray) -> np.ndarray:
    """(n + 1) / 2 as 16-bit RGB, rounded to nearest (OpenCV's saturating conversion, computed
    in more than float32 precision: within 1 code of the float32 formula it replaced, and
    closer to the exact value); pixels with fewer than 3 inliers (unsolved) are black. Three
    OpenCV passes instead of five numpy ones (a quarter of the CPU time)."""
    solved = cv2.compare(inliers, 3, cv2.CMP_GE)
    coded = cv2.addWeighted(normal, 32767.5, normal, 0.0, 32767.5, dtype=cv2.CV_16U)
    return cv2.bitwise_and(coded, coded, mask=solved)


def _png_level(shape: tuple[int, ...], compress: bool = False) -> int:
    return 1 if compress or int(np.prod(shape)) <= STORE_ABOVE else 0


def write_normal_png(path: Path, normal: np.ndarray, inliers: np.ndarray,
                     ready: Ready | None = None, stage: bool = False,
                     compress: bool = False) -> Path | Staged:
    """normal.png, encoded band by band while it is written; pixels with fewer than 3 inliers
    are unsolved (black). With `ready`, each band waits until its rows are solved."""
    level = _png_level(normal.shape, compress)

    def band(r0: int, r1: int) -> np.ndarray:
        if ready is not None:
            ready(r1)
        return encode_normal_band(normal[r0:r1], inliers[r0:r1])

    return _save(path, lambda handle: write_png_bands(handle, normal.shape, np.uint16, band,
                                                      level), stage)


SRGB_TOE = 0.0031308 ** (1 / 2.4)  # the sRGB curve's linear toe ends here in x^(1/2.4)
# Codes of the toe, 255 x 12.92 x, indexed by x^(1/2.4) in steps of SRGB_TOE / 255.
_TOE8 = np.round(255 * 12.92 * (np.arange(256) * SRGB_TOE / 255.0) ** 2.4).astype(np.uint8)


def albedo_scale(values: np.ndarray) -> float:
    """The albedo shown as white: the 99.5th percentile of `values` (albedo samples inside
    the mask), 1 where there are none."""
    scale = float(np.percentile(values, 99.5)) if values.size else 1.0
    return scale if scale > 0 else 1.0


def albedo_srgb_band(albedo: np.ndarray, colour: np.ndarray, r0: int, full_height: int,
                     scale: float) -> np.ndarray:
    """8-bit sRGB RGB rows of the albedo starting at full-size row r0: luminance albedo x the
    mean colour's chromaticity, divided by `scale`. `colour` is the stack's linear mean colour
    (BGR) at 1/k of the full size (k = 1 or 2).

    sRGB (IEC 61966-2-1) is 1.055 x^(1/2.4) - 0.055 above its toe, and (a c)^(1/2.4) =
    a^(1/2.4) c^(1/2.4): so the power is taken of the chromaticity at its own (k^2 times
    smaller) size and of the one-channel albedo, and their product P gives the codes by one
    saturating linear conversion; the toe pixels (P < SRGB_TOE, codes 0-10) are looked up from
    P. Within one code of the exact curve, with a fifth fewer full-size passes than a 16-bit
    look-up."""
    h, w = albedo.shape
    k = max(1, int(round(full_height / colour.shape[0])))
    c0, c1 = r0 // k, min(colour.shape[0], -(-(r0 + h) // k))
    chroma = colour[c0:c1].astype(np.float32)
    inv_y = cv2.max(cv2.transform(chroma, LUMA_BGR), 1.0)
    cv2.divide(np.float32(1.0 / scale), inv_y, dst=inv_y)
    cv2.multiply(chroma, cv2.merge([inv_y, inv_y, inv_y]), dst=chroma)
    cv2.pow(chroma, 1 / 2.4, dst=chroma)
    chroma = cv2.cvtColor(chroma, cv2.COLOR_BGR2RGB)
    if k > 1:
        chroma = cv2.resize(chroma, (chroma.shape[1] * k, chroma.shape[0] * k),
                            interpolation=cv2.INTER_NEAREST)
    top = r0 - c0 * k
    power = np.ascontiguousarray(chroma[top:top + h, :w])
    shade = cv2.pow(cv2.max(albedo, 0.0), 1 / 2.4)
    cv2.multiply(power, cv2.merge([shade, shade, shade]), dst=power)
    flat = power.reshape(h, -1)  # one channel: OpenCV applies a scalar to channel 0 only
    out = cv2.addWeighted(flat, 1.055 * 255, flat, 0.0, -0.055 * 255, dtype=cv2.CV_8U)
    toe = cv2.compare(flat, SRGB_TOE, cv2.CMP_LT)
    if cv2.hasNonZero(toe):
        index = cv2.addWeighted(flat, 255.0 / SRGB_TOE, flat, 0.0, 0.0, dtype=cv2.CV_8U)
        cv2.copyTo(cv2.LUT(index, _TOE8), toe, out)
    return out.reshape(h, w, 3)


def write_albedo_png(path: Path, albedo: np.ndarray, colour: np.ndarray, mask: np.ndarray,
                     ready: Ready | None = None, scale: float | None = None,
                     stage: bool = False, compress: bool = False) -> Path | Staged:
    """albedo.png, 8-bit sRGB colour scaled so `scale` (default: albedo_scale of every 4th
    pixel of every 4th row in the mask) is white. With `ready` (and a `scale` known in
    advance), each band waits until its rows are solved."""
    if scale is None:
        scale = albedo_scale(albedo[::4, ::4][mask[::4, ::4]])
    shape = (*albedo.shape, 3)
    level = _png_level(shape, compress)

    def band(r0: int, r1: int) -> np.ndarray:
        if ready is not None:
            ready(r1)
        return albedo_srgb_band(albedo[r0:r1], colour, r0, albedo.shape[0], scale)

    return _save(path, lambda handle: write_png_bands(handle, shape, np.uint8, band, level),
                 stage)


RESIDUAL_STEP = 0.001  # residual.png: relative residual per code


def write_residual_png(path: Path, residual: np.ndarray, inliers: np.ndarray,
                       ready: Ready | None = None, stage: bool = False) -> Path | Staged:
    """residual.png (module docstring), deflated; with `ready`, streamed as rows are solved."""

    def band(r0: int, r1: int) -> np.ndarray:
        if ready is not None:
            ready(r1)
        coded = cv2.convertScaleAbs(residual[r0:r1], alpha=1.0 / RESIDUAL_STEP, beta=1.0)
        return cv2.bitwise_and(coded, cv2.compare(inliers[r0:r1], 3, cv2.CMP_GE))

    return _save(path, lambda handle: write_png_bands(handle, residual.shape, np.uint8, band,
                                                      1), stage)


def write_inliers_png(path: Path, inliers: np.ndarray, ready: Ready | None = None,
                      stage: bool = False) -> Path | Staged:
    """inliers.png (module docstring), deflated; with `ready`, streamed as rows are solved."""

    def band(r0: int, r1: int) -> np.ndarray:
        if ready is not None:
            ready(r1)
        return inliers[r0:r1]

    return _save(path, lambda handle: write_png_bands(handle, inliers.shape, inliers.dtype,
                                                      band, 1), stage)


class MapReadError(PipelineError, ValueError):
    """A result map that cannot be read back (missing, not a regular file, damaged)."""


def _read_map(path: Path) -> np.ndarray:
    """A result PNG through the guarded reader (decode_guard.read_image): the folder may be a
    stick's foreign session, where residual.png can be a FIFO or claim 60000 x 60000."""
    return read_image(path, cv2.IMREAD_UNCHANGED, MapReadError, "map")


def read_residual_png(path: Path) -> np.ndarray:
    """residual.png back as relative residuals (float32; nan where unsolved)."""
    code = _read_map(path)
    out = (code.astype(np.float32) - 1.0) * np.float32(RESIDUAL_STEP)
    out[code == 0] = np.nan
    return out


DEPTH_FAR_CODE = 4096  # depth.png: the farthest solved point's code (0 is the background)


def write_depth_png(path: Path, depth: np.ndarray, solved: np.ndarray
                    ) -> tuple[Path, dict[str, float]]:
    """depth.png (module docstring): the solved range from code 65535 (nearest, white) down
    to DEPTH_FAR_CODE (farthest, dark grey), so a viewer shows near bright and the background
    (0) apart from the far end; z = offset + (code - 1) x step with a negative step. Returns
    the file and {"offset": ..., "step": ...} for result.json."""
    values = depth[solved]
    low = float(values.min()) if values.size else 0.0
    high = float(values.max()) if values.size else 0.0
    step = -(high - low) / (65535.0 - DEPTH_FAR_CODE) if high > low else -1.0
    offset = high - (DEPTH_FAR_CODE - 1) * step
    coded = np.zeros(depth.shape, np.uint16)
    coded[solved] = np.clip(np.round((values - offset) / step) + 1, DEPTH_FAR_CODE,
                            65535).astype(np.uint16)
    written = atomic_write_with(path, lambda handle: write_png_bands(
        handle, depth.shape, np.uint16, lambda r0, r1: coded[r0:r1], 1))
    return written, {"offset": offset, "step": step}


def read_depth_png(path: Path, info: dict[str, float]) -> np.ndarray:
    """depth.png back as float32 depth (0 where unsolved), with result.json's "depth_png"."""
    code = _read_map(path)
    if code.dtype != np.uint16 or code.ndim != 2:
        raise ValueError(f"{path}: not a 16-bit one-channel depth map")
    depth = info["offset"] + (code.astype(np.float32) - 1.0) * np.float32(info["step"])
    depth[code == 0] = 0.0
    return depth


def read_normal_png(path: Path) -> np.ndarray:
    """normal.png back as float32 unit normals (H, W, 3), zeros where unsolved."""
    bgr = _read_map(path)
    if bgr.ndim != 3 or bgr.dtype != np.uint16:
        raise ValueError(f"{path}: not a 16-bit RGB normal map")
    rgb = np.ascontiguousarray(bgr[..., ::-1])
    normal = rgb.astype(np.float32) / np.float32(32767.5) - np.float32(1.0)
    normal[~np.any(rgb, axis=2)] = 0.0
    return normal


def read_normal_map(results: Path) -> tuple[np.ndarray, Path]:
    """A result folder's normals: normal.npy where the full maps were written, else
    normal.png; returns them and the file read."""
    path = Path(results) / "normal.npy"
    if path.is_file():
        return np.load(path), path
    path = path.with_suffix(".png")
    return read_normal_png(path), path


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


def write_lp(path: Path, images: Sequence[Path], lights: np.ndarray,
             stage: bool = False, folder: Path | None = None) -> Path | Staged:
    """RTI light-position file; image names relative to `folder`, the folder the file is
    read from (default: the .lp file's; a staged file gives the one it is published to)."""
    base = Path(folder if folder is not None else Path(path).parent).resolve()
    lines = [str(len(images))]
    for image, light in zip(images, lights, strict=True):
        name = Path(os.path.relpath(Path(image).resolve(), base))
        lines.append(f"{name.as_posix()} {light[0]:.6f} {light[1]:.6f} {light[2]:.6f}")
    data = ("\n".join(lines) + "\n").encode("utf-8")
    return _save(path, lambda handle: handle.write(data), stage)
