"""Each mirror pose checked as it is taken, end to end on the twin: a pose without tilting the
mirror, one with an LED hidden and one with the board out of view are each refused on the
OLED, the machine back in the guide for the same pose; the calibration then completes with
every other pose kept. An end-of-run failure goes back to the pose it names."""

from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

from PIL import Image, ImageDraw

from smartflash.appliance import pages
from smartflash.appliance.controller import CalibrationRun
from smartflash.appliance.states import _resume_point
from smartflash.cli import main
from smartflash.core.session import read_manifest
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.sim.world import ScriptError, parse_script

SCRIPT = ("hold:mode, wait:guiding, tilt:mirror, press:shutter, wait:guiding, "
          "press:shutter, wait:guiding, "                          # not tilted: refused
          "tilt:mirror, hide:led:5, press:shutter, wait:guiding, "  # LED 5 covered: refused
          "show:led:5, move:board:out, press:shutter, wait:guiding, "   # no board: refused
          "move:board:in, press:shutter, wait:gain_guide, hold:mode, wait:idle")


def title_is(image: Image.Image, text: str) -> bool:
    expected = Image.new("1", (128, 64), 0)
    draw = ImageDraw.Draw(expected)
    draw.rectangle((0, 0, 127, pages.TITLE_H - 1), fill=1)
    draw.text((1, 0), text, font=pages.FONT, fill=0)
    box = (0, 0, 1 + 6 * len(text), pages.TITLE_H)
    return image.convert("1").crop(box).tobytes() == expected.crop(box).tobytes()


def test_bad_poses_are_refused_at_once_and_the_rest_kept(tmp_path):
    assert main(["run", "--simulate", "--out", str(tmp_path), "--size", "432x288", "--poses",
                 "2", "--script", SCRIPT, "--timeout", "60"]) == 0
    (run,) = (tmp_path / "data" / "calibration-sessions").iterdir()
    folders = {p.name: read_manifest(p) for p in run.iterdir() if p.name.startswith("pose")}
    refused = {name: m["error"] for name, m in folders.items() if m["status"] != "complete"}
    assert sorted(refused) == ["pose-1", "pose-1-retake1", "pose-1-retake2"]
    assert re.search(r"tilted 0\.\d deg from an earlier pose", refused["pose-1"])
    assert "LED 5" in refused["pose-1-retake1"]
    assert "board not found" in refused["pose-1-retake2"]
    # the board-less pose stopped after its first frame, the hidden LED's at its own frame
    files = {name: sorted(p.name for p in (run / name).iterdir()) for name in refused}
    assert not any(n.startswith("0.") for n in files["pose-1-retake2"])
    assert not any(n.startswith(("6.", "7.")) for n in files["pose-1-retake1"])
    # the calibration used the two poses that passed, nothing else
    latest = json.loads((tmp_path / "data" / "calibration" / "latest.json").read_text())
    used = [Path(p["folder"]).name for p in latest["poses"]]
    assert used == ["pose-0", "pose-1-retake3"]
    # the OLED asked for pose 2 again, three times, saying why
    frames = [Image.open(p) for p in sorted((tmp_path / "oled").glob("frame-*.png"))]
    again = [k for k, frame in enumerate(frames) if title_is(frame, "AGAIN pose 2/2")]
    assert len(again) >= 3 and any(title_is(f, "CALIBRATE pose 2/2") for f in frames)


def test_the_script_language_checks_the_new_actions():
    assert parse_script("hide:led:5, show:led:5, move:board:out, move:board:in") == [
        ("hide", "led:5"), ("show", "led:5"), ("move", "board:out"), ("move", "board:in")]
    for bad in ("hide:led", "hide:5", "move:board:up"):
        try:
            parse_script(bad)
        except ScriptError:
            continue
        raise AssertionError(bad)


def test_an_end_of_run_failure_goes_back_to_the_pose_it_names(tmp_path):
    dirs = [tmp_path / "calib" / name for name in ("pose-0", "pose-1-retake1", "pose-2")]
    run = CalibrationRun("calib", 3, dirs=list(dirs), gain_dir=tmp_path / "gains")
    ctl = SimpleNamespace(calibration=run, data_root=tmp_path, failure=(
        "locating", CalibrationError(f"{dirs[1]}/ambient.jpg: board seen from behind")))
    assert _resume_point(ctl) == "guiding"
    assert run.retake == [1] and run.locate_next and run.gain_dir is not None
    assert "Pose 2" in run.problem[0]
    # an error naming no pose abandons as before (no silent restart at pose 1)
    run = CalibrationRun("calib", 3, dirs=list(dirs))
    ctl = SimpleNamespace(calibration=run, data_root=tmp_path,
                          failure=("locating", CalibrationError("lights: no pose folders")))
    assert _resume_point(ctl) is None
