"""Camera response from the twin's bracketed white card; the loader inverts it; the desktop
command; bracket errors; auto-exposure's choice from the camera's list within the LED cover."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from smartflash.cli import main
from smartflash.core.config import load_config
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.response import fit_bracket_folder, fit_response
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.load import DecodeOptions, decode_image
from smartflash.pipeline.photometry.raw import shrink
from smartflash.rig.autoexposure import _pick
from smartflash.rig.bracket_plan import bracket_speeds
from smartflash.sim.calibration_scenes import render_response_bracket
from smartflash.sim.camera import CANON_SHUTTER_SPEEDS
from smartflash.sim.engine import tone_curve
from smartflash.sim.session import render_session

SIZE = (324, 216)


@pytest.fixture(scope="module")
def bracket(tmp_path_factory):
    return render_response_bracket(tmp_path_factory.mktemp("bracket"), "standard", size=SIZE)


def _error(result, folder) -> float:
    n = np.load(result.out_dir / "normal.npy")
    gt = np.load(folder / "gt_normal.npy")
    m = (cv2.imread(str(folder / "mask.png"), 0) > 0) & (np.linalg.norm(n, axis=2) > 0)
    return float(np.degrees(np.arccos(np.clip(np.sum(n * gt, axis=2), -1, 1)))[m].mean())


def _with_curve(folder, curve, path):
    """The twin's rig.json with `curve` as the calibration's response, written to `path`."""
    rig = json.loads((folder / "rig.json").read_text())
    rig["response"] = curve.to_json()
    path.write_text(json.dumps(rig))
    return path


def _solve(folder, out, calibration):
    return _error(solve_folder(folder, out_dir=out, method="near", calibration=calibration,
                               mask=folder / "mask.png"), folder)


@pytest.fixture(scope="module")
def curve(bracket):
    return fit_bracket_folder(bracket)


def _true_inverse(profile: str) -> np.ndarray:
    levels = np.linspace(0, 1, 65536)
    return np.interp(np.arange(256), tone_curve(levels, profile) * 255, levels)


def test_fitted_curve_follows_the_twins_standard_curve(curve):
    """The smooth fit within 2 % (luma) and 2.5 % (channels) of the true inverse from code 20
    to 250, the top codes included (a sample where any channel reached the top code left out
    of every channel: blue came out 13 % high at 250 otherwise); the gain step's plan is 8
    stops in third stops over the 1200D's list (25 frames); the uncertainty stored."""
    truth = _true_inverse("standard")
    ratio = curve.luma / curve.luma[128] / (truth / truth[128])
    assert np.all(np.abs(ratio[20:251] - 1) < 0.02), ratio[20:251].round(3)
    channels = curve.channels / curve.channels[128] / (truth / truth[128])[:, None]
    assert np.all(np.abs(channels[20:251] - 1) < 0.025), channels[20:251].round(3)
    assert np.all(np.isfinite(curve.channels)) and np.all(np.diff(curve.channels, axis=0) >= 0)
    assert curve.frames == 25 and curve.stops == pytest.approx(8.0, abs=0.2)
    assert curve.top_code == 250       # 0.98 x the clip code 255, as the sRGB path's limit
    green = curve.to_json()["uncertainty"]["green"]
    assert green["widest_gap_stops"] == 0.0 and green["codes_seen"][1] == 249
    assert 0 < green["max_pct"] < 1 and 0.02 < green["residual_stops"] < 0.2


@pytest.fixture(scope="module")
def standard_sphere(tmp_path_factory):
    return render_session(tmp_path_factory.mktemp("sphere"), "sphere", size=SIZE,
                          profile="standard")


def test_strong_s_curve_sphere_assuming_srgb_is_degrees_off(standard_sphere, tmp_path):
    """The contrast figure: a "standard" style's JPEGs solved as if sRGB (4.98 deg)."""
    error = _solve(standard_sphere, tmp_path / "srgb", standard_sphere / "rig.json")
    print(f"S-curve sphere assuming sRGB: {error:.3f} deg")
    assert 4.5 < error < 5.1, error


def test_strong_s_curve_sphere_solves_with_the_fitted_curve(standard_sphere, curve, tmp_path):
    """With the curve fitted from the bracket, one frame per LED: 0.86 deg, the floor that
    the sensor's noise and 8-bit codes set (pure sRGB JPEGs of the same sphere: 0.80 deg, its
    DNGs 0.54 deg; noise-free sRGB JPEGs 0.55 deg)."""
    error = _solve(standard_sphere, tmp_path / "fit",
                   _with_curve(standard_sphere, curve, tmp_path / "c.json"))
    print(f"S-curve sphere, fitted curve, 1 frame per LED: {error:.3f} deg")
    assert error < 0.9, error


def test_strong_s_curve_sphere_with_four_frames_per_led_meets_the_target(curve, tmp_path):
    """The issue's target, <= 0.6 deg with the fitted curve, in the fine mode's 4 frames per
    LED (averaged in linear space): 0.50 deg measured."""
    folder = render_session(tmp_path / "sphere", "sphere", size=SIZE, profile="standard",
                            frames_per_led=4)
    error = _solve(folder, tmp_path / "fit", _with_curve(folder, curve, tmp_path / "c.json"))
    print(f"S-curve sphere, fitted curve, 4 frames per LED: {error:.3f} deg")
    assert error <= 0.6, error


def test_decode_through_the_response_linearises_each_channel(curve, tmp_path):
    """An 8-bit file through a response: each channel by its own table (row bands give
    what the whole image gives), the solved channel BT.601 of the linear channels, a pixel
    saturated where any channel reaches the curve's top code; 16-bit files stay linear."""
    image = np.random.default_rng(1).integers(0, 256, (1100, 1332, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "0.png"), image)
    decoded = decode_image(tmp_path / "0.png", 1, DecodeOptions(response=curve))
    linear = cv2.LUT(image, curve.colour_lut)
    assert not decoded.is_srgb
    assert np.array_equal(decoded.grey, cv2.cvtColor(linear, cv2.COLOR_BGR2GRAY))
    assert np.array_equal(decoded.colour, shrink(linear, 2))
    assert np.array_equal(decoded.saturated > 0, image.max(axis=2) >= curve.top_code)
    cv2.imwrite(str(tmp_path / "1.png"), image.astype(np.uint16) * 257)
    assert decode_image(tmp_path / "1.png", 1, DecodeOptions(response=curve)).grey.max() > 65000


@pytest.fixture(scope="module")
def orange_sphere(tmp_path_factory, curve):
    """A saturated orange sphere's "standard" JPEGs (noise-free) and a calibration with the
    fitted curve."""
    root = tmp_path_factory.mktemp("orange")
    folder = render_session(root / "jpeg", "sphere", size=SIZE, profile="standard",
                            noise=False, scene_kwargs={"albedo": (0.8, 0.3, 0.15)})
    return folder, _with_curve(folder, curve, root / "c.json")


def test_coloured_sphere_is_linearised_channel_by_channel(orange_sphere, tmp_path):
    """A camera curves each channel and the loader inverts each: the orange sphere solves
    about as well as a grey one (0.76 deg; grey 0.55 noise-free)."""
    folder, calibration = orange_sphere
    error = _solve(folder, tmp_path / "channels", calibration)
    print(f"orange S-curve sphere, per channel: {error:.3f} deg")
    assert error < 0.85, error


def test_the_luma_shortcut_would_fail_for_coloured_surfaces(orange_sphere, curve, tmp_path):
    """Why per channel: the inverse luma curve applied to the JPEG's luma (reproduced here as
    16-bit linear files) is proportional to the shading for sRGB only (load.py); under the
    S-curve the orange sphere then loses degrees."""
    folder, calibration = orange_sphere
    shortcut = tmp_path / "shortcut"
    shortcut.mkdir()
    for path in folder.iterdir():
        if path.suffix == ".jpg":
            luma = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            cv2.imwrite(str(shortcut / f"{path.stem}.png"), curve.luma_lut[luma])
        elif path.is_file():
            shutil.copy(path, shortcut / path.name)
    error = _solve(shortcut, tmp_path / "luma", calibration)
    print(f"orange S-curve sphere, luma shortcut: {error:.3f} deg")
    assert error > 2.0, error


def test_calibrate_response_command_stores_the_curve(bracket, tmp_path, capsys):
    out = tmp_path / "calibration.json"
    out.write_text(json.dumps({"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "leds": []}))
    assert main(["calibrate", "response", str(bracket), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["K"][0][0] == 1 and len(data["response"]["luma"]) == 256
    assert data["response"]["method"] == "debevec-malik-1997-all-pixels"
    assert main(["calibrate", "response", str(tmp_path), "--out", str(out)]) == 1
    assert "bracket.json: no bracket index" in capsys.readouterr().err


def test_a_bracket_without_a_usable_range_is_named(bracket):
    frames = [np.full((40, 60, 3), 90 + k, np.uint8) for k in range(6)]
    with pytest.raises(CalibrationError, match="no usable range.*from 90 to 95"):
        fit_response(frames, [0.01 * 2 ** k for k in range(6)])
    with pytest.raises(CalibrationError, match="spans 2.0 stops"):
        fit_response(frames[:5], [0.01 * 2 ** (k / 2) for k in range(5)])


def test_calibrate_response_names_a_bracket_without_a_usable_range(tmp_path, capsys):
    records = []
    for k in range(6):
        cv2.imwrite(str(tmp_path / f"b{k}.jpg"), np.full((40, 60, 3), 90 + k, np.uint8))
        records.append({"file": f"b{k}.jpg", "shutter_s": 0.01 * 2 ** k})
    (tmp_path / "bracket.json").write_text(json.dumps({"frames": records}))
    out = tmp_path / "calibration.json"
    out.write_text(json.dumps({"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "leds": []}))
    assert main(["calibrate", "response", str(tmp_path), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "(b0.jpg to b5.jpg)" in err
    assert "shift or widen the shutter range" in err
    assert "response" not in json.loads(out.read_text())      # the calibration is untouched


def test_bracket_speeds_keep_to_the_cameras_list_and_the_led_cover():
    """Third stops over the 1200D's list, each the APEX time behind its label."""
    speeds = bracket_speeds(CANON_SHUTTER_SPEEDS, 0.05, longest_s=0.25)
    assert speeds[0].label == "1/15" and speeds[0].seconds == 2 ** -4   # 1.4 x 0.05 s
    assert all(s.label in CANON_SHUTTER_SPEEDS for s in speeds)
    assert len(speeds) == 25 and speeds[-1].seconds == 2 ** -12          # "1/4000"
    steps = np.diff([s.apex for s in speeds])
    assert np.allclose(steps, 1 / 3)
    assert bracket_speeds(CANON_SHUTTER_SPEEDS, 1.0, longest_s=0.25)[0].label == "1/4"


def test_auto_exposure_picks_the_longest_listed_speed_not_above_the_wanted_time():
    assert _pick(list(CANON_SHUTTER_SPEEDS), 0.052) == ("1/20", 0.05)
    assert _pick(list(CANON_SHUTTER_SPEEDS), 1e-6) == ("1/4000", 1 / 4000)
    assert _pick(["bulb", "1/60", "1/30"], 0.02) == ("1/60", 1 / 60)


def test_fine_mode_capture_meters_and_records_the_exposure(tmp_path):
    """smartflash capture --simulate --mode fine: a metering frame sets the shutter so the
    object's bright end lands at about 0.75 of full scale; 4 frames per LED are kept."""
    assert main(["capture", "--simulate", "--mode", "fine", "--size", "96x64",
                 "--out", str(tmp_path)]) == 0
    (session,) = (tmp_path / "sessions").iterdir()
    manifest = json.loads((session / "session.json").read_text())
    exposure = manifest["exposure"]
    assert exposure["source"] == "auto" and exposure["shutter_speed"] in CANON_SHUTTER_SPEEDS
    assert 0.5 <= exposure["metering"]["expected_level"] <= 0.75
    assert manifest["capture"].pop("timing")["frames"] == 36    # the capture time per frame
    assert manifest["capture"] == {"mode": "fine", "leds": list(range(8)), "frames_per_led": 4,
                                   "ambient_frames": 4}
    assert exposure["seconds"] + load_config().leds.settle_s <= load_config().leds.max_on_s
