"""The images' own noise level, for the robust fit's inlier band (robust.py).

A fixed band cannot suit both a raw sensor's shot noise and a clean render: too wide, and the
tails of a broad highlight lobe (1-3 % of a sample) stay in the fit and tilt it; too narrow,
and noise alone flags matte pixels. So the band is measured from the images themselves, with
a model of the pixels' reflectance playing no part (a highlight is smooth across the image and
does not enter): Immerkaer's fast noise estimate (Immerkaer 1996, "Fast noise variance
estimation", CVIU 64(2)), the 3 x 3 difference-of-Laplacians mask

     1 -2  1
    -2  4 -2        (it cancels every locally linear intensity; its coefficients' norm is 6)
     1 -2  1

applied to every image, its absolute response turned into a standard deviation robustly
(1.4826 x median / 6, so that edges and texture barely count), in intensity bins, and the
variances fitted by sigma^2 = read + shot x I (read noise plus photon shot noise, linear
[0, 1] units; Healey & Kondepudy 1994, "Radiometric CCD camera calibration and noise
estimation"). The estimate is taken on a few bands spread over the frame, so it costs a few
per cent of a least-squares solve.

The model's own error beyond the noise (light directions known to a degree, a diffuse
reflectance off Lambert's cosine) is measured from the plain fits' residuals of the pixels
that fit best (model_tolerance; the solvers sample a grid): it widens the band only where
it exceeds the robust fit's default 0.5 % of the albedo.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator

import cv2
import numpy as np

from smartflash.pipeline.photometry.load import FULL_SCALE
from smartflash.pipeline.photometry.robust import RobustOptions
from smartflash.pipeline.photometry.stack import Stack

MASK = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
MASK_NORM = 6.0
MAD_TO_SD = 1.4826
BINS = 8
MIN_PIXELS = 400  # per bin
SAMPLE_BANDS = 12
MAX_PIXELS = 300_000
MAX_IMAGES = 64  # of a dome's stack, for the noise estimate


def noise_in(images: Iterable[np.ndarray]) -> tuple[float, float] | None:
    """(read, shot) variances of images (each (H, W), H >= 3) of linear [0, 1] intensities;
    pixels whose 3 x 3 neighbourhood holds a 0 (invalid, unlit) are left out. None where too
    few pixels are left to bin."""
    responses, levels = [], []
    for image in images:
        image = np.asarray(image, np.float32)
        lit = cv2.erode((image > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        response = cv2.filter2D(image, -1, MASK, borderType=cv2.BORDER_REPLICATE)
        level = cv2.blur(image, (3, 3))
        lit[0], lit[-1], lit[:, 0], lit[:, -1] = False, False, False, False
        responses.append(np.abs(response[lit]))
        levels.append(level[lit])
    if not responses:
        return None
    response, level = np.concatenate(responses), np.concatenate(levels)
    if response.size < BINS * MIN_PIXELS:
        return None
    step = max(1, response.size // MAX_PIXELS)  # a median of 0.3 M is exact enough
    response, level = response[::step], level[::step]
    order = np.argsort(level, kind="stable")
    parts = np.array_split(order, BINS)
    x = np.array([float(np.median(level[p])) for p in parts])
    var = np.array([(MAD_TO_SD * float(np.median(response[p])) / MASK_NORM) ** 2
                    for p in parts])
    design = np.stack([np.ones_like(x), x], axis=1)
    read, shot = np.linalg.lstsq(design, var, rcond=None)[0]
    if shot < 0:  # no shot noise to see (a render, a JPEG's smoothing): one level for all
        read, shot = float(np.median(var)), 0.0
    return max(float(read), 0.0), float(shot)


def stack_noise(stack: Stack, bands: int = SAMPLE_BANDS) -> tuple[float, float] | None:
    """noise_in over up to `bands` row strips of `stack` spread over the frame, in up to
    MAX_IMAGES of its images (the noise is the sensor's, the same in every image). A strip
    is as many consecutive bands as give the 3 x 3 mask 3 rows: a stack of many images has
    bands of one row (stack.band_rows_for)."""
    count = stack.band_count
    group = -(-3 // stack.band_rows)
    if count < group:
        return None
    starts = np.unique(np.linspace(0, count - group, min(bands, count // group))
                       .round().astype(int))
    images = np.unique(np.linspace(0, stack.count - 1, min(MAX_IMAGES, stack.count))
                       .round().astype(int))
    scale = np.float32(1.0 / FULL_SCALE)

    def strips() -> Iterator[np.ndarray]:
        for start in starts:
            block = [stack.band(int(index)) for index in range(start, start + group)]
            for k in images:
                strip = np.concatenate([band[k] for band in block])
                if strip.shape[0] >= 3:
                    yield strip.astype(np.float32) * scale

    return noise_in(strips())


def measured(stack: Stack, options: RobustOptions) -> RobustOptions:
    """`options` with the noise of `stack` (unchanged where already measured or where it
    cannot be)."""
    if options.noise is not None:
        return options
    noise = stack_noise(stack)
    return options if noise is None else dataclasses.replace(options, noise=noise)


def model_tolerance(rms: np.ndarray, rho: np.ndarray, count: int,
                    noise: tuple[float, float]) -> float | None:
    """How far from the Lambertian model the images' best-fitting pixels read beyond their
    noise: the lowest decile over pixels (a glossy plate's broad lobes raise nine pixels in
    ten a little; a calibration error raises them all) of
    sqrt(max(0, r^2 - (n - 3) / n x sigma^2)) / rho, with r the RMS residual of a pixel's
    plain fit over its n samples (rms, all n used),
    sigma^2 = read + shot x rho its noise variance and rho its albedo; doubled (a smooth
    error's largest deviation is about twice its RMS over 8 samples). Light directions known
    to a degree or a diffuse reflectance off Lambert's cosine put every pixel's residual a
    few per cent of its albedo off; a highlight only raises some pixels'. None where fewer
    than MIN_PIXELS pixels are given."""
    ok = rho > 0
    if ok.sum() < MIN_PIXELS:
        return None
    rms, rho = rms[ok].astype(np.float64), rho[ok].astype(np.float64)
    read, shot = noise
    excess = rms * rms - (count - 3) / count * (read + shot * rho)
    excess = np.sqrt(np.maximum(excess, 0.0)) / rho
    return 2.0 * float(np.quantile(excess, 0.1))
