"""Small pictures of a result for the viewer page: pure functions over arrays.

Every map is reduced by an integer factor with area averaging (OpenCV INTER_AREA, whose
integer-factor path is one pass) to the viewer's size as it is stored, float values or PNG
codes, never converted at full size (`reduce_coded`): the stored code is 0 outside the solved
pixels, so the footprint's mean divided by its solved share (`solved_share`, computed once)
is the mean over its solved pixels, turned into values on the small array. The pictures are
made from those small arrays; colour images come back in OpenCV's channel order (BGR, BGRA)
for `encode`. Colours are averaged in
linear light and encoded with the sRGB curve (IEC 61966-2-1), the tone mapping the page uses
too: shaded = linear albedo x max(0, n . l), then sRGB (`relight`, the thumbnail, follows the
page's formula so that a test can predict what the page draws).
"""

from __future__ import annotations

import base64

import cv2
import numpy as np

from smartflash.pipeline.photometry.load import FULL_SCALE, SRGB_LUT16

# linear 16-bit -> 8-bit sRGB code, for the reduced colour pictures
_LINEAR16_TO_SRGB8 = np.round(255 * np.where(
    (x := np.arange(FULL_SCALE + 1) / FULL_SCALE) <= 0.0031308, 12.92 * x,
    1.055 * x ** (1 / 2.4) - 0.055)).astype(np.uint8)
del x
MIN_SOLVED = 3  # inliers a pixel needs to count as solved (as in normal.png)
FRAME_LONG_SIDE = 320  # the captured frames strip
_ONES3 = np.ones((1, 3), np.float32)  # cv2.transform: the sum of three channels


def viewer_size(width: int, height: int, long_side: int) -> tuple[int, int]:
    """(w, h): the size reduced by the smallest whole factor that brings the long side to at
    most `long_side` (never enlarged)."""
    factor = max(1, -(-max(width, height) // long_side))
    return max(1, round(width / factor)), max(1, round(height / factor))


def solved_share(inliers: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w) float32: the share of each output pixel's footprint that was solved (at least
    MIN_SOLVED samples used)."""
    solved = cv2.compare(np.asarray(inliers), MIN_SOLVED, cv2.CMP_GE)
    return cv2.resize(solved, size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255


def linear_to_srgb8(linear: np.ndarray) -> np.ndarray:
    """sRGB codes (uint8) of linear values in [0, 1] (clipped)."""
    codes = np.clip(np.asarray(linear, np.float32) * FULL_SCALE + 0.5, 0, FULL_SCALE)
    return _LINEAR16_TO_SRGB8[codes.astype(np.uint16)]


def srgb8_to_linear(codes: np.ndarray) -> np.ndarray:
    """Linear values in [0, 1] (float32) of 8-bit sRGB codes."""
    return SRGB_LUT16[codes].astype(np.float32) / FULL_SCALE


def reduce_coded(data: np.ndarray, share: np.ndarray, base: float = 0.0, step: float = 1.0,
                 offset: float = 0.0) -> np.ndarray:
    """(h, w[, c]) float32 values, offset + (code - base) x step, of the mean code over the
    solved part of each output pixel's footprint; 0 where none of it was solved. `data` is
    the full-size map as stored (float or integer codes), 0 outside the solved pixels."""
    h, w = share.shape
    mean = cv2.resize(np.asarray(data), (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
    weight = share if mean.ndim == 2 else share[..., None]
    values = offset + (mean / np.maximum(weight, 1e-6) - base) * step
    return np.where(weight > 0, values, 0.0).astype(np.float32)


def reduce_normal(small: np.ndarray, share: np.ndarray) -> np.ndarray:
    """(h, w, 4) uint8 BGRA of reduced normals (any length: `reduce_coded` or a plain area
    mean, photometric frame) made unit again, coded (n + 1) / 2 like normal.png; alpha 255
    where at least half the footprint was solved (`share`), else 0 (the page draws no
    surface there). OpenCV passes throughout (a third of the time of the numpy ones)."""
    length = cv2.sqrt(cv2.transform(cv2.multiply(small, small), _ONES3))
    keep = cv2.bitwise_and(cv2.compare(share, 0.5, cv2.CMP_GE),
                           cv2.compare(length, 1e-6, cv2.CMP_GT))
    scale = cv2.divide(127.5, cv2.max(length, 1e-6))
    coded = cv2.convertScaleAbs(cv2.multiply(small, cv2.merge([scale, scale, scale])),
                                beta=127.5)
    bgra = cv2.cvtColor(cv2.bitwise_and(coded, coded, mask=keep), cv2.COLOR_RGB2BGRA)
    bgra[..., 3] = keep
    return bgra


def decode_normal(bgra: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (h, w, 3, photometric frame) and the solved mask of a `reduce_normal`
    picture, as the page decodes them."""
    rgb = bgra[..., 2::-1].astype(np.float32) / 255.0 * 2.0 - 1.0
    length = np.maximum(np.linalg.norm(rgb, axis=2, keepdims=True), 1e-6)
    return rgb / length, bgra[..., 3] >= 128


def reduce_srgb(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """An 8-bit sRGB picture reduced to `size`, averaged in linear light."""
    if image.shape[1] == size[0] and image.shape[0] == size[1]:
        return image
    linear = cv2.LUT(image, SRGB_LUT16) if image.dtype == np.uint8 else image
    return _LINEAR16_TO_SRGB8[cv2.resize(linear, size, interpolation=cv2.INTER_AREA)]


def frame_picture(codes: np.ndarray, long_side: int) -> np.ndarray:
    """A small picture of a frame's 8-bit sRGB colour codes (BGR): block means of the codes
    to about twice `long_side` (what a JPEG decoder's DCT scaling does), then averaged in
    linear light (`reduce_srgb`); about 12 ms of CPU for a half-size 18 MP frame, a quarter
    of decoding the file again at 1/8 (50 ms)."""
    h, w = codes.shape[:2]
    middle = viewer_size(w, h, 2 * long_side)
    if middle != (w, h):
        codes = cv2.resize(codes, middle, interpolation=cv2.INTER_AREA)
    return reduce_srgb(codes, viewer_size(w, h, long_side))


def relight(normal_bgra: np.ndarray, albedo_bgr: np.ndarray, light: np.ndarray) -> np.ndarray:
    """The page's Lambertian relighting: sRGB(linear albedo x max(0, n . l)), black where
    unsolved. `light` is a unit direction (photometric frame)."""
    normal, solved = decode_normal(normal_bgra)
    shade = np.maximum(normal @ np.asarray(light, np.float32), 0.0) * solved
    return linear_to_srgb8(srgb8_to_linear(albedo_bgr) * shade[..., None])


def shaded_depth(z: np.ndarray, share: np.ndarray, spacing: float) -> np.ndarray:
    """Hill shading of a reduced depth map (`reduce_coded`; camera z, larger = farther) lit
    from the upper left, in BGR, where the whole footprint was solved; `spacing` is one output
    pixel's width in the depth's units, so slopes are true (central differences)."""
    keep = (share > 0.99) & np.isfinite(z)
    z = np.where(keep, z, 0.0).astype(np.float32)
    dz_du = cv2.Sobel(z, cv2.CV_32F, 1, 0, ksize=1, scale=0.5 / spacing)
    dz_dv = cv2.Sobel(z, cv2.CV_32F, 0, 1, ksize=1, scale=0.5 / spacing)
    # normal (dz/du, -dz/dv, 1) / |.|: height = -z (toward the camera); image v grows
    # downward, photometric y upward
    light = np.array([-0.45, 0.55, 0.70])
    light /= np.linalg.norm(light)
    facing = cv2.addWeighted(dz_du, light[0], dz_dv, -light[1], light[2])
    length = cv2.sqrt(cv2.add(cv2.add(cv2.multiply(dz_du, dz_du), cv2.multiply(dz_dv, dz_dv)),
                              1.0))
    shade = np.clip(cv2.divide(facing, length), 0.0, 1.0) * keep
    grey = linear_to_srgb8(0.04 + 0.96 * shade) * keep
    return cv2.merge([grey, grey, grey])


def colour_map(values: np.ndarray, keep: np.ndarray, top: float,
               colormap: int = cv2.COLORMAP_VIRIDIS) -> np.ndarray:
    """Reduced `values` from 0 to `top` through an OpenCV colour map, black outside `keep`."""
    scaled = np.clip(values / max(top, 1e-12), 0.0, 1.0)
    out = cv2.applyColorMap(np.round(scaled * 255).astype(np.uint8), colormap)
    out[~keep] = 0
    return out


def encode(image: np.ndarray, kind: str, quality: int = 90) -> bytes:
    """PNG (lossless, fast deflate) or JPEG bytes of an OpenCV-order image."""
    if kind == "png":
        # zlib's run-length strategy: faster than the default and a quarter smaller on
        # the viewer's normal map (18 MP: 0.14 s, 1.3 MB against 0.20 s, 1.7 MB)
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1,
                                               cv2.IMWRITE_PNG_STRATEGY,
                                               cv2.IMWRITE_PNG_STRATEGY_RLE])
    else:
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {kind} picture")
    return buf.tobytes()


def data_uri(data: bytes, kind: str) -> str:
    """`data` as a data: URI (RFC 2397) of image/png or image/jpeg."""
    mime = "image/png" if kind == "png" else "image/jpeg"
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


DEPTH_GRID_SIDE = 1024   # the long side of the depth the page measures profiles on


def depth_grid(depth: np.ndarray, share: np.ndarray, long_side: int = DEPTH_GRID_SIDE
               ) -> tuple[np.ndarray, float, float]:
    """A reduced depth (`reduce_coded`, valid where `share` > 0) as 16-bit codes in an 8-bit
    BGR picture the page reads back losslessly from a PNG: red = high byte, green = low
    byte, code 0 = unsolved, value = offset + (code - 1) x step. Reduced again by a whole
    factor to at most `long_side` (means over the solved part of each footprint)."""
    h, w = share.shape
    size = viewer_size(w, h, long_side)
    weight = cv2.resize(share, size, interpolation=cv2.INTER_AREA)
    mean = cv2.resize(np.where(share > 0, depth * share, 0).astype(np.float32), size,
                      interpolation=cv2.INTER_AREA)
    keep = weight > 0.5
    z = np.where(keep, mean / np.maximum(weight, 1e-6), 0.0)
    low, high = (float(z[keep].min()), float(z[keep].max())) if keep.any() else (0.0, 0.0)
    step = max(high - low, 1e-9) / 65534.0
    codes = np.where(keep, 1 + np.round((z - low) / step), 0).astype(np.uint16)
    picture = cv2.merge([np.zeros_like(codes, np.uint8), (codes & 255).astype(np.uint8),
                         (codes >> 8).astype(np.uint8)])
    return picture, low, step
