"""The viewer's data for zooming and measuring, without a browser: the full-resolution tiles
(their grid, their pixels against the result's, the quality lowered to fit a budget, stale
tiles of an earlier grid removed), the depth grid the page measures on, the calibration's
scale at the result's pixel grid, the full-map links and the frames' links (never a RAW)."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.viewer import maps
from smartflash.pipeline.viewer.page import _frames, downloads, measure_scale
from smartflash.pipeline.viewer.tiles import decode_uri, write_tiles
from smartflash.sim.session import render_session

TILE = re.compile(r'smartflashTile\((\d+),(\d+),"(data:image/jpeg;base64,[^"]+)",'
                  r'"(data:image/jpeg;base64,[^"]+)"\);\n')


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    folder = render_session(tmp_path_factory.mktemp("tiles") / "sphere", "sphere")
    solve_folder(folder, method="ls")
    return folder


def read_tiles(folder):
    out = {}
    for path in (folder / "tiles").glob("*.js"):
        found = TILE.fullmatch(path.read_text())
        assert found, path.name
        out[(int(found[1]), int(found[2]))] = (decode_uri(found[3]), decode_uri(found[4]))
    return out


def test_tiles_hold_the_full_resolution_pixels(solved, tmp_path):
    results = solved / "results"
    written = write_tiles(results, tmp_path, (648, 432), tile_size=256)
    assert written.info["cols"] == 3 and written.info["rows"] == 2
    assert written.info["normal_quality"] == 95 and written.info["albedo_quality"] == 88
    tiles = read_tiles(tmp_path)
    assert sorted(tiles) == [(r, c) for r in range(2) for c in range(3)]
    assert tiles[(1, 2)][0].shape == (432 - 256, 648 - 512, 3)   # the corner tile is smaller
    normal = np.load(results / "normal.npy")
    solved_px = np.load(results / "inliers.npy") >= 3
    coded = np.vstack([np.hstack([tiles[(r, c)][0] for c in range(3)]) for r in range(2)])
    rgb = coded[..., ::-1].astype(float) / 127.5 - 1
    length = np.linalg.norm(rgb, axis=2)
    # unsolved pixels decode to a near-zero vector, solved ones to the normal within JPEG's loss
    assert np.mean((length < 0.5) == ~solved_px) > 0.995
    inner = cv2.erode(solved_px.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    angle = np.degrees(np.arccos(np.clip(np.sum(rgb / np.maximum(length, 1e-6)[..., None]
                                                * normal, axis=2), -1, 1)))[inner]
    # 8-bit codes (0.45 degrees a step) and JPEG quality 95: 0.6 degrees median here
    assert np.median(angle) < 0.8 and np.percentile(angle, 99) < 3.0, np.percentile(angle, 99)
    albedo = np.vstack([np.hstack([tiles[(r, c)][1] for c in range(3)]) for r in range(2)])
    assert np.abs(albedo.astype(int) - cv2.imread(str(results / "albedo.png"))).mean() < 1.5


def test_a_small_budget_lowers_the_quality_and_old_tiles_go(solved, tmp_path):
    results = solved / "results"
    full = write_tiles(results, tmp_path, (648, 432), tile_size=128)
    assert full.info["count"] == 6 * 4
    small = write_tiles(results, tmp_path, (648, 432), tile_size=256,
                        budget=int(full.bytes * 0.6))
    assert small.info["normal_quality"] < 95 and small.bytes < 0.6 * full.bytes
    assert sorted(p.name for p in (tmp_path / "tiles").iterdir()) == \
        sorted(p.name for p in small.files)   # the 128-px grid's extra tiles are gone


def test_the_depth_grid_reads_back_within_a_code():
    rng = np.random.default_rng(0)
    depth = (300 + rng.normal(0, 2, (300, 400))).astype(np.float32)
    share = np.ones_like(depth)
    share[:50] = 0
    picture, offset, step = maps.depth_grid(depth * (share > 0), share, long_side=200)
    assert picture.shape == (150, 200, 3)
    codes = picture[..., 2].astype(int) * 256 + picture[..., 1]
    assert (codes[:25] == 0).all() and (codes[25:] > 0).all()
    back = offset + (codes[25:] - 1) * step
    truth = cv2.resize(depth, (200, 150), interpolation=cv2.INTER_AREA)[25:]
    assert np.abs(back - truth).max() <= step


def test_the_scale_is_the_calibration_at_the_results_pixels(tmp_path):
    rig = {"K": [[2000.0, 0, 1000.0], [0, 2000.0, 750.0], [0, 0, 1]], "dist": [0, 0, 0, 0, 0],
           "image_size": [2000, 1500], "leds": [{"position_mm": [40, 0, 0], "gain": 1.0}]}
    (tmp_path / "rig.json").write_text(json.dumps(rig))
    meta = {"method": "near", "width": 500, "height": 375, "preview_scale": 4,
            "depth_units": "mm, camera z (perspective)"}
    scale = measure_scale(meta, tmp_path / "rig.json", np.array([299.0, 300.0, 301.0]))
    assert scale["units"] == "mm" and scale["depth_metric"] and scale["z_mm"] == 300.0
    # pixel centres scale about the corner: (c + 0.5) x 1/4 - 0.5
    assert np.allclose(scale["K"], [500.0, 500.0, 249.625, 187.125])
    distant = measure_scale({**meta, "depth_units": "pixel (full-resolution pixel widths)"},
                            tmp_path / "rig.json", None)
    assert distant["units"] == "px"          # no metric depth and no fitted distance
    assert measure_scale(meta, None, np.array([300.0]))["units"] == "px"


def test_frames_link_only_to_pictures_a_browser_shows(tmp_path):
    session, viewer = tmp_path / "s", tmp_path / "s" / "results" / "viewer"
    viewer.mkdir(parents=True)
    for name in ("0.dng", "0.jpg", "1.dng", "2.png"):
        (session / name).write_bytes(b"x")
    meta = {"images": ["0.dng", "1.dng", "2.png"], "lights": [[0, 0, 1]] * 3, "leds": [0, 1, 2]}
    picture = np.zeros((4, 6, 3), np.uint8)
    frames = _frames(session, meta, viewer, {n: picture for n in meta["images"]})
    assert [f["href"] for f in frames] == ["../../0.jpg", None, "../../2.png"]
    assert all(f["uri"].startswith("data:image/jpeg;base64,") for f in frames)


def test_downloads_list_the_results_own_files(solved):
    results = solved / "results"
    (results / ".hidden").write_text("x")
    links = downloads(results)
    names = [d["name"] for d in links]
    assert names[:2] == ["normal.png", "normal.npy"] and ".hidden" not in names
    assert "viewer" not in names and all(d["href"] == "../" + d["name"] for d in links)
    assert next(d for d in links if d["name"] == "normal.npy")["bytes"] == \
        (results / "normal.npy").stat().st_size
