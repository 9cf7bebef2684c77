"""Finding the mirrored LED's spot in (LED - ambient) inside the mirror window.

Candidates are local maxima of the difference image smoothed at the expected spot scale; each
is measured on the unsmoothed difference: local background (median of a ring around it), the
blob above half its peak (the PLA glow and ambient flicker stay below that), its area and
elongation from second moments, whether it is cut by the window edge. The position is the
intensity-weighted centroid above a quarter of the peak (a thresholded centre of gravity, e.g.
Shortis, Clarke & Short 1994, "A comparison of some techniques for the subpixel location of
discrete target images").
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class SpotCandidate:
    """One blob: centroid (x, y) px, peak above background, area, elongation, flags."""

    xy: np.ndarray
    peak: float
    area: int
    elongation: float
    snr: float
    clipped: bool
    compact: bool
    pixels: tuple[np.ndarray, np.ndarray]

    def size_ok(self, expected_radius_px: float) -> bool:
        expected = np.pi * expected_radius_px ** 2
        return 0.2 * expected - 2 <= self.area <= 5.0 * expected + 6


def window_mask(shape: tuple[int, int], polygon_px: np.ndarray) -> np.ndarray:
    """Boolean image mask of a polygon (N, 2) px."""
    mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(mask, [np.round(polygon_px * 16).astype(np.int32)], 1, lineType=cv2.LINE_8,
                 shift=4)
    return mask.astype(bool)


def robust_sigma(values: np.ndarray) -> float:
    """Noise level by the median absolute deviation (1.4826 x MAD)."""
    med = np.median(values)
    return float(1.4826 * np.median(np.abs(values - med))) + 1e-9


def find_candidates(diff: np.ndarray, mask: np.ndarray, expected_radius_px: float,
                    max_candidates: int = 6, min_snr: float = 8.0) -> list[SpotCandidate]:
    """Blobs in `diff` (float, linear) inside `mask`, brightest first."""
    r = max(1.0, float(expected_radius_px))
    sigma_s = max(0.8, r / 2)
    smooth = cv2.GaussianBlur(diff, (0, 0), sigma_s)
    noise_s = robust_sigma(smooth[mask])
    noise = robust_sigma(diff[mask])
    k = 2 * int(round(r)) + 1
    peaks = (smooth >= cv2.dilate(smooth, np.ones((k, k), np.uint8))) & mask
    peaks &= smooth > min_snr * noise_s
    ys, xs = np.nonzero(peaks)
    order = np.argsort(-smooth[ys, xs])[: max_candidates * 3]
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    found: list[SpotCandidate] = []
    for y, x in zip(ys[order], xs[order], strict=True):
        if any(np.hypot(*(c.xy - (x, y))) < 2 * r for c in found):
            continue
        cand = _measure(diff, mask, inner, int(x), int(y), r, noise)
        if cand is not None:
            found.append(cand)
        if len(found) >= max_candidates:
            break
    return found


def _measure(diff: np.ndarray, mask: np.ndarray, inner: np.ndarray, x: int, y: int, r: float,
             noise: float) -> SpotCandidate | None:
    h, w = diff.shape
    half = int(np.ceil(3 * r + 4))
    x0, x1, y0, y1 = max(0, x - half), min(w, x + half + 1), max(0, y - half), min(h, y + half + 1)
    roi, roi_mask = diff[y0:y1, x0:x1], mask[y0:y1, x0:x1]
    yy, xx = np.mgrid[y0:y1, x0:x1]
    dist = np.hypot(xx - x, yy - y)
    ring = roi_mask & (dist > 2 * r + 1.5)
    background = float(np.median(roi[ring])) if ring.sum() > 8 else 0.0
    core = roi_mask & (dist <= r + 1.5)
    if not core.any():
        return None
    peak_index = np.argmax(np.where(core, roi, -np.inf))
    py, px = np.unravel_index(peak_index, roi.shape)
    peak = float(roi[py, px]) - background
    if peak <= 0:
        return None
    above = ((roi - background) > 0.5 * peak) & roi_mask
    _, labels = cv2.connectedComponents(above.astype(np.uint8), connectivity=8)
    blob = labels == labels[py, px]
    area = int(blob.sum())
    by, bx = np.nonzero(blob)
    touches_roi = by.min() == 0 or bx.min() == 0 or by.max() == roi.shape[0] - 1 or \
        bx.max() == roi.shape[1] - 1
    support = cv2.dilate(blob.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    support &= roi_mask
    weights = np.clip(roi - background - 0.25 * peak, 0.0, None) * support
    total = float(weights.sum())
    cx = float((weights * xx).sum() / total)
    cy = float((weights * yy).sum() / total)
    if area >= 3:
        cov = np.cov(np.stack([bx, by]).astype(float))
        ev = np.linalg.eigvalsh(cov)
        elongation = float(np.sqrt(max(0.0, 1.0 - ev[0] / max(ev[1], 1e-12))))
    else:
        elongation = 0.0
    sy, sx = np.nonzero(support)
    clipped = bool((~inner[sy + y0, sx + x0]).any()) or bool((~roi_mask[support]).any())
    return SpotCandidate(xy=np.array([cx, cy]), peak=peak, area=area, elongation=elongation,
                         snr=peak / noise, clipped=clipped,
                         compact=not touches_roi and elongation < 0.9,
                         pixels=(by + y0, bx + x0))
