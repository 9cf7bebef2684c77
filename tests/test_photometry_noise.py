"""The images' own noise level (noise.py): read and shot variance recovered from smooth
shaded images with known noise, and a noise-free image reads as (almost) no noise."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from smartflash.pipeline.photometry.load import FULL_SCALE
from smartflash.pipeline.photometry.noise import noise_in, stack_noise
from smartflash.pipeline.photometry.robust import RobustOptions, residual_scale
from smartflash.pipeline.photometry.stack import Stack


def _shaded(rng: np.random.Generator, read: float, shot: float) -> list[np.ndarray]:
    y, x = np.mgrid[0:240, 0:320].astype(np.float32)
    images = []
    for k in range(4):
        clean = 0.05 + 0.6 * (0.5 + 0.5 * np.cos(x / 90.0 + k) * np.sin(y / 70.0 - k))
        sd = np.sqrt(read + shot * clean)
        images.append((clean + rng.standard_normal(clean.shape) * sd).astype(np.float32))
    return images


def test_read_and_shot_noise_are_recovered():
    read, shot = 2e-6, 4e-5   # a raw sensor at base ISO: 0.14 % read, 0.4 % shot at 0.4
    est_read, est_shot = noise_in(_shaded(np.random.default_rng(3), read, shot))
    assert abs(est_shot - shot) <= 0.1 * shot, (est_read, est_shot)
    assert abs(np.sqrt(est_read + est_shot * 0.4) - np.sqrt(read + shot * 0.4)) \
        <= 0.05 * np.sqrt(read + shot * 0.4)


def test_noise_free_images_give_the_floor_band():
    est = noise_in(_shaded(np.random.default_rng(3), 0.0, 0.0))
    assert est is not None and est[0] + est[1] < 1e-8
    options = RobustOptions(noise=est)
    sigma = residual_scale(np.array([[0.0], [0.0], [0.5]], np.float32), options)
    assert np.isclose(sigma[0], options.min_abs + 0.5 * options.rel_tol, rtol=1e-3)


def test_too_few_pixels_measure_nothing():
    assert noise_in([np.full((3, 40), 0.5, np.float32)]) is None


def test_a_domes_stack_of_one_row_bands_is_measured_in_strips():
    """1000 images leave one row per band (stack.band_rows_for): the 3 x 3 mask needs strips
    of consecutive bands, and 64 of the images tell the sensor's noise as well as all."""
    read, shot = 2e-6, 4e-5
    rng = np.random.default_rng(5)
    n, height, width = 300, 60, 400
    images = []
    for k in range(n):
        y, x = np.mgrid[0:height, 0:width].astype(np.float32)
        clean = 0.1 + 0.5 * (0.5 + 0.5 * np.cos(x / 90.0 + k) * np.sin(y / 30.0 - k))
        noisy = clean + rng.standard_normal(clean.shape) * np.sqrt(read + shot * clean)
        images.append(np.round(np.clip(noisy, 0, 1) * FULL_SCALE).astype(np.uint16))
    data = np.stack(images).reshape(n, height, 1, width).transpose(1, 0, 2, 3).copy()
    stack = Stack(data=data, flags=np.zeros((height, width), np.uint16),
                  colour=np.zeros((height // 2, width // 2, 3), np.uint16),
                  paths=[Path(f"{k}.png") for k in range(n)])
    assert stack.band_rows == 1
    assert noise_in(image.astype(np.float32) for band in range(height)
                    for image in stack.band(band) if image.shape[0] >= 3) is None
    est_read, est_shot = stack_noise(stack)
    assert abs(np.sqrt(est_read + est_shot * 0.4) - np.sqrt(read + shot * 0.4)) \
        <= 0.1 * np.sqrt(read + shot * 0.4), (est_read, est_shot)
