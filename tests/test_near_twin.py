"""Near-light solving on the digital twin (smartflash.sim renders, an independent model)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from smartflash.cli import main
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.sim.camera_model import Sensor
from smartflash.sim.session import render_session

SIZE = (324, 216)


def _angular(est, truth, mask):
    return np.degrees(np.arccos(np.clip(np.sum(est * truth, axis=-1), -1, 1)))[mask]


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    return render_session(tmp_path_factory.mktemp("sphere"), "sphere", size=SIZE,
                          image_format="linear", seed=1)


@pytest.fixture(scope="module")
def plate(tmp_path_factory):
    return render_session(tmp_path_factory.mktemp("plate"), "relief", size=SIZE,
                          image_format="linear", seed=2)


def _compare(folder, **near_kwargs):
    gt = np.load(folder / "gt_normal.npy")
    ls = solve_folder(folder, folder / "ls", method="ls")
    near = solve_folder(folder, folder / "near", method="near",
                        calibration=folder / "rig.json", **near_kwargs)
    solved = (np.load(near.files["inliers"]) >= 3) & (np.load(ls.files["inliers"]) >= 3)
    solved &= np.any(gt != 0, axis=2)
    err_ls = _angular(np.load(ls.files["normal"]), gt, solved).mean()
    err_near = _angular(np.load(near.files["normal"]), gt, solved).mean()
    return near, err_ls, err_near, solved


@pytest.mark.slow
def test_sphere_near_beats_distant_lights_fourfold_and_is_under_a_degree(sphere):
    near, err_ls, err_near, _ = _compare(sphere)
    assert err_near <= err_ls / 4, (err_ls, err_near)
    assert err_near <= 1.0, err_near
    info = near.meta["near"]
    assert info["iterations"] >= 2 and info["history"][-1]["change_mm"] < 0.05
    depth = np.load(near.files["depth"])
    truth = np.load(sphere / "gt_depth.npy")
    inside = (depth > 0) & (truth > 0)
    # The distance is fitted (weakly observable): within 1.5 % of the truth.
    assert abs(np.median(depth[inside] - truth[inside])) < 0.015 * np.median(truth[inside])


@pytest.fixture(scope="module")
def plate_solved(plate):
    return _compare(plate)


@pytest.mark.slow
def test_plate_depth_is_flat_where_distant_lights_bend_it(plate, plate_solved):
    near, err_ls, err_near, solved = plate_solved
    assert err_near <= err_ls / 4, (err_ls, err_near)
    depth = np.load(near.files["depth"])
    truth = np.load(plate / "gt_depth.npy")
    # The engraving is in the truth too: what is left over must be flat within 0.5 mm.
    left = (depth - truth)[solved]
    assert np.ptp(np.percentile(left, [1, 99])) < 0.5
    # The distant-light depth of the same plate (pixel units, ~0.8 mm here) is far from flat.
    ls_depth = solve_folder(plate, plate / "lsd", method="ls", depth=True).files["depth"]
    pixel_mm = 300.0 / json.loads((plate / "rig.json").read_text())["K"][0][0]
    bent = np.load(ls_depth)[solved] * pixel_mm
    assert np.ptp(np.percentile(bent, [1, 99])) > 10 * np.ptp(np.percentile(left, [1, 99]))


def normal_noise_bound_deg(rig: dict, peak: float, full_well_e: float, read_noise_e: float,
                           distance_mm: float = 300.0, draws: int = 200_000) -> float:
    """Cramer-Rao bound of the mean angular error of any unbiased per-pixel estimate of a
    frontal normal at the centre of a plate at `distance_mm`, the brightest LED image at
    `peak` of full well: Fisher information sum_k s_k s_k^T / sigma_k^2 of I_k = s_k . g with
    shot and read noise, its inverse projected onto the plane of the normal's tilt, and the
    mean length of a Gaussian tilt with that covariance (sampled)."""
    pos = np.array([led["position_mm"] for led in rig["leds"]])
    gains = np.array([led["gain"] for led in rig["leds"]])
    axes = np.array([led["axis"] for led in rig["leds"]])
    point, normal = np.array([0.0, 0.0, distance_mm]), np.array([0.0, 0.0, -1.0])
    towards = pos - point
    r = np.linalg.norm(towards, axis=1)
    unit = towards / r[:, None]
    s = unit * (gains * np.clip(-(unit * axes).sum(1), 0, None) / r ** 2)[:, None]
    s *= peak / (s @ normal).max()
    sigma = np.sqrt((s @ normal) * full_well_e + read_noise_e ** 2) / full_well_e
    tilt = np.eye(3) - np.outer(normal, normal)
    cov = tilt @ np.linalg.inv((s / sigma[:, None] ** 2).T @ s) @ tilt
    spread = np.sqrt(np.linalg.eigvalsh(cov)[1:])
    sample = np.random.default_rng(0).standard_normal((draws, 2)) * spread
    return float(np.degrees(np.linalg.norm(sample, axis=1)).mean())


@pytest.mark.slow
def test_noisy_plate_error_is_the_sensor_noise_not_the_solver(plate, plate_solved, tmp_path):
    """Issue 6 asks <= 1 deg with noise. On the flat plate every LED lies 10 deg off the
    normal, so its tilt comes from small differences of noisy samples: with the twin's sensor
    (25000 e- full well, the plate's brightest image at ~0.55 of it) the Cramer-Rao bound of
    ANY per-pixel estimate is 1.7 deg (1.3 deg even at full well). So this asserts what can
    hold: the fitted solve comes within 10 % of that bound, is as good as one told the true
    distance, and the JPEG plate stays under 2 deg."""
    _, _, err_fitted, solved = plate_solved
    gt = np.load(plate / "gt_normal.npy")
    rig = json.loads((plate / "rig.json").read_text())
    peak = max(np.percentile(cv2.imread(str(plate / f"{k}.png"), cv2.IMREAD_UNCHANGED), 99.9)
               for k in range(8)) / 65535.0
    bound = normal_noise_bound_deg(rig, peak, Sensor().full_well_e, Sensor().read_noise_e)
    assert 1.5 < bound < 2.2, bound
    assert err_fitted <= 1.1 * bound, (err_fitted, bound)
    known = solve_folder(plate, tmp_path / "known", method="near",
                         calibration=plate / "rig.json", distance=300.0, fit_distance=False)
    err_known = _angular(np.load(known.files["normal"]), gt, solved).mean()
    assert err_fitted <= err_known + 0.05, (err_fitted, err_known)
    jpeg = render_session(tmp_path / "jpeg", "relief", size=SIZE, seed=2)
    _, _, err_jpeg, _ = _compare(jpeg)
    assert err_jpeg <= 2.0, err_jpeg


@pytest.mark.slow
def test_quieter_plate_gets_under_a_degree(tmp_path):
    """With 4x the electrons (a larger full well, or 4 frames averaged per LED) the bound is
    0.87 deg, and the solve with the fitted distance meets the issue's 1 deg."""
    folder = render_session(tmp_path / "quiet", "relief", size=SIZE, image_format="linear",
                            seed=2, sensor=Sensor(full_well_e=100_000.0))
    near, _, err_near, _ = _compare(folder)
    assert err_near <= 1.0, err_near
    assert abs(near.meta["near"]["distance_mm"] - 300.0) < 2.0


def test_noise_free_plate_with_known_distance_is_exact(tmp_path):
    folder = render_session(tmp_path / "clean", "relief", size=SIZE, image_format="linear",
                            noise=False)
    _, err_ls, err_near, _ = _compare(folder, distance=300.0, fit_distance=False)
    assert err_near < 0.1 and err_ls > 10
    # Fitted from 290 mm: the distance is found too.
    near, _, err_fit, _ = _compare(folder, distance=290.0)
    assert abs(near.meta["near"]["distance_mm"] - 300.0) < 0.5
    assert err_fit < 0.1


def test_near_needs_a_calibration_file(sphere, tmp_path, capsys):
    with pytest.raises(SolveInputError, match="--method near needs --calibration"):
        solve_folder(sphere, tmp_path / "x", method="near")
    assert main(["solve", str(sphere), "--method", "near", "--calibration",
                 str(tmp_path / "missing.json"), "--out", str(tmp_path / "y")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.json" in err[0]


def test_near_from_the_cli_reports_convergence(sphere, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["solve", str(sphere), "--method", "near", "--calibration",
                 str(sphere / "rig.json"), "--distance", "290", "--fixed-distance",
                 "--out", str(out)]) == 0
    meta = json.loads((out / "result.json").read_text())
    assert meta["near"]["distance_start_mm"] == 290.0 == meta["near"]["distance_mm"]
    assert meta["near"]["iterations"] == len(meta["near"]["history"])
    assert "near:" in capsys.readouterr().err
    assert np.load(out / "depth.npy").max() > 200
