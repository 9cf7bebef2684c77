"""The viewer's pictures: sizes, normals reduced and coded, colours averaged in linear light,
the thumbnail's relighting formula, shaded depth lit from the upper left."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from smartflash.pipeline.viewer import maps


def test_viewer_size_reduces_by_a_whole_factor_and_never_enlarges():
    assert maps.viewer_size(5184, 3456, 2048) == (1728, 1152)     # 1/3
    assert maps.viewer_size(3456, 5184, 2048) == (1152, 1728)
    assert maps.viewer_size(6000, 4000, 2048) == (2000, 1333)
    assert maps.viewer_size(4096, 2000, 2048) == (2048, 1000)
    assert maps.viewer_size(648, 432, 2048) == (648, 432)


def test_reduced_normals_are_unit_and_unsolved_pixels_transparent():
    h, w = 60, 90
    v, u = np.mgrid[0:h, 0:w]
    normal = np.dstack([(u - w / 2) / w, (h / 2 - v) / h, np.ones((h, w))]).astype(np.float32)
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    solved = np.ones((h, w), bool)
    solved[:, :30] = False       # left third unsolved
    normal[~solved] = 0
    share = maps.solved_share(np.where(solved, 8, 0).astype(np.uint8), (30, 20))
    bgra = maps.reduce_normal(maps.reduce_coded(normal, share), share)
    decoded, mask = maps.decode_normal(bgra)
    assert not mask[:, :10].any() and mask[:, 10:].all()
    assert (bgra[..., 3][~mask] == 0).all()
    expected = cv2.resize(normal, (30, 20), interpolation=cv2.INTER_AREA)
    expected /= np.maximum(np.linalg.norm(expected, axis=2, keepdims=True), 1e-9)
    angle = np.degrees(np.arccos(np.clip(np.sum(decoded * expected, axis=2), -1, 1)))[mask]
    assert angle.max() < 0.5     # 8-bit coding: within half a degree


def test_stored_codes_reduce_to_the_mean_value_over_the_solved_pixels():
    # a 16-bit PNG-like map: value = 5 + (code - 1) x 0.5, code 0 where unsolved
    solved = np.array([[1, 1, 0, 0], [1, 0, 0, 0]], bool)
    codes = np.zeros((2, 4), np.uint16)
    codes[solved] = [3, 5, 7]                    # values 6, 7, 8
    share = maps.solved_share(np.where(solved, 5, 0).astype(np.uint8), (2, 1))
    assert share.tolist() == [[pytest.approx(0.75, abs=0.01), 0.0]]
    small = maps.reduce_coded(codes, share, base=1.0, step=0.5, offset=5.0)
    assert small.tolist() == [[pytest.approx(7.0, abs=0.2), 0.0]]   # (6 + 7 + 8) / 3


def test_colours_are_averaged_in_linear_light():
    checker = np.zeros((4, 4, 3), np.uint8)
    checker[::2, ::2] = checker[1::2, 1::2] = 255
    small = maps.reduce_srgb(checker, (1, 1))
    # half of the light is linear 0.5: sRGB code 188, not the 128 of averaging codes
    assert small[0, 0].tolist() == [188, 188, 188]
    assert maps.linear_to_srgb8(np.array([0.0, 0.0031308, 0.5, 1.0, 2.0])).tolist() == \
        [0, 10, 188, 255, 255]
    codes = np.arange(256, dtype=np.uint8)
    assert np.array_equal(maps.linear_to_srgb8(maps.srgb8_to_linear(codes)), codes)


def test_relight_is_linear_albedo_times_n_dot_l_then_srgb():
    normal = np.zeros((1, 3, 3), np.float32)
    normal[0, 0] = [0, 0, 1]
    normal[0, 1] = [np.sin(np.radians(60)), 0, np.cos(np.radians(60))]
    normal[0, 2] = [-1, 0, 0]    # faces away from the light
    bgra = maps.reduce_normal(normal, np.ones((1, 3), np.float32))
    albedo = np.full((1, 3, 3), 188, np.uint8)          # linear 0.5
    out = maps.relight(bgra, albedo, np.array([0.0, 0.0, 1.0]))
    linear = maps.srgb8_to_linear(out[0, :, 0])
    assert np.allclose(linear, [0.5, 0.25, 0.0], atol=0.004)


def test_shaded_depth_is_bright_where_the_surface_faces_the_upper_left():
    h, w = 80, 80
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = (u - 40) ** 2 + (v - 40) ** 2
    valid = r2 < 35 ** 2
    depth = np.where(valid, 100 - np.sqrt(np.maximum(35 ** 2 - r2, 0)), 0)  # a dome
    share = maps.solved_share(np.where(valid, 8, 0).astype(np.uint8), (40, 40))
    small = maps.reduce_coded(np.where(valid, depth, 0), share)
    grey = maps.shaded_depth(small, share, spacing=2.0)[..., 0].astype(float)
    upper_left, lower_right = grey[8:16, 8:16].mean(), grey[24:32, 24:32].mean()
    assert upper_left > lower_right + 60
    assert grey[0, 0] == 0
