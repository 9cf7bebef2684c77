"""Decode one image into what the solvers need: a luminance-like channel and a colour image.

Intensities must be linear in scene radiance (DESIGN.md "Conventions"): 8-bit JPEG/PNG/TIFF
pass through the inverse of the camera's measured response curve where the calibration has one
(response.py, channel by channel), else the inverse sRGB curve (IEC 61966-2-1), by a look-up
table; 16-bit PNG/TIFF are already linear (a 10-, 12- or 14-bit camera's data stored unscaled
clip at 1023, 4095 or 16383, not at 65535: sensor_clip finds that clip); float TIFF is linear
in [0, 1] (a few values above 1 clip; an image mostly above 1 is refused); camera RAW (CR2,
DNG, ...) is read by LibRaw (rawpy) and scaled linearly with headroom and one white balance
per session, its clipped photosites flagged from the raw white level, its solved channel the
photosites' plain mean (raw.py).

The channel the normals are solved from is the image's luma Y' = 0.299 R' + 0.587 G' +
0.114 B' in the file's own code values, linearised afterwards. For sRGB that is exactly
proportional to the shading: above the curve's linear toe f(x) = 1.055 x^(1/2.4) - 0.055, and
with weights summing to 1, sum_c w_c f(rho_c s) = f(s A) with A = (sum_c w_c rho_c^(1/2.4))^2.4,
so f^-1 of the luma is s x A, a per-pixel constant times the shading, which is all photometric
stereo needs. For JPEG it is also what the file stores (its Y channel). Linear files use the
same weights on linear values. The colour (for the albedo's colour and per-channel saturation)
is kept at half size, where the camera's 4:2:x chroma resolution lies anyway.

A measured response curve is no power law, so that shortcut fails for coloured surfaces (on
the twin's sphere under the "standard" S-curve, noise-free, exact curve: 0.68 deg between the
luma path and per-channel inversion for albedo (0.75, 0.5, 0.3), 2.3 deg for (0.8, 0.3, 0.15);
0.03 deg for grey). With a response the file is decoded in colour, each channel linearised by
its own curve and the solved channel is the BT.601 weighting of the linear channels.

A full-size JPEG is decoded once into its planes by libjpeg-turbo's own API (TurboJPEG, via
PyTurboJPEG, where the system has libturbojpeg): Y at full size and the chroma planes as stored,
with no colour conversion or upsampling; the half-size colour is converted from Y reduced to the
chroma's size. That is one entropy decode, the bulk of any decode: 82 ms for an 18 MP file
against 160 ms for OpenCV's grey decode plus half-size colour decode, the fallback where
TurboJPEG is missing. Reduced previews (1/2, 1/4, 1/8) decode colour once with libjpeg's DCT
scaling (IMREAD_REDUCED_COLOR_*) and take the luma from it.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from smartflash.core.imagefiles import IMAGE_SUFFIXES, JPEG_SUFFIXES, RAW_SUFFIXES
from smartflash.core.safe_read import read_regular
from smartflash.pipeline.decode_guard import (
    check_header,
    jpeg_warning_is_corrupt,
    scan_damage_note,
)
from smartflash.pipeline.image_read import imdecode, opencv_jpeg
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.raw import (
    BAND_ROWS,
    as_shot_white_balance,
    decode_raw,
    shrink,
    shrink_flags,
)

try:
    from turbojpeg import (
        TJCS_CMYK,
        TJCS_YCCK,
        TJERR_WARNING,
        TJPF_GRAY,
        TJSAMP_GRAY,
        TurboJPEG,
    )
except ImportError:  # a desktop without PyTurboJPEG: OpenCV decodes
    TurboJPEG = None

FULL_SCALE = 65535
# OpenCV turns a JPEG by its EXIF Orientation tag for every flag but IMREAD_UNCHANGED. A camera
# pointing down at an object sets that tag from its tilt sensor, at random from frame to frame;
# the solvers and the calibration (K, LED positions) work in the sensor's own rows, as
# TurboJPEG's planes and LibRaw's raw data are. Every decode with such a flag adds this one.
SENSOR_ROWS = cv2.IMREAD_IGNORE_ORIENTATION
_REDUCED_COLOUR = {1: cv2.IMREAD_COLOR | SENSOR_ROWS, 2: cv2.IMREAD_REDUCED_COLOR_2 | SENSOR_ROWS,
                   4: cv2.IMREAD_REDUCED_COLOR_4 | SENSOR_ROWS,
                   8: cv2.IMREAD_REDUCED_COLOR_8 | SENSOR_ROWS}
# Luma weights in OpenCV's BGR order (BT.601, as JPEG's Y and cv2.COLOR_BGR2GRAY).
LUMA_BGR = np.array([[0.114, 0.587, 0.299]])


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """Inverse sRGB transfer curve (IEC 61966-2-1) of values in [0, 1]."""
    v = np.asarray(values, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


SRGB_LUT16 = np.round(srgb_to_linear(np.arange(256) / 255.0) * FULL_SCALE).astype(np.uint16)


@dataclass
class Decoded:
    """One decoded image in the file's code values: `grey` (H, W) luma at the solve size,
    `colour` (h, w, 3) BGR at half that size (or the same size for 1/8 previews). 8-bit codes
    (`is_srgb`) become linear through `lut` (256 uint16: the inverse sRGB curve, or a measured
    camera response); `saturated` (H, W), where given, marks with 255 the pixels the sensor
    clipped (RAW: from its white level; averaged frames: in any frame)."""

    path: Path
    grey: np.ndarray
    colour: np.ndarray
    is_srgb: bool
    lut: np.ndarray = field(default_factory=lambda: SRGB_LUT16)
    saturated: np.ndarray | None = None
    how: str = ""  # how the codes are made linear (result.json's "linearisation")
    note: str | None = None  # a doubt about the file (decode_guard.scan_damage_note)

    @property
    def linearisation(self) -> str:
        """How this image's codes are made linear, for result.json."""
        return self.how or (SRGB_CURVE if self.is_srgb else LINEAR_FILE)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.grey.shape[0]), int(self.grey.shape[1])

    @property
    def full_code(self) -> int:
        return 255 if self.is_srgb else FULL_SCALE

    def linear(self, code: np.ndarray) -> np.ndarray:
        """Linear uint16 values of code values of this image (grey or colour)."""
        if not self.is_srgb:
            return code
        return cv2.LUT(code, self.lut)


SRGB_CURVE = "8-bit codes through the inverse sRGB curve (IEC 61966-2-1)"
RESPONSE_CURVE = "8-bit codes through the camera's measured response curve, per channel"
LINEAR_FILE = "16-bit or float values, read as linear"


@dataclass(frozen=True)
class DecodeOptions:
    """How to linearise: `response` replaces the inverse sRGB curve for 8-bit files (a
    camera's measured curve, response.py); `white_balance` (R, G, B) is the one fixed white
    balance of a session's RAW frames (None: each file's as-shot value)."""

    response: Any = None
    white_balance: tuple[float, float, float] | None = None
    scan_check: bool = False  # look for damaged JPEG data libjpeg did not report (no checksums)


DEFAULT_OPTIONS = DecodeOptions()


def _decode_raw(path: Path, scale: int, options: DecodeOptions) -> Decoded:
    wb = options.white_balance or as_shot_white_balance(path)
    image = decode_raw(path, scale, wb)
    how = ("RAW photosites less the black level, over the white level; white balance "
           f"{', '.join(f'{v:.4f}' for v in wb)} (R, G, B)")
    return Decoded(path, image.grey, image.colour, is_srgb=False, saturated=image.saturated,
                   how=how)


def _check_jpeg_complete(path: Path, data: np.ndarray) -> None:
    """libjpeg decodes a truncated JPEG with only a warning: require the end-of-image marker.

    Trailing padding after the marker (zeros or 0xFF, as some cameras and the virtual camera
    write) is allowed.
    """
    tail = bytes(data[-65536:]).rstrip(b"\x00").rstrip(b"\xff")
    if not tail.endswith(b"\xff\xd9"):
        raise SolveInputError(f"{path}: truncated JPEG (no end-of-image marker)")


def _read_bytes(path: Path) -> np.ndarray:
    data = read_regular(path, SolveInputError, "image")
    if data.size == 0:
        raise SolveInputError(f"{path}: empty file")
    return data


def _to_bgr(path: Path, image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 4:
        return np.ascontiguousarray(image[..., :3])
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    raise SolveInputError(f"{path}: unsupported channel layout {image.shape}")


# Float values above 1 count as clipped (saturated) highlights; where more than this share of
# them does, the set was not normalised, and clipping would flatten the image instead.
FLOAT_ABOVE_ONE = 0.05
# The full-scale codes of 10-, 12- and 14-bit sensors: machine-vision and scientific cameras
# store their data unscaled in 16-bit files, and what clips there never reaches the 16-bit
# rule's 0.98 x 65535.
SENSOR_CLIP_CODES = (1023, 4095, 16383)
CLIP_PILE = 16  # pixels on such a code, the image's brightest, that show a clip


def sensor_clip(bgr: np.ndarray) -> np.ndarray | None:
    """255 where a 16-bit BGR image clipped at a 10-, 12- or 14-bit sensor's full scale, from
    0.98 of it up (the other paths' rule); None where it shows no such clip. A sensor clips
    many pixels onto exactly its top code; an image that does not clip has few pixels on its
    brightest code, and that code is one of SENSOR_CLIP_CODES only by chance."""
    top = int(bgr.max())
    if top not in SENSOR_CLIP_CODES:
        return None
    brightest = np.max(bgr, axis=2)
    if cv2.countNonZero(cv2.compare(brightest, top, cv2.CMP_EQ)) < CLIP_PILE:
        return None
    return cv2.compare(brightest, int(np.ceil(0.98 * top)), cv2.CMP_GE)


def _from_full(path: Path, bgr: np.ndarray, scale: int) -> Decoded:
    """Grey and half-size colour of a fully decoded (non-JPEG) image."""
    if bgr.dtype == np.float32:
        if not np.all(np.isfinite(bgr)):
            raise SolveInputError(f"{path}: float image contains NaN or infinity")
        above = np.count_nonzero(bgr > 1.0) / bgr.size
        if above > FLOAT_ABOVE_ONE:  # an unnormalised set, not a few clipped highlights
            raise SolveInputError(f"{path}: {100 * above:.0f} % of the float values exceed 1 "
                                  f"(up to {float(bgr.max()):.4g}); float images must be "
                                  "linear in [0, 1]: divide the whole set by one factor")
        bgr = np.round(np.clip(bgr, 0.0, 1.0) * FULL_SCALE).astype(np.uint16)
    if bgr.dtype not in (np.uint8, np.uint16):
        raise SolveInputError(f"{path}: unsupported pixel type {bgr.dtype}")
    clipped = sensor_clip(bgr) if bgr.dtype == np.uint16 else None
    bgr = shrink(bgr, scale)
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    colour = shrink(bgr, 2 if scale < 8 else 1)
    if clipped is not None and clipped.shape != grey.shape:
        clipped = shrink_flags(clipped, grey.shape)
    return Decoded(path, grey, colour, is_srgb=bgr.dtype == np.uint8, saturated=clipped)


if TurboJPEG is not None:
    class WarningTurboJPEG(TurboJPEG):
        """PyTurboJPEG, but a libjpeg warning is kept (per thread) for the caller to judge
        instead of going to Python's warnings, where it would be lost and whose
        `catch_warnings` is not thread-safe for the decode workers. The text is libjpeg's
        first warning: its standard emit_message keeps only the first."""

        def __init__(self) -> None:
            super().__init__()
            self._seen = threading.local()

        def _TurboJPEG__report_error(self, handle) -> None:  # overrides PyTurboJPEG's private
            message = self._TurboJPEG__get_error_string(handle)
            code = self._TurboJPEG__get_error_code
            if code is not None and code(handle) == TJERR_WARNING:
                self._seen.warning = message
                return
            raise OSError(message)

        def planes_and_warning(self, data: np.ndarray, subsample: int, scaling_factor=None
                               ) -> tuple[list[np.ndarray], str | None]:
            """decode_to_yuv_planes (a grey JPEG: its one plane by a grey decode, which
            PyTurboJPEG's plane decode does not size right), and libjpeg's warning (None
            when it gave none)."""
            self._seen.warning = None
            if subsample == TJSAMP_GRAY:
                grey = self.decode(data, pixel_format=TJPF_GRAY, scaling_factor=scaling_factor)
                planes = [grey.reshape(grey.shape[:2])]
            else:
                planes = self.decode_to_yuv_planes(data, scaling_factor=scaling_factor)
            return planes, self._seen.warning


@functools.cache
def turbo_decoder() -> TurboJPEG | None:
    """The system's libjpeg-turbo (libturbojpeg), or None where it is missing."""
    if TurboJPEG is None:
        return None
    try:
        return WarningTurboJPEG()
    except (OSError, RuntimeError):  # library not found, or not one PyTurboJPEG supports
        return None


def _from_planes(path: Path, planes: list[np.ndarray], shape: tuple[int, int],
                 colour_factor: int = 2) -> Decoded:
    """Luma and BGR colour at 1/`colour_factor` of its size from a JPEG's Y (and Cb, Cr)
    planes, any subsampling. OpenCV's YCrCb is JPEG's (JFIF, full-range BT.601)."""
    h, w = shape
    grey = planes[0][:h, :w]
    half = (max(1, -(-w // colour_factor)), max(1, -(-h // colour_factor)))
    y = cv2.resize(grey, half, interpolation=cv2.INTER_AREA) if colour_factor > 1 else grey
    if len(planes) == 1:
        return Decoded(path, grey, cv2.cvtColor(y, cv2.COLOR_GRAY2BGR), is_srgb=True)
    chroma = [p if p.shape[::-1] == half else cv2.resize(p, half, interpolation=cv2.INTER_AREA)
              for p in planes[1:]]
    colour = cv2.cvtColor(cv2.merge([y, chroma[1], chroma[0]]), cv2.COLOR_YCrCb2BGR)
    return Decoded(path, grey, colour, is_srgb=True)


def _decode_jpeg_planes(path: Path, data: np.ndarray, scale: int = 1) -> Decoded | None:
    """The decode at 1/`scale` by TurboJPEG's planes (libjpeg's DCT scaling), or None (no
    TurboJPEG, or a file it does not decode to planes, e.g. CMYK: OpenCV then decodes it or
    reports it). Corrupt data is a SolveInputError naming libjpeg's warning."""
    turbo = turbo_decoder()
    if turbo is None:
        return None
    factor = None if scale == 1 else (1, scale)
    try:
        width, height, subsample, colourspace = turbo.decode_header(data)
    except (OSError, ValueError):  # a header it cannot read: OpenCV reports it
        return None
    if colourspace in (TJCS_CMYK, TJCS_YCCK) or subsample < 0:  # no YUV planes to give
        return None
    try:
        planes, warning = turbo.planes_and_warning(data, subsample, scaling_factor=factor)
    except (OSError, ValueError) as err:  # a readable header, then data it cannot decode
        raise SolveInputError(f"{path}: corrupt JPEG data ({err})") from None
    if warning is not None and jpeg_warning_is_corrupt(warning, data):
        raise SolveInputError(f"{path}: corrupt JPEG data ({warning})")
    shape = (-(-height // scale), -(-width // scale))
    return _from_planes(path, planes, shape, 2 if scale < 8 else 1)


def decode_image(path: str | Path, scale: int = 1,
                 options: DecodeOptions = DEFAULT_OPTIONS) -> Decoded:
    """Decode `path` at 1/`scale` size (scale in 1, 2, 4, 8), linearised as `options` say."""
    path = Path(path)
    if scale not in (1, 2, 4, 8):
        raise ValueError(f"preview scale must be 1, 2, 4 or 8, got {scale}")
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise SolveInputError(f"{path}: unsupported image type {path.suffix!r}")
    if suffix in RAW_SUFFIXES:
        return _decode_raw(path, scale, options)
    data = _read_bytes(path)
    check_header(path, data, SolveInputError)
    try:
        if options.response is not None:
            return _decode_through_response(path, data, suffix, scale, options.response)
        decoded = _decode_bytes(path, data, suffix, scale)
        if options.scan_check and scale == 1 and suffix in JPEG_SUFFIXES and decoded.is_srgb:
            decoded.note = scan_damage_note(path, decoded.grey)
        return decoded
    except cv2.error as err:  # OpenCV's own limits and codec failures
        raise SolveInputError(f"{path}: cannot be decoded ({err.err or err})") from None


def _decode_through_response(path: Path, data: np.ndarray, suffix: str, scale: int,
                             response: Any) -> Decoded:
    """An 8-bit file linearised channel by channel through a camera's response curve, the
    solved channel then the BT.601 weighting of the linear channels (module docstring: the
    luma shortcut holds for sRGB only); a pixel with any channel code from the curve's
    `top_code` is marked saturated. Linearised in row bands, so no full-size 16-bit colour
    image is held. Files of more than 8 bits are linear already."""
    if suffix in JPEG_SUFFIXES:
        _check_jpeg_complete(path, data)
        bgr = _opencv_jpeg(path, data, _REDUCED_COLOUR[scale])
    else:
        bgr = _decode(path, data, cv2.IMREAD_UNCHANGED)
        if bgr is not None and bgr.size and bgr.dtype != np.uint8:
            return _from_full(path, _to_bgr(path, bgr), scale)
        bgr = None if bgr is None or bgr.size == 0 else shrink(_to_bgr(path, bgr), scale)
    if bgr is None or bgr.size == 0:
        raise SolveInputError(f"{path}: corrupt or unreadable image")
    top = int(response.top_code)
    saturated = cv2.bitwise_not(cv2.inRange(bgr, (0, 0, 0), (top - 1,) * 3))
    table = response.colour_lut
    factor = 2 if scale < 8 else 1
    h, w = bgr.shape[:2]
    grey = np.empty((h, w), np.uint16)
    colour = np.empty((-(-h // factor), -(-w // factor), 3), np.uint16)
    for top_row in range(0, h, BAND_ROWS):  # bands of even height: the halving stays exact
        linear = cv2.LUT(bgr[top_row:top_row + BAND_ROWS], table)
        grey[top_row:top_row + linear.shape[0]] = cv2.cvtColor(linear, cv2.COLOR_BGR2GRAY)
        half = shrink(linear, factor)
        colour[top_row // factor:top_row // factor + half.shape[0]] = half
    return Decoded(path, grey, colour, is_srgb=False, saturated=saturated, how=RESPONSE_CURVE)


def _decode_bytes(path: Path, data: np.ndarray, suffix: str, scale: int) -> Decoded:
    if suffix in JPEG_SUFFIXES:
        _check_jpeg_complete(path, data)
        planar = _decode_jpeg_planes(path, data, scale)
        if planar is not None:
            return planar
        if scale > 1:
            # Entropy decoding costs the same at any scale: one colour decode, grey from it.
            colour = _opencv_jpeg(path, data, _REDUCED_COLOUR[scale])
            return _from_full(path, colour, 1)
        grey = _opencv_jpeg(path, data, cv2.IMREAD_GRAYSCALE | SENSOR_ROWS)
        colour = _opencv_jpeg(path, data, _REDUCED_COLOUR[2])
        return Decoded(path, grey, colour, is_srgb=True)
    image = _decode(path, data, cv2.IMREAD_UNCHANGED)
    return _from_full(path, _to_bgr(path, image), scale)


def _decode(path: Path, data: np.ndarray, flags: int) -> np.ndarray:
    """OpenCV's decode, guarded (decode_guard.imdecode: planar TIFF, large PNG metadata,
    the codecs' stderr in the one error line)."""
    return imdecode(path, data, flags, SolveInputError)[0]


def _opencv_jpeg(path: Path, data: np.ndarray, flags: int) -> np.ndarray:
    """A JPEG decoded by OpenCV (no TurboJPEG, or a file TurboJPEG gives no planes of), its
    libjpeg warnings captured from stderr and judged as TurboJPEG's are."""
    return opencv_jpeg(path, data, flags, SolveInputError)
