"""The shared-material solver on tiny renders (bench/bench_glossy_brdfs' renderer, written
apart from the solver): gold under a 45 deg ring, a matte sphere, a bare metal's unsolved
pixels, and `--method materials`' files."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.materials import (
    MIN_INFORMATIVE,
    Geometry,
    Material,
    fit_pixels,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import bench_glossy_brdfs as brdfs  # noqa: E402

SIZE = 64


def mean_error(folder: Path, normal: np.ndarray) -> float:
    gt = np.load(folder / "gt_normal.npy")
    ok = np.any(gt != 0, axis=2)
    e = np.degrees(np.arccos(np.clip(np.sum(normal * gt, -1), -1, 1)))
    e[np.all(normal == 0, axis=2)] = 90.0
    return float(e[ok].mean())


@pytest.fixture(scope="module")
def gold(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("gold")
    brdfs.render(folder, "sphere", "metal", 0.15, 1.0, 45, SIZE)
    return folder


def test_gold_sphere_beats_robust_and_records_materials(gold: Path) -> None:
    robust = solve_folder(gold, gold / "robust", method="robust")
    result = solve_folder(gold, gold / "mat", method="materials")
    e_rob = mean_error(gold, np.load(robust.files["normal"]))
    e_mat = mean_error(gold, np.load(result.files["normal"]))
    assert e_mat < 3.0 < e_rob  # the target; robust's lobe sits on the wrong normal
    meta = json.loads((gold / "mat" / "result.json").read_text())
    mats = meta["materials"]["list"]
    assert meta["method"] == "materials" and 1 <= len(mats) <= 3
    # Beckmann slope 0.15 falls to half at about 7 deg off the half vector
    assert any(3.0 < m["half_width_deg"] < 12.0 for m in mats)
    assert sum(m["share"] for m in mats) > 0.1
    index = cv2.imread(str(result.files["materials_png"]), cv2.IMREAD_UNCHANGED)
    gt = np.load(gold / "gt_normal.npy")
    inside = np.any(gt != 0, axis=2)
    assert index.shape == inside.shape and not index[~inside].any()
    assert index[inside].max() >= 2  # some pixels carry a lobe


def test_matte_sphere_keeps_least_squares(tmp_path: Path) -> None:
    brdfs.render(tmp_path, "sphere", "cook-torrance", 0.15, 0.0, 30, SIZE)
    ls = solve_folder(tmp_path, tmp_path / "ls", method="ls")
    mat = solve_folder(tmp_path, tmp_path / "mat", method="materials")
    e_ls = mean_error(tmp_path, np.load(ls.files["normal"]))
    e_mat = mean_error(tmp_path, np.load(mat.files["normal"]))
    assert abs(e_mat - e_ls) < 0.1


def test_bare_metal_pixel_outside_every_lobe_is_unsolved() -> None:
    """No diffuse part, every half vector 30+ deg from the normal: nothing to solve from."""
    zen = np.radians(45)
    az = np.arange(8) * np.pi / 4
    lights = np.stack([np.sin(zen) * np.cos(az), np.sin(zen) * np.sin(az),
                       np.full(8, np.cos(zen))], axis=1).astype(np.float32)
    tilt = np.radians([0.0, 60.0])  # on the axis: all 8 half vectors 22.5 deg away
    normals = np.stack([np.sin(tilt), 0 * tilt, np.cos(tilt)]).astype(np.float32)
    half = lights + np.array([0, 0, 1], np.float32)
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    theta = np.arccos(np.clip(half @ normals, -1, 1))  # (8, 2)
    lobe = np.exp(-np.tan(theta) ** 2 / 0.05 ** 2)  # a sharp lobe (slope 0.05)
    intensities = (0.8 * lobe).astype(np.float32)
    usable = intensities > 0.002
    geo = Geometry.build(lights, 2)
    mat = Material(np.eye(8)[1])
    fit = fit_pixels(intensities, usable, None, geo, [mat], normals, np.full(2, 0.1),
                     floor=1e-3)
    assert (fit.informative < MIN_INFORMATIVE).all() and (fit.material == -1).all()
    assert not fit.normal.any()


def test_near_materials_writes_its_map_and_helps_the_metal(tmp_path: Path) -> None:
    """The appliance's near ring over a half-gold, half-glaze relief (bench_materials'
    render_near, its own Cook-Torrance): --near-method materials fits under each pixel's own
    light vectors; on the gold half its solved normals are closer than robust's."""
    import bench_materials
    bench_materials.render_near(tmp_path, 64)
    gt = np.load(tmp_path / "gt_normal.npy")
    metal = np.arange(gt.shape[1])[None, :].repeat(gt.shape[0], 0) < gt.shape[1] / 2
    errors = {}
    for name in ("robust", "materials"):
        result = solve_folder(tmp_path, tmp_path / name, method="near",
                              calibration=tmp_path / "rig.json", near_method=name,
                              fit_distance=False)
        n = np.load(result.files["normal"])
        e = np.degrees(np.arccos(np.clip(np.sum(n * gt, -1), -1, 1)))
        errors[name] = float(e[metal & np.any(n != 0, axis=2)].mean())
    assert errors["materials"] < errors["robust"] - 5.0
    meta = json.loads((tmp_path / "materials" / "result.json").read_text())
    assert meta["materials"]["list"] and "near" in meta
    assert (tmp_path / "materials" / "materials.png").exists()
