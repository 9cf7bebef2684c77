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


@pytest.mark.slow
def test_the_solver_weighs_each_led_by_its_calibrated_beam(sphere, tmp_path):
    """The twin's LEDs have real beams (mu about 3.5 with a spread, each axis 4 deg off its
    aim): solved with the true beams the sphere is within a degree; told the beams the
    calibration used to assume (aimed at the working distance, mu = 1) it is clearly worse,
    so the solver really uses each LED's own axis and mu."""
    rig = json.loads((sphere / "rig.json").read_text())
    assert np.ptp([led["mu"] for led in rig["leds"]]) > 0.1
    gt = np.load(sphere / "gt_normal.npy")
    errors = {}
    for name in ("true", "nominal", "nominal-axes"):
        leds = rig["leds"]
        if name != "true":
            leds = [dict(led) for led in leds]
            for led in leds:
                aim = np.array([0.0, 0.0, 300.0]) - np.array(led["position_mm"])
                led["axis"] = (aim / np.linalg.norm(aim)).tolist()
                if name == "nominal":
                    led["mu"] = 1.0
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({**rig, "leds": leds}))
        result = solve_folder(sphere, tmp_path / name, method="near", calibration=path)
        solved = (np.load(result.files["inliers"]) >= 3) & np.any(gt != 0, axis=2)
        errors[name] = _angular(np.load(result.files["normal"]), gt, solved).mean()
    assert errors["true"] <= 1.0, errors
    assert errors["nominal-axes"] > errors["true"] + 0.3, errors
    assert errors["nominal"] > errors["nominal-axes"], errors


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


def normal_noise_bound_deg(clean, mask: np.ndarray, full_well_e: float, read_noise_e: float,
                           draws: int = 64) -> float:
    """Mean over `mask` of the per-pixel Cramer-Rao bound of the angular error of any
    unbiased estimate of the normal, from a noise-free render `clean` of the scene (its exact
    per-LED signals, beams and vignetting included) and its true geometry: each LED image is
    I_k = s_k . g + A with g = rho n and s_k = l_k (I_k - A) / (rho n . l_k); shot and read
    noise in the LED frame and in the subtracted ambient frame; the Fisher information
    sum_k s_k s_k^T / sigma_k^2 inverted, projected onto the plane of the normal's tilt and
    divided by rho^2; the mean length of a Gaussian tilt with that covariance (sampled)."""
    rig = json.loads((clean / "rig.json").read_text())
    pos = np.array([led["position_mm"] for led in rig["leds"]])
    points = np.load(clean / "gt_points.npy")[mask].astype(float)
    normal = np.load(clean / "gt_normal.npy")[mask].astype(float) * [1.0, -1.0, -1.0]
    albedo = np.load(clean / "gt_albedo.npy")[mask].astype(float)

    def read(name):
        return cv2.imread(str(clean / f"{name}.png"), cv2.IMREAD_UNCHANGED)[mask] / 65535.0

    ambient = read("ambient")
    fisher = np.zeros((len(points), 3, 3))
    for k in range(len(pos)):
        lit = read(k)
        to_led = pos[k] - points
        unit = to_led / np.linalg.norm(to_led, axis=1, keepdims=True)
        shading = np.einsum("ij,ij->i", normal, unit)
        s = unit * ((lit - ambient) / (albedo * np.clip(shading, 1e-3, None)))[:, None]
        var = ((lit + ambient) * full_well_e + 2 * read_noise_e ** 2) / full_well_e ** 2
        fisher += np.einsum("ij,ik->ijk", s, s) / var[:, None, None] * (shading > 0.05)[
            :, None, None]
    tilt = np.eye(3)[None] - np.einsum("ij,ik->ijk", normal, normal)
    cov = tilt @ np.linalg.inv(fisher) @ tilt / (albedo ** 2)[:, None, None]
    spread = np.sqrt(np.clip(np.linalg.eigvalsh(cov)[:, 1:], 0.0, None))       # (M, 2)
    sample = np.random.default_rng(0).standard_normal((draws, 1, 2)) * spread[None]
    return float(np.degrees(np.linalg.norm(sample, axis=2)).mean())


@pytest.mark.slow
def test_noisy_plate_error_is_the_sensor_noise_not_the_solver(plate, plate_solved, tmp_path):
    """Issue 6 asks <= 1 deg with noise. On the flat plate every LED lies 10 deg off the
    normal, so its tilt comes from small differences of noisy samples: with the twin's sensor
    (25000 e- full well) and its real beams and vignetting, the Cramer-Rao bound of ANY
    per-pixel estimate, averaged over the plate, is about 2 deg. So this asserts what can
    hold (issue 14: within 0.2 deg of the bound): the fitted solve comes that close to the
    bound, is as good as one told the true distance, and the JPEG plate stays under 2.5 deg."""
    _, _, err_fitted, solved = plate_solved
    gt = np.load(plate / "gt_normal.npy")
    clean = render_session(tmp_path / "clean", "relief", size=SIZE, image_format="linear",
                           seed=2, noise=False)
    bound = normal_noise_bound_deg(clean, solved, Sensor().full_well_e, Sensor().read_noise_e)
    assert 1.3 < bound < 3.0, bound
    assert err_fitted <= bound + 0.2, (err_fitted, bound)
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
