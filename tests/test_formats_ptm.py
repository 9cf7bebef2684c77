"""The PTM fitted from a ring's frames, read back by an independent reader (tests/ptm_reader),
relights held-out lights, including lights at other elevations than the ring's (issue 31)."""

from __future__ import annotations

import numpy as np
import pytest
from ptm_reader import read_ptm, relight

from smartflash.pipeline.formats import ptm
from smartflash.pipeline.formats.rti import RtiFrames, ptm_product
from smartflash.pipeline.formats.source import Maps


def light(elevation: float, azimuth: float) -> np.ndarray:
    e, a = np.radians(elevation), np.radians(azimuth)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def relief(h: int = 96, w: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of a gentle height field (Gaussian bumps, slopes up to ~25 deg) and its
    colour albedo: the test's own forward model."""
    v, u = np.mgrid[0:h, 0:w].astype(float)
    z = np.zeros((h, w))
    for cx, cy, s, a in [(30, 30, 12, 6), (90, 40, 15, -7), (60, 70, 10, 4), (110, 80, 8, 3)]:
        z += a * np.exp(-((u - cx) ** 2 + (v - cy) ** 2) / (2 * s * s))
    dzdu, dzdv = np.gradient(z, axis=1), np.gradient(z, axis=0)
    n = np.dstack([-dzdu, dzdv, np.ones_like(z)])  # rows go down: y up is -v
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    albedo = np.dstack([0.7 + 0.1 * np.sin(u / 9), 0.5 + 0 * u, 0.35 + 0.1 * np.cos(v / 7)])
    return n.astype(np.float32), albedo.astype(np.float32)


def sphere(h: int = 96) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:h, 0:h].astype(float)
    x, y = (u - h / 2 + 0.5) / (0.45 * h), -(v - h / 2 + 0.5) / (0.45 * h)
    inside = x * x + y * y < 1
    n = np.dstack([x, y, np.sqrt(np.clip(1 - x * x - y * y, 0, 1))])
    n[~inside] = 0
    return n.astype(np.float32), np.full((h, h, 3), 0.6, np.float32), inside


def frames_of(normal: np.ndarray, albedo: np.ndarray, lights: np.ndarray,
              white: float = 1.0) -> np.ndarray:
    shade = np.clip(np.einsum("hwc,kc->khw", normal, lights), 0, None)
    linear = albedo[None] * shade[..., None] / white
    return np.round(255 * ptm.srgb_encode(linear)).astype(np.uint8)


RING = np.stack([light(35.0, 45.0 * k) for k in range(8)])


def fitted(tmp_path, normal, albedo, solved, lights, fix=True):
    frames = RtiFrames(frames_of(normal, albedo, lights), lights, 1.0)
    maps = Maps(normal, solved, albedo, None, "pixel", {}) if fix else None
    product = ptm_product(frames, maps)
    path = tmp_path / "x.ptm"
    path.write_bytes(product.data)
    return read_ptm(path), product


def rms_share(ptm_file, normal, albedo, solved, direction) -> float:
    """RMS error of the relit PTM over the solved pixels, as a share of the true frame's
    range there."""
    truth = frames_of(normal, albedo, direction[None])[0].astype(float)
    got = relight(ptm_file, direction)
    err = got[solved] - truth[solved]
    return float(np.sqrt(np.mean(err ** 2)) / (truth[solved].max() - truth[solved].min()))


@pytest.mark.parametrize("held_out", [(35.0, 22.5), (60.0, 100.0), (80.0, 200.0),
                                      (50.0, 300.0)])
def test_a_held_out_light_relights_a_matte_relief_within_5_percent(tmp_path, held_out):
    normal, albedo = relief()
    solved = np.ones(normal.shape[:2], bool)
    ptm_file, product = fitted(tmp_path, normal, albedo, solved, RING)
    assert (ptm_file.width, ptm_file.height) == (128, 96)
    assert product.about["basis_rank"] == 5
    share = rms_share(ptm_file, normal, albedo, solved, light(*held_out))
    assert share < 0.05, share
    # the captured lights themselves come back closely (the fit, then 8-bit coefficients)
    assert rms_share(ptm_file, normal, albedo, solved, RING[3]) < 0.02


def test_the_lambertian_fix_beats_the_minimum_norm_fit_at_other_elevations(tmp_path):
    normal, albedo = relief()
    solved = np.ones(normal.shape[:2], bool)
    fixed, _ = fitted(tmp_path, normal, albedo, solved, RING)
    plain, product = fitted(tmp_path, normal, albedo, solved, RING, fix=False)
    assert product.about["degenerate_terms"].startswith("minimum norm")
    overhead = light(85.0, 10.0)
    good = rms_share(fixed, normal, albedo, solved, overhead)
    bad = rms_share(plain, normal, albedo, solved, overhead)
    assert good < 0.05 and bad > 2 * good, (good, bad)


def test_four_lights_at_90_degrees_rank_4_still_relight(tmp_path):
    normal, albedo = relief()
    solved = np.ones(normal.shape[:2], bool)
    fast = RING[::2]
    ptm_file, product = fitted(tmp_path, normal, albedo, solved, fast)
    assert product.about["basis_rank"] == 4
    assert rms_share(ptm_file, normal, albedo, solved, light(60.0, 45.0)) < 0.08


def test_the_sphere_figure(tmp_path):
    """A sphere (limb in attached shadow, where a biquadratic cannot follow max(0, n.l))
    stays within 10 % at a held-out elevation; the matte relief's 5 % is the target."""
    normal, albedo, inside = sphere()
    ptm_file, _ = fitted(tmp_path, normal, albedo, inside, RING)
    share = rms_share(ptm_file, normal, albedo, inside, light(60.0, 100.0))
    assert share < 0.10, share


def test_the_file_layout_is_bottom_row_first(tmp_path):
    normal, albedo = relief(8, 6)
    solved = np.ones((8, 6), bool)
    _, product = fitted(tmp_path, normal, albedo, solved, RING)
    data = product.data
    assert data.startswith(b"PTM_1.2\nPTM_FORMAT_LRGB\n6\n8\n")
    rgb = np.frombuffer(data[-8 * 6 * 3:], np.uint8).reshape(8, 6, 3)
    mean = frames_of(normal, albedo, RING).astype(float).mean(axis=0)
    # the first stored row is the image's bottom row: its colour's brightest channel is 255
    assert np.argmax(rgb[0, 0]) == np.argmax(mean[-1, 0])
    assert np.all(rgb.max(axis=2) >= 254)
