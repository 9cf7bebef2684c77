"""A Polynomial Texture Map (PTM_FORMAT_LRGB) fitted from the RTI frames, for RTIViewer.

The model and the file follow Malzbender, Gelb & Wolters, "Polynomial Texture Maps"
(SIGGRAPH 2001) and HP Labs' "Polynomial Texture Map (.ptm) File Format" (version 1.2):

    L(lu, lv) = a0 lu^2 + a1 lv^2 + a2 lu lv + a3 lu + a4 lv + a5,   pixel = L x (R, G, B)

with (lu, lv) the light direction's projection on the image plane (x right, y up). The file:
"PTM_1.2", "PTM_FORMAT_LRGB", width, height, six scales, six integer biases (one line each,
ASCII), then the six coefficient bytes of every pixel and then the three colour bytes of every
pixel, both starting at the bottom row (the format's origin is the lower left corner); a
coefficient is (byte - bias) x scale. Here L is on the bytes' scale: pixel = RGB x L / 255.

The fit is each pixel's least squares over the frames, in the frames' sRGB codes (what the
JPEGs hold, as RTIBuilder fits them). On one ring every light has the same elevation, so
lu^2 + lv^2 is the same for all of them and the basis has rank 5 (4 with the fast mode's four
lights at 90 degrees, where lu lv is 0 too): the terms a0, a1 and a5 cannot be told apart. The
free combination is fixed by the Lambertian prediction for the light straight above (lu = lv
= 0, where L = a5): the solved albedo and normal, scaled to the frames by least squares. So
the PTM reproduces the captured lights, the overhead light as the Lambertian model predicts
it, and lights at other elevations are interpolated between the two (beyond the ring's
elevation toward the horizon, extrapolated): read them as a guide, not a measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smartflash.pipeline.photometry.load import LUMA_BGR

LUMA_RGB = LUMA_BGR[0, ::-1].astype(np.float32)  # Rec. 601 weights, R G B
BAND_ROWS = 256


def basis(lights: np.ndarray) -> np.ndarray:
    """(K, 6) rows lu^2, lv^2, lu lv, lu, lv, 1 of unit light directions (photometric)."""
    lu, lv = np.asarray(lights, float)[:, 0], np.asarray(lights, float)[:, 1]
    return np.stack([lu * lu, lv * lv, lu * lv, lu, lv, np.ones_like(lu)], axis=1)


@dataclass
class Ptm:
    """Fitted coefficients (H, W, 6; L on the 0-255 scale) and colour (H, W, 3 uint8 RGB)."""

    coefficients: np.ndarray
    rgb: np.ndarray
    rank: int


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


_SRGB8 = np.round(255 * srgb_encode(np.arange(65536) / 65535.0)).astype(np.uint8)


def srgb8(linear: np.ndarray) -> np.ndarray:
    """8-bit sRGB codes of linear values in [0, 1] (clipped), through a 16-bit table: a
    fifth of the CPU of the curve's power."""
    x = np.asarray(linear, np.float32) * np.float32(65535.0)
    np.clip(x, 0.0, 65535.0, out=x)
    x += np.float32(0.5)
    return _SRGB8[x.astype(np.uint16)]


def srgb_decode(codes: np.ndarray) -> np.ndarray:
    c = np.asarray(codes, np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


_LINEAR8 = srgb_decode(np.arange(256) / 255.0)  # 8-bit sRGB code -> linear


def overhead_prediction(frames: np.ndarray, lights: np.ndarray, normal: np.ndarray,
                        albedo: np.ndarray, solved: np.ndarray) -> np.ndarray:
    """sRGB codes (H, W, 3, 0-1) the Lambertian model predicts under the light straight
    above: albedo x n_z, its scale to the frames fitted by least squares over every frame's
    solved pixels (so neither the LEDs' brightness nor the exposure needs to be known)."""
    lin = _LINEAR8[frames]                                  # (K, H, W, 3)
    y = lin @ LUMA_RGB
    ya = albedo @ LUMA_RGB
    shade = np.clip(np.einsum("hwc,kc->khw", normal, np.asarray(lights, np.float32)), 0, None)
    model = ya[None] * shade
    m = solved[None] & (shade > 0.05)
    k = float(np.sum(y[m] * model[m]) / max(np.sum(model[m] ** 2), 1e-12))
    return srgb_encode(k * albedo * np.clip(normal[..., 2:3], 0, None))


def fit(frames: np.ndarray, lights: np.ndarray, overhead: np.ndarray | None = None) -> Ptm:
    """Fit the LRGB PTM to `frames` (K, H, W, 3) uint8 sRGB RGB under unit `lights` (K, 3);
    `overhead` (H, W, 3, sRGB codes 0-1, overhead_prediction) fixes the terms a ring cannot
    tell apart (module docstring). Pixel by pixel, in row bands."""
    k, h, w, _ = frames.shape
    b = basis(lights)
    u, s, vt = np.linalg.svd(b, full_matrices=True)
    rank = int(np.sum(s > 1e-6 * s[0]))
    pinv = np.linalg.pinv(b, rcond=1e-6)                # (6, K)
    null = vt[rank:].T                                  # (6, d)
    n5 = null[5] if null.size else np.zeros(0)
    fix = overhead is not None and n5.size and float(n5 @ n5) > 1e-9
    coefficients = np.empty((h, w, 6), np.float32)
    rgb = np.empty((h, w, 3), np.uint8)
    for r0 in range(0, h, BAND_ROWS):
        r1 = min(h, r0 + BAND_ROWS)
        codes = frames[:, r0:r1].astype(np.float32) / 255.0            # (K, b, W, 3)
        mean = codes.mean(axis=0)
        top = mean.max(axis=2, keepdims=True)
        chroma = np.where(top > 1e-4, mean / np.maximum(top, 1e-4), 1.0)
        chroma_bytes = np.clip(np.round(chroma * 255), 0, 255).astype(np.uint8)
        rgb[r0:r1] = chroma_bytes
        y_rgb = np.maximum(chroma_bytes.astype(np.float32) / 255.0 @ LUMA_RGB, 1e-3)
        lum = (codes @ LUMA_RGB) / y_rgb[None] * 255.0                  # (K, b, W)
        a = np.einsum("ik,kbw->bwi", pinv, lum)
        if fix:
            target = (overhead[r0:r1] @ LUMA_RGB) / y_rgb * 255.0
            c = (target - a[..., 5])[..., None] * (n5 / float(n5 @ n5))  # (b, W, d)
            a += c @ null.T
        coefficients[r0:r1] = a
    return Ptm(coefficients, rgb, rank)


def quantise(coefficients: np.ndarray) -> tuple[np.ndarray, list[float], list[int]]:
    """Bytes, scales and integer biases with coefficient = (byte - bias) x scale, each
    coefficient's range (with 0) spread over the 256 codes."""
    flat = coefficients.reshape(-1, 6)
    low = np.minimum(np.percentile(flat, 0.01, axis=0), 0.0) if flat.size else np.zeros(6)
    high = np.maximum(np.percentile(flat, 99.99, axis=0), 0.0) if flat.size else np.ones(6)
    scales = np.array([float(f"{x:.6g}") for x in np.maximum((high - low) / 254.0, 1e-6)])
    biases = np.clip(np.ceil(-low / scales), 0, 255).astype(int)
    codes = np.clip(np.round(coefficients / scales + biases), 0, 255).astype(np.uint8)
    return codes, [float(x) for x in scales], [int(x) for x in biases]


def ptm_bytes(ptm: Ptm) -> bytes:
    """The .ptm file (module docstring's layout)."""
    h, w, _ = ptm.coefficients.shape
    codes, scales, biases = quantise(ptm.coefficients)
    header = ("PTM_1.2\nPTM_FORMAT_LRGB\n"
              f"{w}\n{h}\n"
              + "".join(f"{s:g} " for s in scales) + "\n"
              + "".join(f"{b} " for b in biases) + "\n").encode("ascii")
    return header + codes[::-1].tobytes() + ptm.rgb[::-1].tobytes()
