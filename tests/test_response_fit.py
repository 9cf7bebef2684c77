"""The shutter's APEX times, the smooth response fit on measured tone curves, the bracket
check's refusals, and the labels in bracket.json (synthetic cards: fast)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from smartflash.core.shutter import HALVES, THIRDS, Shutter, grid_of, speeds, true_seconds
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.response import fit_bracket_folder, fit_response
from smartflash.rig.bracket_plan import bracket_speeds
from smartflash.sim.calibration_scenes import render_response_bracket
from smartflash.sim.camera import CANON_SHUTTER_SPEEDS
from smartflash.sim.engine import tone_curve

HALF_STOPS = ("1/4000", "1/3000", "1/2000", "1/1500", "1/1000", "1/750", "1/500", "1/350",
              "1/250", "1/180", "1/125", "1/90", "1/60", "1/45", "1/30", "1/20", "1/15",
              "1/10", "1/8", "1/6", "1/4", "0.3", "0.5", "0.7", "1")


def test_labels_give_the_apex_power_of_two():
    """ISO 2720's nominal labels: 1/30 is 2^-5 s, 1/125 2^-7 s, 1/15 2^-4 s (0.09 stop off);
    1/6 is 2^(-8/3) s on a third-stop dial and 2^-2.5 s on a half-stop one; a time off
    both grids and a bare time keep their value."""
    assert Shutter.from_label("1/30").seconds == 2 ** -5
    assert Shutter.from_label("1/125").seconds == 2 ** -7
    assert Shutter.from_label("1/15").apex == pytest.approx(4.0)
    assert Shutter.from_label("1/6", THIRDS).seconds == pytest.approx(2 ** (-8 / 3))
    assert Shutter.from_label("1/6", HALVES).seconds == pytest.approx(2 ** -2.5)
    assert Shutter.from_label("1/45", HALVES).seconds == pytest.approx(2 ** -5.5)
    assert Shutter.from_label('30"').seconds == 32.0          # 2^5 s
    assert Shutter.from_label("bulb") is None
    assert true_seconds(0.0143) == 0.0143           # 0.13 stop off any third or half
    assert true_seconds(0.3, HALVES) == pytest.approx(2 ** -1.5)   # Canon's half-stop "0.3"
    assert Shutter.exact(0.01).seconds == 0.01 and Shutter.exact(0.01).label == ""
    assert grid_of(CANON_SHUTTER_SPEEDS) == THIRDS and grid_of(HALF_STOPS) == HALVES
    assert [s.seconds for s in speeds(["auto", "1/90"])] == [pytest.approx(2 ** -6.5)]


def _card(step: float, profile: str, spread: float = 0.36, stops: float = 8.0,
          seed: int = 0, times: list[float] | None = None,
          channels: tuple[float, float, float] = (1.0, 1.0, 1.0)
          ) -> tuple[list[np.ndarray], list[float]]:
    """An evenly lit card (a falloff of `spread` stops to the corners) in BGR `channels`
    (linear scales), shot noise of 1 %, developed through `profile`, at 1.4 x full scale
    down `stops` in `step`s (or at `times`)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:96, 0:144]
    r2 = ((xx - 72) ** 2 + (yy - 48) ** 2) / (72 ** 2 + 48 ** 2)
    card = 2.0 ** (-spread * r2)[..., None] * np.asarray(channels)
    if times is None:
        times = [1.4 * 2.0 ** (-k * step) for k in range(int(round(stops / step)) + 1)]
    frames = []
    for t in times:
        linear = np.clip(card * t * (1 + 0.01 * rng.standard_normal(card.shape)), 0, 1)
        frames.append(np.round(tone_curve(linear, profile) * 255).astype(np.uint8))
    return frames, times


def _worst(curve, profile: str, low: int = 20, high: int = 246) -> float:
    levels = np.linspace(0, 1, 65536)
    truth = np.interp(np.arange(256), tone_curve(levels, profile) * 255, levels)[low:high]
    ratio = curve.channels[low:high, 1] / truth
    return float(np.abs(ratio / np.exp(np.log(ratio).mean()) - 1).max())


@pytest.mark.parametrize("profile", ["canon-eos-like", "pentax-k5", "standard"])
def test_half_stops_on_an_even_card_fit_measured_curves(profile):
    """The bracket of the issue: half stops, 0.36 stop of falloff, frames whose code bands
    do not overlap. The smoothness prior fixes the curve within 2 % over codes 20-245
    (measured 1.3-1.5 %; Robertson's staircase was 12-14 % off); no NaN, every code."""
    curve = fit_response(*_card(0.5, profile))
    assert _worst(curve, profile) < 0.02
    assert np.all(np.isfinite(curve.channels)) and np.all(np.isfinite(curve.luma))
    assert 0 < curve.uncertainty["green"]["widest_gap_stops"] < 0.25


def test_a_bracket_in_whole_stops_is_refused_naming_the_missing_codes():
    """Whole stops on an even card leave 0.65 stop between the frames' code bands: more
    than the prior bridges, so the fit refuses, naming the codes and the remedy."""
    with pytest.raises(CalibrationError, match=r"codes \d+-\d+ never seen \(a gap of 0\.6\d "
                                               r"stop.*take the bracket in third stops"):
        fit_response(*_card(1.0, "canon-eos-like"))


def test_a_channel_without_its_mid_code_still_fits():
    """OpenCV's Robertson divided by code 128 and returned NaN when a channel never showed
    it; here a yellow card whose blue codes stay below 110 gives a finite, rising curve."""
    curve = fit_response(*_card(1 / 3, "canon-eos-like", channels=(0.06, 1.0, 1.0)))
    blue = curve.channels[:, 0]
    assert curve.uncertainty["blue"]["codes_seen"][1] < 110
    assert np.all(np.isfinite(blue)) and np.all(np.diff(blue) >= 0) and blue[128] > blue[60]


def test_the_gain_steps_plan_passes_its_own_check_on_real_speed_lists():
    """The plan (third stops where listed, else the camera's halves) over the 1200D's list
    and a Canon half-stop list fits an even card without refusal, within 2 %."""
    for choices in (CANON_SHUTTER_SPEEDS, HALF_STOPS):
        plan = bracket_speeds(choices, 1.0 / 1.4)
        assert all(s.label in choices for s in plan) and 17 <= len(plan) <= 25
        times = [s.seconds for s in plan]
        curve = fit_response(*_card(0.0, "nikon-d7000", times=times, seed=1))
        assert _worst(curve, "nikon-d7000") < 0.02


def test_bracket_json_labels_give_the_times_not_their_face_values(tmp_path):
    """A half-stop camera's bracket whose records carry the labels' face values as
    shutter_s (1/45 as 0.0222 s, 2^-5.5 s is 0.0221...; 1/350 as 0.00286, true 0.00276): the
    fit reads the labels by the APEX rule. Taken at face value the same frames bend the
    curve by more."""
    folder = render_response_bracket(tmp_path / "b", "sony-rx100m2", size=(144, 96),
                                     step_stops=0.5, speeds=HALF_STOPS, nominal=True)
    records = json.loads((folder / "bracket.json").read_text())["frames"]
    assert any(abs(r["shutter_s"] / r["true_s"] - 1) > 0.03 for r in records)
    good = fit_bracket_folder(folder)
    frames = [cv2.imread(str(folder / r["file"])) for r in records]
    face = fit_response(frames, [r["shutter_s"] for r in records])
    assert _worst(good, "sony-rx100m2") < 0.03
    assert _worst(face, "sony-rx100m2") > _worst(good, "sony-rx100m2") + 0.005


def test_two_cells_of_the_curve_table(tmp_path):
    """bench_response_curves' table, two cells at a small size: the Canon curve, half stops
    on the vignetted card and a half-stop camera with nominal labels; the sphere solved with
    the fitted curve within 0.1 deg of the same sphere with the exact inverse (bench, 324 x
    216, 4 frames: 0.63 and 0.67 against 0.61)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
    from bench_response_curves import DESIGNS, exact_curve, sphere_error

    from smartflash.sim.session import render_session

    size, profile = (216, 144), "canon-eos-like"
    sphere = render_session(tmp_path / "sphere", "sphere", size=size, profile=profile,
                            scene_kwargs={"albedo": (0.7, 0.55, 0.45)})
    exact = sphere_error(sphere, exact_curve(profile), tmp_path / "exact")
    for design in ("half/vignetted", "half/nominal"):
        folder = render_response_bracket(tmp_path / design.replace("/", "-"), profile,
                                         size=size, **DESIGNS[design])
        fitted = sphere_error(sphere, fit_bracket_folder(folder),
                              tmp_path / f"solve-{design.replace('/', '-')}")
        assert fitted < exact + 0.1, (design, fitted, exact)
