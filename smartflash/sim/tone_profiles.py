"""The twin camera family's JPEG tone curves: measured base curves of real cameras, and the
analytic S-curves.

A camera's JPEG engine maps the linear raw signal to 8-bit codes through its picture style's
tone curve. The measured profiles are darktable's base curve presets (src/iop/basecurve.c,
darktable 2.x): curves fitted to pairs of a camera's raw file and its own JPEG by
darktable-curve-tool (tools/basecurve; Edouard Gomez, Stefan Kauerauf, Pascal Obry, Johannes
Hanika and others; GPL data, the node values are measurements). darktable applies a preset to
linear camera RGB, as monotone cubic Hermite interpolation through its nodes (Fritsch &
Carlson 1980; scipy's PCHIP here), and the output profile's sRGB transfer curve (IEC 61966-2-1)
encodes the result: code = 255 sRGB(base(x)). The curve tool measures on the green channel and
darktable applies one curve to all three, so these profiles act on every channel alike; the
channels of a coloured JPEG still differ through the engine's white balance and clipping
(engine.py). The "*-like" presets are darktable's make-wide averages; the others are single
camera models.

The analytic profiles stay: "neutral" is pure sRGB, "mild" and "standard" add the contrast
S-curve c(v) = v - k sin(2 pi v) / (2 pi) on the sRGB value (not a fit to any camera).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from smartflash.sim.camera_model import srgb_encode

# (x, y) nodes of darktable's presets, linear in -> linear out, as basecurve.c lists them.
BASE_CURVES: dict[str, tuple[tuple[float, float], ...]] = {
    "canon-eos-like": ((0.0, 0.0), (0.028226, 0.029677), (0.120968, 0.232258),
                       (0.459677, 0.747581), (0.858871, 0.967742), (1.0, 1.0)),
    "nikon-like": ((0.0, 0.0), (0.036290, 0.036532), (0.120968, 0.228226),
                   (0.459677, 0.759678), (0.858871, 0.983468), (1.0, 1.0)),
    "sony-alpha-like": ((0.0, 0.0), (0.031949, 0.036532), (0.105431, 0.228226),
                        (0.434505, 0.759678), (0.855738, 0.983468), (1.0, 1.0)),
    "pentax-like": ((0.0, 0.0), (0.032258, 0.024596), (0.120968, 0.166419),
                    (0.205645, 0.328527), (0.604839, 0.790171), (1.0, 1.0)),
    "nikon-d750": ((0.0, 0.0), (0.018124, 0.026126), (0.143357, 0.370145),
                   (0.330116, 0.730507), (0.457952, 0.853462), (0.734950, 0.965061),
                   (0.904758, 0.985699), (1.0, 1.0)),
    "nikon-d7000": ((0.0, 0.0), (0.001943, 0.003040), (0.019814, 0.028810),
                    (0.080784, 0.210476), (0.145700, 0.383873), (0.295961, 0.654041),
                    (0.651915, 0.952819), (1.0, 1.0)),
    "canon-eos-5d-mark-ii": ((0.0, 0.000366), (0.006560, 0.003504), (0.027310, 0.029834),
                             (0.045915, 0.070230), (0.206554, 0.539895),
                             (0.442337, 0.872409), (0.673263, 0.971703), (1.0, 0.999832)),
    "sony-rx100m2": ((0.0, 0.0), (0.015106, 0.008116), (0.070077, 0.093725),
                     (0.107484, 0.170723), (0.191528, 0.341093), (0.257996, 0.458453),
                     (0.305381, 0.537267), (0.326367, 0.569257), (0.448067, 0.723742),
                     (0.509627, 0.777966), (0.676751, 0.898797), (1.0, 1.0)),
    "fujifilm-x100s": ((0.0, 0.0), (0.009145, 0.007905), (0.026570, 0.032201),
                       (0.131526, 0.289717), (0.175858, 0.395263), (0.350981, 0.696899),
                       (0.614997, 0.959451), (1.0, 1.0)),
    "pentax-k5": ((0.0, 0.0), (0.004754, 0.002208), (0.009529, 0.004214),
                  (0.023713, 0.013508), (0.031866, 0.020352), (0.046734, 0.034063),
                  (0.059989, 0.052413), (0.088415, 0.096030), (0.136610, 0.190629),
                  (0.174480, 0.256484), (0.205192, 0.307430), (0.228896, 0.348447),
                  (0.286411, 0.428680), (0.355314, 0.513527), (0.440014, 0.607651),
                  (0.567096, 0.732791), (0.620597, 0.775968), (0.760355, 0.881828),
                  (0.875139, 0.960682), (1.0, 1.0)),
}
S_CURVES = {"neutral": 0.0, "mild": 0.12, "standard": 0.3}
MEASURED = tuple(BASE_CURVES)
TONE_PROFILES = (*S_CURVES, *MEASURED)
DEMO_PROFILE = "canon-eos-like"     # the twin is a Canon EOS 1200D: darktable's Canon curve


@dataclass(frozen=True)
class ToneProfile:
    """A named tone curve: `encode(linear)` -> sRGB-encoded [0, 1] values."""

    name: str

    def encode(self, linear: np.ndarray) -> np.ndarray:
        x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
        if self.name in S_CURVES:
            v = srgb_encode(x).astype(np.float64)
            return v - S_CURVES[self.name] * np.sin(2 * np.pi * v) / (2 * np.pi)
        return srgb_encode(np.clip(_base(self.name)(x), 0.0, 1.0)).astype(np.float64)


@functools.cache
def _base(name: str) -> PchipInterpolator:
    nodes = np.asarray(BASE_CURVES[name], dtype=np.float64)
    return PchipInterpolator(nodes[:, 0], nodes[:, 1])


def profile(name: str) -> ToneProfile:
    """The profile called `name`; ValueError listing the names otherwise."""
    if name not in TONE_PROFILES:
        raise ValueError(f"tone profile must be one of {', '.join(TONE_PROFILES)}, "
                         f"got {name!r}")
    return ToneProfile(name)
