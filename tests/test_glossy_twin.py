"""Glossy objects on the twin (GGX lobes, sim/brdf.py): the robust estimator's accuracy targets.

Renders are small (324 x 216) with distant lights and equal LED gains, so that what is measured
is the gloss and the sensor noise, not the near-field or an uncalibrated LED gain. The ratio
targets are checked on noise-free renders (with the sensor's shot noise the least-squares error
of the matte sphere, 0.6 deg at the 30 deg ring, is already larger than 0.4 x the glossy one);
the absolute ones with noise.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from batchdata import fill

from smartflash.core.session import SessionStore
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.lobe import MIN_KEPT, strength_spread
from smartflash.pipeline.photometry.robust import (
    DistantDesign,
    RobustOptions,
    lobe_exponent,
    robust_fit,
)
from smartflash.pipeline.photometry.solve import PatternSolver, fit_samples
from smartflash.sim.brdf import Polariser, Specular
from smartflash.sim.session import render_session
from smartflash.sim.simrig import DEFAULT_INTENSITY_CD, SimRig

SIZE = (324, 216)


def _render(tmp_path_factory, scene: str, angle: float | None, ks: float, roughness: float,
            noise: bool = True, polariser: Polariser | None = None,
            image_format: str = "linear", light_model: str = "distant"):
    if angle is None:  # today's lens ring: 45 mm radius, 45 mm in front of the lens
        rig = SimRig.ring(gain_spread=0.0, seed=1, polariser=polariser,
                          intensity_cd=DEFAULT_INTENSITY_CD
                          / (polariser.diffuse if polariser else 1))
    else:
        rig = SimRig.off_axis(angle, gain_spread=0.0, seed=1)
    folder = tmp_path_factory.mktemp(f"{scene}-{angle}-{ks}-{roughness}")
    return render_session(folder, scene, size=SIZE, image_format=image_format, seed=1,
                          rig=rig, light_model=light_model, noise=noise,
                          scene_kwargs={"ks": ks, "roughness": roughness})


def _errors(folder, methods=("ls", "robust"), **options) -> dict[str, float]:
    gt = np.load(folder / "gt_normal.npy")
    inside = np.any(gt != 0, axis=2)
    out = {}
    for method in methods:
        result = solve_folder(folder, folder / method, method=method, **options)
        est = np.load(result.files["normal"])
        ok = inside & (np.load(result.files["inliers"]) >= 3)
        assert ok.sum() >= 0.99 * inside.sum()
        out[method] = float(np.degrees(np.arccos(np.clip(np.sum(est * gt, -1), -1, 1)))[ok]
                            .mean())
    return out


@pytest.mark.parametrize("angle,ks,roughness", [(30, 0.5, 0.1), (30, 0.5, 0.2), (30, 0.5, 0.3),
                                                (30, 0.2, 0.3), (16, 0.5, 0.2), (16, 0.5, 0.3),
                                                (16, 0.2, 0.3)])
def test_robust_error_is_under_0_4_of_ls_on_a_glossy_sphere(tmp_path_factory, angle, ks,
                                                            roughness):
    errors = _errors(_render(tmp_path_factory, "sphere", angle, ks, roughness, noise=False))
    assert errors["ls"] > 0.1, errors                     # the gloss matters
    assert errors["robust"] <= 0.4 * errors["ls"], errors


@pytest.mark.parametrize("ks,roughness", [(0.2, 0.3), (0.5, 0.3), (0.5, 0.2)])
def test_robust_is_under_3_degrees_at_the_30_degree_ring_with_noise(tmp_path_factory, ks,
                                                                    roughness):
    errors = _errors(_render(tmp_path_factory, "sphere", 30, ks, roughness))
    assert errors["robust"] <= 3.0 and errors["robust"] < errors["ls"], errors


@pytest.mark.parametrize("angle,ks,roughness", [(16, 0.2, 0.1), (16, 0.5, 0.2), (16, 0.2, 0.3),
                                                (30, 0.5, 0.2), (30, 0.2, 0.3), (30, 0.5, 0.3)])
def test_glossy_relief_plate_error_is_under_0_4_of_ls(tmp_path_factory, angle, ks, roughness):
    """A flat plate close to the camera sees every LED's lobe over most of its area: on a
    patch facing the lens the lobe still differs from light to light (the view direction
    is 10-18 deg off the axis at the frame's edge), raising 4-5 samples by 1-5 %, inside
    every outlier band. The Lambertian-plus-lobe step under the camera's view directions
    (the session's rig file) removes it. Measured 0.13, 0.10, 0.16, 0.15, 0.17, 0.13 of ls;
    the trimming alone (before the lobe step) left 0.41, 0.18, 0.38, 0.40, 0.67, 0.58."""
    folder = _render(tmp_path_factory, "relief", angle, ks, roughness, noise=False)
    errors = _errors(folder, calibration=folder / "rig.json")
    assert errors["ls"] > 0.5 and errors["robust"] <= 0.4 * errors["ls"], errors


@pytest.mark.parametrize("ks,roughness", [(0.2, 0.3), (0.5, 0.3)])
def test_glossy_relief_without_a_camera_finds_its_focal_length(tmp_path_factory, ks,
                                                               roughness):
    """Without the rig file the lobe is tried under an orthographic view and pinholes of
    1-8 times the frame's long side (the twin's camera: 1.57 times): under the orthographic
    view the fits disagree on the strength (quartiles 10^5 apart), and its error stayed
    0.56-0.67 of ls; the best pinhole gives 0.20 and 0.17 of ls, as the rig file's camera
    (0.13-0.17)."""
    folder = _render(tmp_path_factory, "relief", 30, ks, roughness, noise=False)
    errors = _errors(folder)
    assert errors["robust"] <= 0.4 * errors["ls"], errors
    result = json.loads((folder / "robust" / "result.json").read_text())
    focal = result["noise"]["view_focal_px"] / SIZE[0]
    assert 1.4 <= round(focal, 3) <= 2.0, focal  # the candidates either side of 1.57


@pytest.mark.parametrize("angle,ks,roughness", [(30, 0.5, 0.3), (16, 0.2, 0.1)])
def test_the_lobe_step_helps_with_sensor_noise_too(tmp_path_factory, angle, ks, roughness):
    """With the sensor's noise a lobe fit is kept only where it removes more than noise
    could: fewer pixels, a smaller gain (measured 1.49 against 1.51 before it at 30 deg,
    1.57 against 1.57 at 16), never a loss beyond a hundredth of a degree."""
    folder = _render(tmp_path_factory, "relief", angle, ks, roughness)
    plain = _errors(folder, methods=("robust",), robust=RobustOptions(lobe=0.0),
                    calibration=folder / "rig.json")
    errors = _errors(folder, calibration=folder / "rig.json")
    assert errors["robust"] <= plain["robust"] + 0.01 and errors["robust"] < errors["ls"], \
        (errors, plain)


def test_near_light_solving_uses_the_lobe_step(tmp_path_factory):
    """The near-light solver (the appliance's) under each pixel's own light and view
    directions: measured 0.42 deg against 0.66 without the lobe step and 3.28 by ls."""
    folder = _render(tmp_path_factory, "relief", 30, 0.5, 0.3, noise=False, light_model="near")
    near = {"calibration": folder / "rig.json", "methods": ("near",)}
    plain = _errors(folder, robust=RobustOptions(lobe=0.0), **near)["near"]
    ls = _errors(folder, near_method="ls", **near)["near"]
    robust = _errors(folder, **near)["near"]
    assert robust <= 0.75 * plain and robust <= 0.2 * ls, (robust, plain, ls)


def test_lobe_exponent_is_estimated_from_a_glossy_image_and_is_0_for_a_matte_one(
        tmp_path_factory):
    exponents = {}
    for ks in (0.0, 0.5):
        folder = _render(tmp_path_factory, "relief", 30, ks, 0.3, noise=False)
        result = solve_folder(folder, folder / "out", method="robust",
                              calibration=folder / "rig.json")
        exponents[ks] = json.loads(result.files["result"].read_text())["noise"][
            "lobe_exponent"]
    assert exponents[0.0] == 0.0 and 50 <= exponents[0.5] <= 800, exponents


@pytest.mark.parametrize("scene,image_format", [("sphere", "jpeg"), ("relief", "raw")])
def test_no_lobe_is_fitted_to_a_matte_object_under_the_near_model(tmp_path_factory, scene,
                                                                 image_format):
    """Under the lens ring, JPEG noise or a demosaiced raw, a few per cent of a matte object's
    pixels gain from some lobe by chance; their fits disagree on its strength (quartiles 200
    to 10^8 apart) and were measured to cost 0.06 and 0.03 deg (exponents 25 and 1131)."""
    folder = _render(tmp_path_factory, scene, None, 0.0, 0.3, image_format=image_format,
                     light_model="near")
    result = solve_folder(folder, folder / "out", method="near",
                          calibration=folder / "rig.json")
    assert json.loads(result.files["result"].read_text())["noise"]["lobe_exponent"] == 0.0


def test_lobe_strengths_spread_is_the_quartile_ratio():
    strengths = np.linspace(1.0, 7.0, 25, dtype=np.float32)  # quartiles 2.5 and 5.5
    assert strength_spread(strengths) == pytest.approx(5.5 / 2.5)
    assert strength_spread(strengths[:MIN_KEPT - 1]) == np.inf
    assert strength_spread(np.zeros(MIN_KEPT, np.float32)) == np.inf


@pytest.fixture(scope="module")
def crossed_matte(tmp_path_factory):
    kit = Polariser(0.02)
    return _errors(_render(tmp_path_factory, "sphere", None, 0.0, 0.3, polariser=kit))


@pytest.mark.parametrize("roughness", [0.2, 0.3, 0.5])
def test_cross_polarised_lens_ring_is_within_a_degree_of_matte(tmp_path_factory,
                                                               crossed_matte, roughness):
    """Today's ring (10 deg off axis): its highlights overlap and no estimator separates
    them; crossed polarisers (2 % depolarised, exposure raised by 1 / 0.42^2) remove them."""
    glossy = _errors(_render(tmp_path_factory, "sphere", None, 0.5, roughness,
                             polariser=Polariser(0.02)))
    assert glossy["robust"] <= crossed_matte["robust"] + 1.0, (glossy, crossed_matte)


def _crossed_relief(tmp_path_factory, ks: float, roughness: float, noise: bool
                    ) -> dict[str, float]:
    folder = _render(tmp_path_factory, "relief", None, ks, roughness, noise=noise,
                     polariser=Polariser(0.02))
    return _errors(folder, cross_polarised=True, calibration=folder / "rig.json")


@pytest.fixture(scope="module")
def crossed_matte_relief(tmp_path_factory):
    return {noise: _crossed_relief(tmp_path_factory, 0.0, 0.3, noise) for noise in (False, True)}


@pytest.mark.parametrize("roughness,noise", [(0.2, False), (0.3, False), (0.2, True),
                                             (0.3, True)])
def test_cross_polarised_relief_is_within_a_degree_of_matte(tmp_path_factory,
                                                            crossed_matte_relief, roughness,
                                                            noise):
    """The plate under the crossed lens ring: every LED's depolarised residue (2 % of its
    lobe) raises the samples by 1-5 %, smoothly; the lobe step under the camera's view
    directions takes it out. Measured noise-free 0.41 deg at r = 0.2 and 0.54 at 0.3 against
    0.17 matte (trimming alone: 1.95 and 1.58; ls 3.56 and 1.58); with the sensor's noise
    2.76 and 2.38 against 1.84 (ls 4.09, 2.38)."""
    glossy = _crossed_relief(tmp_path_factory, 0.5, roughness, noise)
    matte = crossed_matte_relief[noise]
    assert glossy["robust"] <= matte["robust"] + 1.0, (glossy, matte)
    assert glossy["robust"] <= glossy["ls"] + 0.01
    assert abs(matte["robust"] - matte["ls"]) <= 0.1, matte


def test_a_cross_polarised_session_tells_the_solver(tmp_path_factory, tmp_path):
    rendered = _render(tmp_path_factory, "sphere", None, 0.5, 0.2, image_format="jpeg")
    metas = {}
    for crossed in (True, False):
        store = SessionStore(tmp_path / str(crossed))
        session = fill(store.create(info={"cross_polarised": crossed}), rendered)
        result = solve_folder(session, method="robust")
        metas[crossed] = json.loads(result.files["result"].read_text())
    assert metas[True]["cross_polarised"] is True
    assert metas[False]["cross_polarised"] is False
    assert metas[True]["noise"]["read_sd"] >= 0.0


def test_without_highlights_a_lone_bright_sample_stays_in_the_fit():
    """Crossed polarisers: one sample 20 % above the plane is noise or interreflection, not a
    highlight; the uncrossed fit trims it, the crossed one keeps it (and trims a shadow)."""
    az = np.arange(8) * np.pi / 4
    lights = np.stack([0.5 * np.cos(az), 0.5 * np.sin(az), np.full(8, 0.866)], 1)
    lights = lights.astype(np.float32)
    g_true = np.array([[0.1], [-0.2], [0.6]], np.float32)
    clean = lights @ g_true
    bright = clean.copy()
    bright[2] *= 1.2
    shadowed = clean.copy()
    shadowed[5] *= 0.1
    samples = np.concatenate([bright, shadowed], axis=1)
    valid = np.ones_like(samples, bool)
    design = DistantDesign(lights)
    for highlights, kept in ((True, [7, 7]), (False, [8, 7])):
        g = design.fit(samples, valid.astype(np.float32), slice(None))
        rss = np.zeros(2, np.float32)
        options = RobustOptions(noise=(1e-7, 0.0), highlights=highlights)
        inliers, _ = robust_fit(samples, valid, g, rss, design, options)
        assert inliers.sum(axis=0).tolist() == kept, highlights
        assert not inliers[5, 1]


@pytest.mark.parametrize("image_format", ["linear", "jpeg"])
def test_robust_equals_ls_on_matte_scenes(tmp_path_factory, image_format):
    for scene, angle in (("sphere", None), ("sphere", 30), ("can", 16)):
        errors = _errors(_render(tmp_path_factory, scene, angle, 0.0, 0.3,
                                 image_format=image_format))
        assert abs(errors["robust"] - errors["ls"]) <= 0.1, (scene, angle, errors)


def test_an_unsaturated_highlight_core_keeps_its_clean_samples():
    """A 16-bit linear frame keeps a highlight 10-40 times its pixel's diffuse light: its
    clean samples fall under 5 % of the brightest (a shadow by ls's rule) and the tilted
    plain fit predicts the opposite light below 0. The robust fit keeps the clean side."""
    az = np.arange(8) * np.pi / 4
    lights = np.stack([0.5 * np.cos(az), 0.5 * np.sin(az), np.full(8, 0.866)], 1)
    normal = np.array([0.45, 0.2, 0.87])
    normal /= np.linalg.norm(normal)
    solver = PatternSolver(lights)
    for boost in (10.0, 40.0):
        clean = 0.02 * lights @ normal
        lum = np.round(clean * 65535)[:, None].repeat(2, axis=1)
        lum[0, 1] = min(65000, lum[0, 1] * boost)   # pixel 1: light 0's highlight
        codes = np.full(2, 255, np.uint8)
        g, _, used, _ = fit_samples(lum.astype(np.uint16), codes, "robust", solver,
                                    RobustOptions(noise=(1e-9, 1e-8)), 0.05)
        unit = g / np.linalg.norm(g, axis=0)
        assert np.degrees(np.arccos(np.clip(unit.T @ normal, -1, 1))).max() < 0.3, boost
        assert bin(used[1]).count("1") == 7 and not used[1] & 1, boost


def test_robust_equals_ls_on_a_matte_plate_under_miscalibrated_lights(tmp_path_factory):
    """Light directions off by about 2 deg put every clean sample of the plate a few per
    cent off the model: the tolerance measured from the plain fits (noise.model_tolerance)
    widens the band so that the robust fit does not trim them (1.95 deg without it, against
    ls 0.63)."""
    folder = _render(tmp_path_factory, "relief", 16, 0.0, 0.3, noise=False)
    lights = np.loadtxt(folder / "lights.txt")
    off = lights + np.radians(2.0) * np.random.default_rng(0).standard_normal(lights.shape) \
        / np.sqrt(2.0)
    np.savetxt(folder / "lights.txt", off / np.linalg.norm(off, axis=1, keepdims=True))
    errors = _errors(folder)
    assert errors["ls"] > 0.3 and abs(errors["robust"] - errors["ls"]) <= 0.1, errors


@pytest.mark.parametrize("weak", [1.0, 0.2])
def test_a_lobe_is_fitted_to_one_material_and_to_two(weak):
    """Sample pixels of a sphere (orthographic, lights 30 deg off the axis) with the twin's
    GGX lobe, k_s 0.5 on every pixel or on every other sample pixel with a fifth of it on
    the rest: the fits' strengths differ between the two materials, but a lobe is found."""
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.9, 0.9, (40_000, 2))
    xy = xy[np.einsum("ij,ij->i", xy, xy) < 0.8]
    normals = np.column_stack([xy, np.sqrt(1.0 - np.einsum("ij,ij->i", xy, xy))])
    azimuth = np.arange(8) * np.pi / 4
    lights = np.column_stack([0.5 * np.cos(azimuth), 0.5 * np.sin(azimuth),
                              np.full(8, np.sqrt(0.75))])
    view = np.tile([0.0, 0.0, 1.0], (len(normals), 1))
    strong = np.arange(len(normals)) % 2 == 0
    samples = []
    for light in lights:
        diffuse = 0.5 * np.clip(normals @ light, 0.0, None)
        lit = np.tile(light, (len(normals), 1))
        lobe = np.where(strong, Specular(0.5, 0.3).factor(normals, lit, view),
                        Specular(0.5 * weak, 0.3).factor(normals, lit, view))
        samples.append(diffuse + lobe)
    intensities = np.clip(np.array(samples, np.float32), 0.0, 1.0)
    options = lobe_exponent(intensities, intensities > 0.02, DistantDesign(lights),
                            [(None, None)], RobustOptions(noise=(1e-8, 1e-7)))
    assert options.lobe and 25 <= options.lobe <= 400, options.lobe
