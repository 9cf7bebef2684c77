"""Simulated camera: pinhole optics with radial distortion, a noisy sensor and the image encoders.

Geometry follows OpenCV's model (Bradski & Kaehler, "Learning OpenCV", ch. 11; OpenCV
`calib3d` docs): a point (X, Y, Z) in the camera frame (x right, y down, z forward, mm) maps to
x = X/Z, y = Y/Z, then x_d = x (1 + k1 r^2 + k2 r^4) with r^2 = x^2 + y^2, then
u = fx x_d + cx, v = fy y_d + cy, pixel centres at integer coordinates.

The lens vignettes (`Vignetting`): the image-plane illuminance of a uniform scene falls as
cos^4 of the field angle (natural vignetting: Ray, "Applied Photographic Optics", ch. 5) times
the lens's own falloff (the barrel's mechanical vignetting and the pupil's aberrations), a
polynomial 1 + k1 r^2 + k2 r^4 + k3 r^6 in the image radius r normalised to the half-diagonal,
the form lens-profile databases use (lensfun's "pa" model). The shipped twin's lens reaches
0.8 at the corner at f/8 on its own, 0.62 with the cos^4 term; the renderers apply it to the
luminance they hand to the sensor (the sensor's q is the on-axis value).

The sensor turns scene luminance into a linear signal in physical units (EMVA 1288 model for
the noise): the lens makes the image-plane exposure H = q L t / N^2 lux s of a scene of
luminance L cd/m^2 at f-number N and shutter t (q = 0.65 on the axis; ISO 12232:2019 annex,
ISO 2720), the pixel collects H * full_well * S0 / 78 electrons (its full well fills at the
ISO 12232 saturation exposure H_sat = 78 / S0 lux s of the base ISO S0 = 100), Poisson shot
noise (normal approximation, exact for the counts met here) and Gaussian read noise are
added, the analog gain S / S0 of ISO S applies, and the output clips at full scale. With the
1200D's 4.3 um pixels (18.5 um^2) that is 1,730 e- per lux s per um^2, i.e. an effective
quantum efficiency of about 0.18 through the colour filters for white light (~9.4e15 photons
per lumen at 300 lm/W), as an APS-C CMOS of 2014 has. Output is a float in [0, 1]
(1 = saturation), written either as 16-bit linear PNG (standing in for RAW) or through the
sRGB curve (IEC 61966-2-1) as an 8-bit JPEG, which is what the camera's own JPEG engine
approximately does.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from smartflash.core.config import default_config_text
from smartflash.core.exposure import ISO_SATURATION_LUX_S, Q_LENS, parse_seconds
from smartflash.core.shutter import true_seconds

CANON_1200D_SIZE = (5184, 3456)
CANON_1200D_PIXEL_MM = 0.0043
DEFAULT_LENS_MM = 35.0
IMAGE_FORMATS = ("jpeg", "linear")


@dataclass(frozen=True)
class Vignetting:
    """Relative illumination of the image plane: cos^4 of the field angle (if `natural`) times
    1 + k1 r^2 + k2 r^4 + k3 r^6, r = image radius / half-diagonal (1 at the corners)."""

    k1: float = -0.12
    k2: float = -0.08
    k3: float = 0.0
    natural: bool = True

    def factor(self, camera: CameraModel, rows: slice | None = None) -> np.ndarray:
        """(h, W) float32 relative illumination of the pixel centres of `rows`."""
        rows = rows or slice(0, camera.height)
        v, u = np.mgrid[rows, 0:camera.width].astype(float)
        half_diagonal2 = ((camera.width / 2.0) ** 2 + (camera.height / 2.0) ** 2)
        r2 = ((u - camera.cx) ** 2 + (v - camera.cy) ** 2) / half_diagonal2
        out = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        if self.natural:
            xd, yd = (u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy
            x, y = camera.undistort(xd, yd)
            out /= (1.0 + x * x + y * y) ** 2              # cos^4 = 1 / (1 + tan^2)^2
        return out.astype(np.float32)


NO_VIGNETTING = Vignetting(0.0, 0.0, 0.0, natural=False)


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics (pixels) with OpenCV radial distortion k1, k2, and the lens's
    vignetting (none unless given; `canon_1200d` gives the twin's lens its own)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    vignetting: Vignetting = NO_VIGNETTING

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera size must be positive, got {self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def canon_1200d(cls, lens_mm: float = DEFAULT_LENS_MM, k1: float = 0.0,
                    k2: float = 0.0, vignetting: Vignetting | None = None) -> CameraModel:
        """Canon EOS 1200D (5184x3456, 4.3 um pixels) behind a lens of `lens_mm` focal length
        that vignettes as `vignetting` (default: the twin's lens at f/8, `Vignetting()`)."""
        w, h = CANON_1200D_SIZE
        f = lens_mm / CANON_1200D_PIXEL_MM
        return cls(w, h, f, f, (w - 1) / 2.0, (h - 1) / 2.0, k1, k2,
                   Vignetting() if vignetting is None else vignetting)

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        """Distortion coefficients in OpenCV order (k1, k2, p1, p2, k3)."""
        return np.array([self.k1, self.k2, 0.0, 0.0, 0.0])

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same camera binned to `width` x `height` (same field of view, same distortion).

        Pixel centres move as (c + 0.5) * s - 0.5, so the image corners stay at the corners.
        """
        sx, sy = width / self.width, height / self.height
        return replace(self, width=int(width), height=int(height), fx=self.fx * sx,
                       fy=self.fy * sy, cx=(self.cx + 0.5) * sx - 0.5,
                       cy=(self.cy + 0.5) * sy - 0.5)

    def relative_illumination(self, rows: slice | None = None) -> np.ndarray:
        """(h, W) vignetting factor of the pixel centres of `rows` (1 = no light lost)."""
        return self.vignetting.factor(self, rows)

    def vignetting_record(self) -> dict[str, float | bool]:
        """The lens's vignetting as rig.json records the truth."""
        v = self.vignetting
        return {"model": "cos^4 x (1 + k1 r^2 + k2 r^4 + k3 r^6), r = radius / half-diagonal",
                "natural_cos4": v.natural, "k1": v.k1, "k2": v.k2, "k3": v.k3}

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply radial distortion to normalised image coordinates."""
        r2 = x * x + y * y
        factor = 1.0 + r2 * (self.k1 + self.k2 * r2)
        return x * factor, y * factor

    def undistort(self, xd: np.ndarray, yd: np.ndarray,
                  iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
        """Invert `distort` by fixed-point iteration (converges for the mild k1, k2 of lenses)."""
        if self.k1 == 0.0 and self.k2 == 0.0:
            return xd, yd
        x, y = xd, yd
        for _ in range(iterations):
            r2 = x * x + y * y
            factor = 1.0 + r2 * (self.k1 + self.k2 * r2)
            x, y = xd / factor, yd / factor
        return x, y

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """Project (..., 3) camera-frame points to (..., 2) pixel coordinates (u, v)."""
        p = np.asarray(points_mm, dtype=float)
        if p.shape[-1] != 3:
            raise ValueError(f"points must have shape (..., 3), got {p.shape}")
        if np.any(p[..., 2] <= 0):
            raise ValueError("cannot project points at or behind the camera (z <= 0)")
        xd, yd = self.distort(p[..., 0] / p[..., 2], p[..., 1] / p[..., 2])
        return np.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], axis=-1)

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Unit viewing rays (..., 3) in the camera frame through pixel coordinates (u, v)."""
        xd = (np.asarray(u, dtype=float) - self.cx) / self.fx
        yd = (np.asarray(v, dtype=float) - self.cy) / self.fy
        x, y = self.undistort(xd, yd)
        d = np.stack([x, y, np.ones_like(x)], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def pixel_rays(self, rows: slice | None = None) -> np.ndarray:
        """Rays (h, W, 3) through the pixel centres of the image rows `rows` (default: all)."""
        rows = rows or slice(0, self.height)
        v, u = np.mgrid[rows, 0:self.width]
        return self.rays(u.astype(float), v.astype(float))


@dataclass(frozen=True)
class Exposure:
    """The camera's exposure settings: f-number, ISO speed, shutter time (s)."""

    aperture: float
    iso: float
    shutter_s: float

    def __post_init__(self) -> None:
        if self.aperture <= 0 or self.iso <= 0 or self.shutter_s <= 0:
            raise ValueError(f"exposure needs f-number, ISO and shutter > 0, got "
                             f"f/{self.aperture}, ISO {self.iso}, {self.shutter_s} s")

    @classmethod
    def from_camera_config(cls, camera: Any) -> Exposure:
        """The exposure of a [camera] config section (an object or a mapping); a setting
        left empty (the camera's own) counts as the shipped default."""
        shipped = tomllib.loads(default_config_text())["camera"]

        def get(key: str) -> str:
            value = camera.get(key) if isinstance(camera, dict) else getattr(camera, key, "")
            return str(value or shipped[key])

        nominal = parse_seconds(get("shutter_speed")) or parse_seconds(shipped["shutter_speed"])
        return cls(float(get("aperture")), float(get("iso")), true_seconds(float(nominal)))

    @classmethod
    def shipped(cls) -> Exposure:
        """The shipped config's exposure (what the twin renders at unless told otherwise)."""
        return cls.from_camera_config({})


@dataclass(frozen=True)
class ShutterTiming:
    """A focal-plane shutter's timing error: the curtains' travel varies by about the same
    time at every speed, `jitter_s` rms, so the error in stops grows at fast speeds: 30 us is
    1/6 stop (12 %) at 1/4000 s, 0.04 stop at 1/1000 s and 0.002 stop at 1/30 s. The speed
    itself is the APEX power of two behind the label (core/shutter.py)."""

    jitter_s: float = 30e-6

    def actual(self, seconds: float, rng: np.random.Generator | None) -> float:
        """The time one exposure of nominal `seconds` really lasts (`seconds` without rng)."""
        if rng is None or self.jitter_s <= 0:
            return seconds
        return float(max(seconds + rng.normal(0.0, self.jitter_s), 0.5 * seconds))


@dataclass(frozen=True)
class Sensor:
    """Linear CMOS sensor (EMVA 1288) behind a lens (ISO 12232 exposure relation).

    `full_well_e` electrons fill full scale at `base_iso`; `read_noise_e` is the read noise;
    defaults are of the order of the 1200D's APS-C sensor (4.3 um pixels).
    """

    full_well_e: float = 25000.0
    read_noise_e: float = 3.0
    base_iso: float = 100.0
    pixel_um: float = CANON_1200D_PIXEL_MM * 1000.0
    q: float = Q_LENS

    def electrons_per_lux_s(self) -> float:
        """Electrons a pixel collects per lux s of image-plane exposure."""
        return self.full_well_e * self.base_iso / ISO_SATURATION_LUX_S

    def expose(self, luminance: np.ndarray, exposure: Exposure,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """Linear signal in [0, 1] (float32) of a frame of scene `luminance` (cd/m^2).

        With `rng=None` the result is noise-free (the mean signal), still clipped.
        """
        lux_s = np.float32(self.q * exposure.shutter_s / exposure.aperture ** 2)
        electrons = np.array(luminance, dtype=np.float32)   # a fresh array, worked in place
        electrons *= lux_s * np.float32(self.electrons_per_lux_s())
        np.maximum(electrons, 0.0, out=electrons)
        if rng is not None:
            sigma = electrons + np.float32(self.read_noise_e ** 2)
            np.sqrt(sigma, out=sigma)
            noise = rng.standard_normal(electrons.shape, dtype=np.float32)
            noise *= sigma
            electrons += noise
        electrons *= np.float32(exposure.iso / self.base_iso / self.full_well_e)
        return np.clip(electrons, 0.0, 1.0, out=electrons)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB transfer function, linear [0, 1] -> encoded [0, 1]."""
    x = np.clip(np.asarray(linear, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """Inverse sRGB transfer function, encoded [0, 1] -> linear [0, 1]."""
    x = np.clip(np.asarray(encoded, dtype=np.float32), 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def _to_bgr(image: np.ndarray) -> np.ndarray:
    return image[..., ::-1] if image.ndim == 3 else image


_LUT_BITS = 16
# 8-bit sRGB code of each 16-bit linear level, as a camera's JPEG engine tabulates its curve.
_SRGB8_LUT = np.round(srgb_encode(np.arange(2 ** _LUT_BITS) / (2 ** _LUT_BITS - 1)) * 255.0
                      ).astype(np.uint8)


def quantise(linear: np.ndarray, image_format: str) -> np.ndarray:
    """The stored samples of a linear [0, 1] image: 8-bit sRGB codes for "jpeg" (through a
    16-bit lookup table), 16-bit linear codes for "linear" (so large frames can be quantised
    band by band)."""
    if image_format == "jpeg":
        return _SRGB8_LUT[quantise(linear, "linear")]
    if image_format == "linear":
        return np.round(np.clip(linear, 0.0, 1.0) * 65535.0).astype(np.uint16)
    raise ValueError(f"image format must be one of {IMAGE_FORMATS}, got {image_format!r}")


def encode_samples(samples: np.ndarray, quality: int = 95) -> bytes:
    """JPEG (uint8 sRGB codes) or 16-bit PNG (uint16 linear codes) bytes of `quantise` output.

    JPEG chroma is kept at full resolution (4:4:4, as in a camera's finest JPEG setting) so
    that colour edges survive the round trip to linear within quantisation.
    """
    bgr = np.ascontiguousarray(_to_bgr(samples))
    if samples.dtype == np.uint8:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality),
                                             cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                                             cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
    elif samples.dtype == np.uint16:
        # Fast deflate. Not stored (level 0): a stored 18 MP PNG is ~170 kB larger than its
        # samples (chunk and block headers), more than a fixed-size file slot allows for.
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        raise ValueError(f"samples must be uint8 or uint16, got {samples.dtype}")
    if not ok:
        raise RuntimeError("OpenCV failed to encode the image")
    return buf.tobytes()


def encode_jpeg(linear: np.ndarray, quality: int = 95) -> bytes:
    """sRGB-encode a linear [0, 1] image (H x W grey or H x W x 3 RGB) and JPEG it."""
    return encode_samples(quantise(linear, "jpeg"), quality)


def encode_png16(linear: np.ndarray) -> bytes:
    """Write a linear [0, 1] image as a 16-bit PNG holding linear values (stands in for RAW)."""
    return encode_samples(quantise(linear, "linear"))


def encode_image(linear: np.ndarray, image_format: str, quality: int = 95) -> bytes:
    """Encode as "jpeg" (sRGB 8-bit) or "linear" (16-bit linear PNG)."""
    return encode_samples(quantise(linear, image_format), quality)


def file_extension(image_format: str) -> str:
    """File name extension for an image format of `encode_image`."""
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"image format must be one of {IMAGE_FORMATS}, got {image_format!r}")
    return "jpg" if image_format == "jpeg" else "png"


def decode_image(data: bytes) -> np.ndarray:
    """Decode bytes of `encode_image` back to a linear float32 image (RGB order)."""
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError("bytes are not a decodable image")
    image = _to_bgr(image)
    if image.dtype == np.uint16:
        return (image.astype(np.float32) / 65535.0).astype(np.float32)
    return srgb_decode(image.astype(np.float32) / 255.0).astype(np.float32)
