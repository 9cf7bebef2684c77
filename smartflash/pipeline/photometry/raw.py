"""Camera RAW decoded linearly, with headroom, so that nothing is clipped the sensor did not clip.

LibRaw (rawpy) reads the file: the Bayer photosites, the CFA pattern, the black level per
channel, the white level and the as-shot white balance. What a raw converter then does by
default breaks photometric stereo (issue: a sphere solved to 19 deg): its white balance
multiplies red by about 2 with the smallest multiplier set to 1, so a red photosite above half
of the white level passes 65535 and is clipped, and the camera-to-sRGB matrix clips again; no
flag marks those values. Here instead:

- black is subtracted per CFA channel; the colour (for the albedo's colour) is scaled by white
  balance / the largest multiplier, so every multiplier is <= 1 and a value never exceeds what
  the sensor's white level maps to (headroom rather than clipping);
- the values stay in the camera's own raw colour space (no matrix) and linear (no gamma, no
  auto-brightening): any positive weighting of linear channels is proportional to the shading,
  which is all photometric stereo needs;
- the channel the normals are solved from weights every photosite alike, in raw units, with
  no white balance: a photosite's count is Poisson with a mean proportional to the shading
  whatever its filter colour, so their plain sum is the sufficient statistic of the shading
  (the minimum-variance combination, EMVA 1288's shot-noise model). Weighting the
  white-balanced channels by BT.601 instead (R x 2 on a Canon) gives the noisy red sites
  the most weight: on the twin's sphere from its DNGs 0.570 -> 0.537 deg (324x216). The
  luma is the mean of the bilinear demosaic's three planes, so every pixel reads its 3x3
  neighbourhood as before;
- one white balance for every frame of a session (the caller fixes it: the first frame's
  as-shot value or one measured on the gain card), so frames differ only by their light;
- a photosite at or above `RAW_CLIP` of the white level (above black) marks its pixel and the
  neighbours its demosaic reads as saturated.

Memory: the luma is demosaiced (OpenCV bilinear) in row bands and the half-size colour taken
straight from the 2x2 CFA quads, so an 18 MP frame needs its mosaic, one scaled copy and the
outputs, not a full-size RGB image (LibRaw's postprocess would hold two).
"""

from __future__ import annotations

import io
import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from smartflash.core.safe_read import read_regular
from smartflash.pipeline.decode_guard import check_pixels
from smartflash.pipeline.image_read import codec_messages
from smartflash.pipeline.photometry.errors import SolveInputError

RAW_CLIP = 0.98
FULL_SCALE = 65535
BAND_ROWS = 512
# OpenCV names a Bayer pattern by the second row's second and third pixels: an RGGB sensor
# is COLOR_Bayer**BG**2BGR (checked on the twin's DNGs: tests/test_raw.py).
_OPENCV_BAYER = {"RGGB": cv2.COLOR_BayerBG2BGR, "BGGR": cv2.COLOR_BayerRG2BGR,
                 "GRBG": cv2.COLOR_BayerGB2BGR, "GBRG": cv2.COLOR_BayerGR2BGR}


# The solved channel: the demosaiced planes' plain mean in raw units (module docstring).
_PHOTOSITE_MEAN = np.full((1, 3), 1.0 / 3.0)


@dataclass(frozen=True)
class RawImage:
    """A linear decode: grey (H, W) uint16 at the solve size (photosites alike, raw units),
    colour (h, w, 3) uint16 white-balanced BGR at half that size, saturated (H, W) uint8 (255:
    the sensor clipped)."""

    grey: np.ndarray
    colour: np.ndarray
    saturated: np.ndarray


def _open(path: Path):
    """LibRaw opened on the file's bytes (read as a regular file only: core/safe_read.py), its
    header's pixel count checked before anything is unpacked (decode_guard.py)."""
    import rawpy  # imported lazily: LibRaw is only needed for RAW files

    data = read_regular(path, SolveInputError, "RAW file")
    try:
        raw = rawpy.imread(io.BytesIO(data.tobytes()))
    except (rawpy.LibRawError, OSError, ValueError) as err:
        raise SolveInputError(f"{path}: not a RAW file LibRaw can read ({err}); copy it from "
                              "the camera again, or solve the frame's JPEG") from None
    try:
        check_pixels(path, raw.sizes.raw_width, raw.sizes.raw_height, SolveInputError)
    except BaseException:
        raw.close()
        raise
    return raw


# LibRaw's stderr names no file: one unpack at a time, so its line is this file's (the
# unpack is a small part of a RAW decode; the demosaic and the reductions stay parallel).
_UNPACK_ONE_AT_A_TIME = threading.Lock()


def _unpacked(raw, path: Path) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, float]:
    """The CFA letters and indices, the visible Bayer data, black levels and white level;
    SolveInputError in one line where LibRaw fails or complains on stderr (a truncated or
    corrupt file: its own line joins the message instead of a second stderr line)."""
    failure: BaseException | None = None
    with _UNPACK_ONE_AT_A_TIME, codec_messages() as lines:
        try:
            letters, indices = _pattern(raw, path)
            bayer = raw.raw_image_visible
            black = np.asarray(raw.black_level_per_channel, dtype=np.float64)
            white = float(raw.white_level)
        except SolveInputError:
            raise
        except Exception as err:  # LibRaw's unpack errors surface here
            failure = err
    if failure is not None or lines:
        said = "; ".join(line.split(": ", 1)[-1] for line in lines) or str(failure)
        raise SolveInputError(f"{path}: RAW data unreadable ({said}); copy it from the camera "
                              "again, or solve the frame's JPEG")
    return letters, indices, bayer, black, white


def _pattern(raw, path: Path) -> tuple[str, np.ndarray]:
    """The 2x2 CFA as letters ("RGGB") and the colour index of each of its four sites."""
    desc = raw.color_desc.decode("ascii", "replace")
    indices = np.asarray(raw.raw_pattern)
    if indices is None or indices.shape != (2, 2) or raw.num_colors != 3:
        raise SolveInputError(f"{path}: not a 2x2 Bayer RAW (colours {desc!r}); "
                              "only Bayer sensors are supported")
    letters = "".join(desc[i] for i in indices.ravel())
    if letters not in _OPENCV_BAYER:
        raise SolveInputError(f"{path}: unsupported CFA pattern {letters}")
    return letters, indices


def as_shot_white_balance(path: str | Path) -> tuple[float, float, float]:
    """The camera's as-shot white balance multipliers (R, G, B), green = 1."""
    path = Path(path)
    with _open(path) as raw:
        wb = list(raw.camera_whitebalance)[:3]
    if not all(np.isfinite(wb)) or min(wb) <= 0:
        raise SolveInputError(f"{path}: no usable as-shot white balance ({wb}); measure one "
                              "on the gain card (calibration)")
    return (wb[0] / wb[1], 1.0, wb[2] / wb[1])


def decode_raw(path: str | Path, scale: int, white_balance: tuple[float, float, float]
               ) -> RawImage:
    """Decode a Bayer RAW linearly at 1/`scale` size with the (R, G, B) multipliers given."""
    path = Path(path)
    wb = np.asarray(white_balance, dtype=np.float64)
    if wb.shape != (3,) or not np.all(np.isfinite(wb)) or wb.min() <= 0:
        raise ValueError(f"white balance must be three positive numbers, got {white_balance}")
    wb = wb / wb.max()                       # every multiplier <= 1: headroom, never clipping
    with _open(path) as raw:
        letters, indices, bayer, black, white = _unpacked(raw, path)
        h, w = (bayer.shape[0] // 2) * 2, (bayer.shape[1] // 2) * 2
        if h < 2 or w < 2:
            raise SolveInputError(f"{path}: RAW image is empty")
        mosaic = np.empty((h, w), np.uint16)
        clipped = np.zeros((h, w), np.uint8)
        quads = {}
        for i in range(2):
            for j in range(2):
                index = int(indices[i, j])
                site_black = black[index]
                if not white > site_black:
                    raise SolveInputError(f"{path}: white level {white:g} not above black "
                                          f"{site_black:g}")
                gain = FULL_SCALE / (white - site_black)
                site = bayer[i:h:2, j:w:2]
                clipped[i::2, j::2] = (site >= site_black + RAW_CLIP * (white - site_black)
                                       ).view(np.uint8) * np.uint8(255)
                value = site.astype(np.float32)
                value -= np.float32(site_black)
                value *= np.float32(gain)
                value += np.float32(0.5)
                np.clip(value, 0.0, FULL_SCALE, out=value)
                mosaic[i::2, j::2] = value
                quads.setdefault(letters[2 * i + j], []).append((i, j))
    sensor = cv2.merge([_quad_mean(mosaic, quads["B"]), _quad_mean(mosaic, quads["G"]),
                        _quad_mean(mosaic, quads["R"])])
    # A demosaiced pixel reads its 3x3 neighbourhood: a clipped photosite taints all of it.
    saturated = cv2.dilate(clipped, np.ones((3, 3), np.uint8))
    colour = cv2.transform(sensor, np.diag(wb[::-1]))
    if scale == 1:
        grey = _demosaic_luma(mosaic, _OPENCV_BAYER[letters])
    else:
        grey = shrink(cv2.transform(sensor, _PHOTOSITE_MEAN), scale // 2)
        saturated = shrink_flags(saturated, grey.shape)
        colour = shrink(colour, scale if scale < 8 else scale // 2)
    return RawImage(grey=grey, colour=colour, saturated=saturated)


def _quad_mean(mosaic: np.ndarray, sites: list[tuple[int, int]]) -> np.ndarray:
    planes = [mosaic[i::2, j::2] for i, j in sites]
    if len(planes) == 1:
        return np.ascontiguousarray(planes[0])
    return cv2.addWeighted(np.ascontiguousarray(planes[0]), 0.5,
                           np.ascontiguousarray(planes[1]), 0.5, 0.0)


def _demosaic_luma(mosaic: np.ndarray, code: int) -> np.ndarray:
    """Full-size luma of a mosaic, demosaiced band by band (2 rows of overlap each side, an
    even start so the CFA phase is kept)."""
    h, w = mosaic.shape
    grey = np.empty((h, w), np.uint16)
    for top in range(0, h, BAND_ROWS):
        lo, hi = max(0, top - 2), min(h, top + BAND_ROWS + 2)
        bgr = cv2.demosaicing(mosaic[lo:hi], code)
        rows = cv2.transform(bgr, _PHOTOSITE_MEAN)
        end = min(h, top + BAND_ROWS)
        grey[top:end] = rows[top - lo:top - lo + end - top]
    return grey


def shrink(image: np.ndarray, factor: int) -> np.ndarray:
    """`image` reduced by `factor` (area average, sizes rounded up); as is for 1."""
    if factor <= 1:
        return image
    h, w = image.shape[:2]
    return cv2.resize(image, (max(1, -(-w // factor)), max(1, -(-h // factor))),
                      interpolation=cv2.INTER_AREA)


def shrink_flags(flags: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """255/0 flags (H, W) reduced to `shape` (h, w): a reduced pixel is flagged where any
    pixel of its block is (its area mean is above 0)."""
    small = cv2.resize(flags, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    return cv2.compare(small, 0, cv2.CMP_GT)
