"""Lambertian plus one specular lobe, for the pixels a broad highlight lobe raises smoothly.

A rough glossy surface's lobe raises 4-5 of 8 ring samples by 1-5 % each, smoothly with the
light's direction: no per-sample outlier test (robust.py) separates that from the diffuse part,
and least squares tilts the normal towards it. Where the camera is close (a perspective view,
half-angle 10-20 deg), the lobe varies across the lights even on a flat patch facing the lens,
so the bias covers whole planes. So each pixel is fitted with the dichromatic model (Shafer
1985) of a diffuse term and one specular lobe of the Torrance-Sparrow kind, as photometric
stereo has used it (Georghiades 2003, "Incorporating the Torrance and Sparrow model of
reflectance in uncalibrated photometric stereo", ICCV; Goldman, Curless, Hertzmann & Seitz
2005, "Shape and spatially-varying BRDFs from photometric stereo", ICCV), with Blinn's
(1977) cosine-power distribution as the lobe:

    I_k = l_k . g + c e_k (h_k . n)^m,   c >= 0,   n = g / |g|,   h_k = unit(u_k + v)

l_k the light vector (unit direction u_k times its irradiance scale e_k; per pixel for near
lights), v the pixel's unit view direction (the camera's ray back to the eye where the camera
is known, else of the one of candidate_views, orthographic (v = (0, 0, 1)) or a pinhole, whose
lobe fits best: robust.lobe_exponent). The lobe's other factors (Fresnel, masking,
1 / (n . v)) vary little over a ring's lights at one pixel and go into c. The exponent m is
one for the whole image (a surface's gloss varies less than its normals): the value of the
grid EXPONENTS that leaves the least residual over about SAMPLE_PIXELS pixels of the image
after their robust fits (best_exponent; robust.lobe_exponent). A pixel is refitted by
alternation (g, c linear given n; then n from g; ITERATIONS times) from its robust fit, c
from the regression of the plain fit's residual on the lobe's (the 4-parameter least
squares by elimination, so any robust.py design serves).

robust.py keeps a pixel's lobe fit only where it removes more of the residual than noise
could (a free parameter fitted to noise alone takes about sigma^2 of it), with c >= 0; the
samples it trimmed and the shadows stay out of the lobe fit.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

EXPONENTS = tuple(6.25 * 2.0 ** (i / 2) for i in range(19))  # 6.25 ... 3200
ITERATIONS = 4
SAMPLE_PIXELS = 30_000
FOCAL_RATIOS = (1.0, 1.4, 2.0, 2.8, 4.0, 8.0)  # candidate focal lengths / long side (no camera)
MIN_KEPT = 16  # sample pixels keeping a lobe fit before its strengths' spread is judged
Pinhole = tuple[float, float, float, float]  # pinhole intrinsics (fx, fy, cx, cy), pixels


class Design(Protocol):
    """The lights of a set of pixels: distant (one N x 3 matrix) or per pixel (near)."""

    def predict(self, g: np.ndarray, which: np.ndarray | slice) -> np.ndarray:
        """(N, m) l_k . g for the pixels `which` and their g (3, m)."""
        ...

    def fit(self, intensities: np.ndarray, weights: np.ndarray, which: np.ndarray | slice
            ) -> np.ndarray:
        """Weighted least-squares g (3, m) of the pixels `which`; zero where degenerate."""
        ...

    def directions(self, which: np.ndarray | slice) -> tuple[np.ndarray, np.ndarray]:
        """Unit directions u (N, 3, m or 1) and irradiance scales e (N, m or 1)."""
        ...


def view_directions(view: Pinhole | None, rows: np.ndarray,
                    cols: np.ndarray) -> np.ndarray | None:
    """Unit directions (3, m) from the pixels (rows, cols) back to a pinhole camera of
    intrinsics view = (fx, fy, cx, cy), photometric frame (x right, y up, z towards the
    camera); None for no camera (orthographic: v = (0, 0, 1))."""
    if view is None:
        return None
    fx, fy, cx, cy = view
    v = np.stack([-(cols - cx) / fx, (rows - cy) / fy, np.ones(rows.shape)]).astype(np.float32)
    v /= np.linalg.norm(v, axis=0)
    return v


def candidate_views(shape: tuple[int, int]) -> list[Pinhole | None]:
    """The cameras a lobe may be seen from where none is known: an orthographic view and
    pinholes centred on the frame (H, W) with focal lengths FOCAL_RATIOS x its long side."""
    h, w = shape
    side = float(max(h, w))
    return [None] + [(f * side, f * side, (w - 1) / 2.0, (h - 1) / 2.0) for f in FOCAL_RATIOS]


def band_views(view: Pinhole | None, r0: int, r1: int, width: int,
               sel: np.ndarray | slice) -> np.ndarray | None:
    """view_directions of the pixels `sel` of rows r0:r1 (width columns)."""
    if view is None:
        return None
    index = np.arange((r1 - r0) * width)[sel]
    return view_directions(view, r0 + index // width, index % width)


def lobe_basis(design: Design, which: np.ndarray | slice, views: np.ndarray | None,
               normal: np.ndarray, exponent: float) -> np.ndarray:
    """(N, m) e_k (h_k . n)^m for unit normals (3, m)."""
    u, e = design.directions(which)
    v = np.array([[0.0], [0.0], [1.0]], np.float32) if views is None else views
    h = u + v[None]
    h /= np.maximum(np.sqrt(np.einsum("kjm,kjm->km", h, h)), np.float32(1e-6))[:, None]
    if h.shape[2] == 1:  # one half vector per light for every pixel
        hn = np.matmul(h[:, :, 0], normal)
    else:
        hn = h[:, 0] * normal[0]
        hn += h[:, 1] * normal[1]
        hn += h[:, 2] * normal[2]
    np.clip(hn, np.float32(1e-30), 1.0, out=hn)
    np.log(hn, out=hn)  # exp(m log x): vectorised, unlike float32 pow (4 times as fast)
    hn *= np.float32(exponent)
    np.exp(hn, out=hn)
    hn *= e
    return hn


def lobe_fit(intensities: np.ndarray, weights: np.ndarray, g: np.ndarray, design: Design,
             which: np.ndarray | slice, views: np.ndarray | None, exponent: float,
             threshold: np.ndarray | None = None, plain: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The model of the module docstring fitted to samples (N, m) with 0/1 `weights`,
    started from the normals of g (3, m); `plain` is their weighted least-squares fit if
    known. Returns g, c (m,), the residual sums of squares with the lobe and without it (the
    plain fit's). Given the residual a fit must remove to be kept (`threshold`, m), only the
    pixels whose first pass removes that much with c > 0 go on iterating (the others are
    not kept: a pixel's gain comes in the first pass, from its robust normal; on the twin's
    glossy plate and a JPEG relief no pixel kept had gained less than that in it)."""
    m = intensities.shape[1]
    if plain is None:
        plain = design.fit(intensities, weights, which)
    e0 = (intensities - design.predict(plain, which)) * weights
    rss0 = np.einsum("km,km->m", e0, e0)
    normal = g / np.maximum(np.sqrt(np.einsum("jm,jm->m", g, g)), np.float32(1e-12))
    c = np.zeros(m, np.float32)
    fit, rss = plain.copy(), rss0.copy()
    index = np.arange(m) if isinstance(which, slice) else which
    active: np.ndarray | slice = slice(None)  # the first pass: every pixel, no copies
    for step in range(ITERATIONS):
        w, sub = weights[:, active], index[active]
        b = lobe_basis(design, sub, None if views is None else views[:, active],
                       normal[:, active], exponent)
        gb = design.fit(b, w, sub)
        rb = b - design.predict(gb, sub)
        rb *= w
        den = np.einsum("km,km->m", rb, rb)
        num = np.einsum("km,km->m", rb, e0[:, active])
        ca = np.maximum(np.where(den > 0, num / np.maximum(den, np.float32(1e-30)), 0.0), 0.0)
        fa = plain[:, active] - ca * gb
        c[active], fit[:, active] = ca, fa
        rss[active] = rss0[active] - ca * num  # about l . g + c b: for the first pass's test
        rho = np.sqrt(np.einsum("jm,jm->m", fa, fa))
        normal[:, active] = np.where(rho > 0, fa / np.maximum(rho, np.float32(1e-12)),
                                     normal[:, active])
        if threshold is not None and step == 0:
            active = np.flatnonzero((ca > 0) & (rss0 - rss > threshold))
            if active.size == 0:
                break
    np.maximum(rss, 0.0, out=rss)
    if np.size(index[active]):  # explicit, about the final normal: unsettled pixels fail
        sub = index[active]
        e = intensities[:, active] - design.predict(fit[:, active], sub)
        e -= c[active] * lobe_basis(design, sub, None if views is None else views[:, active],
                                    normal[:, active], exponent)
        e *= weights[:, active]
        rss[active] = np.einsum("km,km->m", e, e)
    return fit.astype(np.float32), c, rss, rss0


def best_exponent(intensities: np.ndarray, weights: np.ndarray, g: np.ndarray,
                  design: Design, views: np.ndarray | None, threshold: np.ndarray
                  ) -> tuple[float, np.ndarray, float]:
    """The exponent of EXPONENTS whose lobe fits leave the least residual over the pixels
    (N, m samples, 0/1 weights, started from g) when each pixel keeps its lobe fit only where
    c > 0 and it lowers the residual by more than `threshold` (m,), the strengths c of the
    fits kept at it, and that residual (the sum over the pixels, with or without the lobe)."""
    best, best_score, kept = EXPONENTS[0], np.inf, np.zeros(0, np.float32)
    for exponent in EXPONENTS:
        _, c, rss, rss0 = lobe_fit(intensities, weights, g, design, slice(None), views,
                                   exponent, threshold)
        keep = (c > 0) & (rss0 - rss > threshold)
        score = float(np.where(keep, rss, rss0).sum())
        if score < best_score:
            best, best_score, kept = exponent, score, c[keep]
    return best, kept, best_score


def strength_spread(strengths: np.ndarray) -> float:
    """The ratio of the upper to the lower quartile of lobe strengths c (inf for fewer than
    MIN_KEPT): how far the fits disagree on how glossy the surface is."""
    if strengths.size < MIN_KEPT:
        return float("inf")
    low, high = np.quantile(strengths.astype(np.float64), [0.25, 0.75])
    return float(high / low) if low > 0 else float("inf")
