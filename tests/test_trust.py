"""The trust grade: from what a result measures and from its calibration, graded on the twin
with and without a calibration, and carried to the OLED, result.json, the viewer and the
stick's collection page."""

from __future__ import annotations

import json
import threading
from datetime import UTC, datetime, timedelta

import pytest

from smartflash.appliance import pages
from smartflash.appliance.solving import SessionSolver
from smartflash.cli import main
from smartflash.core.config import load_config
from smartflash.pipeline.photometry.trust import GRADES, grade_result

CLEAN = {"width": 648, "height": 432, "light_condition_number": 8.0, "flagged_share": 0.004}
NOW = datetime(2026, 12, 25, tzinfo=UTC).timestamp()


def calibration(days_old: float = 1.0, **extra) -> dict:
    date = datetime.fromtimestamp(NOW, UTC) - timedelta(days=days_old)
    return {"date": date.isoformat(), "image_size": [648, 432],
            "optics": {"focal_length_mm": 35.0, "focus_distance_m": 0.3}, **extra}


def grade(meta=CLEAN, coverage=1.0, residual=0.002, **kwargs):
    kwargs.setdefault("calibration", calibration())
    kwargs.setdefault("nominal", False)
    kwargs.setdefault("capture_camera", {"focal_length_mm": 35.0, "focus_distance_m": 0.3})
    return grade_result(meta, coverage, residual, max_age_days=90, now=NOW, **kwargs)


def test_a_clean_calibrated_result_is_good_and_an_uncalibrated_one_poor():
    good = grade()
    assert (good.grade, good.reasons, good.calibrated) == ("good", [], True)
    nominal = grade(calibration=None, nominal=True)
    assert (nominal.grade, nominal.reasons, nominal.calibrated) == (
        "poor", ["uncalibrated"], False)


@pytest.mark.parametrize(("change", "expected", "reason"), [
    ({"calibration": calibration(days_old=200)}, "fair", "200-day calib"),
    ({"capture_camera": {"focal_length_mm": 50.0, "focus_distance_m": 0.3}}, "poor",
     "other zoom"),
    ({"capture_camera": {"focal_length_mm": 35.0, "focus_distance_m": 0.6}}, "poor",
     "other focus"),
    ({"meta": {**CLEAN, "width": 1296, "height": 864}}, "poor", "other size"),
    ({"coverage": 0.9}, "fair", "90% solved"),
    ({"coverage": 0.5}, "poor", "50% solved"),
    ({"residual": 0.03}, "fair", "fit err 3.0%"),
    ({"residual": 0.08}, "poor", "fit err 8.0%"),
    ({"meta": {**CLEAN, "light_condition_number": 60.0}}, "poor", "lights narrow"),
    ({"meta": {**CLEAN, "flagged_share": 0.05}}, "fair", "5% clipped"),
    ({"meta": {**CLEAN, "warnings": [{"code": "dark_frames", "message": "x"}]}}, "fair",
     "dark frames"),
])
def test_each_concern_lowers_the_grade_and_says_why(change, expected, reason):
    result = grade(**change)
    assert result.grade == expected and reason in result.reasons
    assert all(len(r) <= 13 for r in result.reasons)      # the OLED's result column
    assert GRADES.index(result.grade) > GRADES.index(grade().grade)


def test_a_preview_is_compared_at_full_size():
    assert grade(meta={**CLEAN, "width": 162, "height": 108, "preview_scale": 4}).grade == "good"


def run(tmp_path, script: str) -> int:
    return main(["run", "--simulate", "--out", str(tmp_path), "--size", "96x64", "--poses",
                 "2", "--script", script, "--timeout", "60"])


def test_on_the_twin_uncalibrated_is_graded_below_calibrated_and_says_so_everywhere(tmp_path):
    from smartflash.sim.camera_model import CameraModel
    from smartflash.sim.simrig import SimRig

    config = load_config()
    uncal, cal = tmp_path / "uncal", tmp_path / "cal"
    rig = SimRig.from_config(config.rig, count=8, seed=0)
    rig.save(cal / "data" / "calibration" / "latest.json", CameraModel.canon_1200d().scaled(96, 64))
    grades = {}
    for root in (uncal, cal):
        assert run(root, "wait:idle,press:shutter,wait:idle,insert:stick,wait:idle") == 0
        (session,) = (root / "data" / "sessions").iterdir()
        trust = json.loads((session / "results" / "result.json").read_text())["trust"]
        grades[root] = trust
        banner = (session / "results" / "viewer" / "index.html").read_text()
        collection = (root / "media" / "SMARTSTICK" / "smartflash" / "index.html").read_text()
        assert f'data-grade="{trust["grade"]}"' in banner
        assert f"trust {trust['grade']}" in collection
        word = "uncalibrated" in banner, "uncalibrated" in collection
        assert word == ((True, True) if root == uncal else (False, False))
    assert grades[uncal]["calibrated"] is False and "uncalibrated" in grades[uncal]["reasons"]
    assert grades[cal]["calibrated"] is True
    assert GRADES.index(grades[uncal]["grade"]) > GRADES.index(grades[cal]["grade"])
    # the OLED's result page: the grade and the word beside it
    (session,) = (uncal / "data" / "sessions").iterdir()
    solver = SessionSolver("ls", 1, config.rig, lambda: None)
    summary = solver.solve(session, 8, lambda f, m: None, threading.Event(), lambda s: None)
    page = pages.result_page("RESULT 12:00:00", summary.normal, summary.rows)
    assert page.lines[1:3] == ["trust: poor", "uncalibrated"]


def test_capture_then_solve_exits_0_with_nominal_lights_graded_uncalibrated(tmp_path):
    assert main(["capture", "--simulate", "--out", str(tmp_path), "--size", "96x64"]) == 0
    (session,) = (tmp_path / "sessions").iterdir()
    assert not (session / "lights.txt").exists()
    assert main(["solve", str(session)]) == 0
    result = json.loads((session / "results" / "result.json").read_text())
    assert result["trust"]["calibrated"] is False and result["trust"]["grade"] == "poor"
    assert not (session / "lights.txt").exists()          # nothing written into the session
    # with the device's calibration beside it: near lights, graded calibrated
    from smartflash.sim.camera_model import CameraModel
    from smartflash.sim.simrig import SimRig

    SimRig.from_config(load_config().rig, count=8, seed=0).save(
        tmp_path / "calibration" / "latest.json", CameraModel.canon_1200d().scaled(96, 64))
    assert main(["solve", str(session), "--out", str(tmp_path / "again")]) == 0
    again = json.loads((tmp_path / "again" / "result.json").read_text())
    assert again["method"] == "near" and again["trust"]["calibrated"] is True
