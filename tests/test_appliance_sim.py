"""`smartflash run --simulate` end to end: the real capture, the real photometric engine, the
real light calibration, the verified export, the OLED frames and GIF."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from smartflash.cli import main
from smartflash.core.atomic import sha256_file
from smartflash.core.config import load_config
from smartflash.core.session import read_manifest, verify_session
from smartflash.pipeline.photometry.export import read_normal_map
from smartflash.sim.camera_model import CameraModel
from smartflash.sim.engine import tone_curve
from smartflash.sim.library import make_scene
from smartflash.sim.render import ground_truth
from smartflash.sim.simrig import SimRig
from smartflash.sim.tone_profiles import DEMO_PROFILE
from smartflash.sim.world import ScriptError, demo_script, parse_script


def run(tmp_path, script: str, size: str = "96x64", poses: int = 2) -> tuple[int, str]:
    return main(["run", "--simulate", "--out", str(tmp_path), "--size", size,
                 "--poses", str(poses), "--script", script, "--timeout", "60"])


def check_export(tmp_path, session) -> None:
    copy = tmp_path / "media" / "SMARTSTICK" / "smartflash" / session.name
    for record in read_manifest(session)["images"]:
        assert sha256_file(copy / record["file"]) == record["sha256"]
    assert sha256_file(copy / "results" / "normal.png") == \
        sha256_file(session / "results" / "normal.png")
    assert not list(copy.rglob("*.part"))
    assert read_manifest(session)["exports"][0]["verified"]
    # the solve worker wrote the viewer; it travelled with the rest and the stick's
    # collection page links it
    for name in ("index.html", "viewer.js", "viewer.css", "data.js", "thumb.jpg"):
        assert sha256_file(copy / "results" / "viewer" / name) == \
            sha256_file(session / "results" / "viewer" / name)
    index = (copy.parent / "index.html").read_text()
    assert f'data-session="{session.name}"' in index
    assert f'href="{session.name}/results/viewer/index.html?from=collection"' in index


def viewer_data(results) -> dict:
    text = (results / "viewer" / "data.js").read_text()
    prefix = "window.SMARTFLASH_VIEWER = "
    assert text.startswith(prefix) and text.endswith(";\n")
    return json.loads(text[len(prefix):-2])


def test_capture_solve_export_with_the_real_engine(tmp_path, capsys):
    code = run(tmp_path, "wait:idle,press:shutter,wait:idle,insert:stick,wait:idle")
    out = capsys.readouterr().out
    assert code == 0
    (session,) = (tmp_path / "data" / "sessions").iterdir()
    assert verify_session(session) == []
    manifest = read_manifest(session)
    assert manifest["cross_polarised"] is False
    assert manifest["config"]["capture"]["cross_polarised"] is False
    results = session / "results"
    # The device writes the compact results by default: PNGs, no float maps.
    assert not list(results.glob("*.npy"))
    assert {"normal.png", "albedo.png", "residual.png", "lights.lp", "result.json"} <= {
        p.name for p in results.iterdir()}
    normal, _ = read_normal_map(results)
    assert normal.shape == (64, 96, 3)
    truth = ground_truth(make_scene("sphere", distance_mm=load_config().rig.working_distance_mm),
                         CameraModel.canon_1200d().scaled(96, 64))
    solved = np.linalg.norm(normal, axis=2) > 0.5
    assert (solved & truth.mask).sum() > 0.95 * truth.mask.sum()
    # A sphere, not noise: with nominal (uncalibrated, gain-blind) lights all within 10 degrees
    # of the view axis the absolute error is large, but the shape is there.
    m = solved & truth.mask
    angle = np.degrees(np.arccos(np.clip(np.sum(normal * truth.normal, axis=2), -1, 1)))[m]
    assert np.median(angle) < 25.0
    quality = json.loads((tmp_path / "quality.json").read_text())
    assert quality["median_deg"] == pytest.approx(float(np.median(angle)), abs=1e-3)
    assert quality["mean_deg"] == pytest.approx(float(np.mean(angle)), abs=1e-3)
    assert quality["pixels"] == int(m.sum()) and quality["calibration"] is None
    assert f"median {quality['median_deg']:.2f} deg" in out
    for axis in (0, 1):
        assert np.corrcoef(normal[m][:, axis], truth.normal[m][:, axis])[0, 1] > 0.9
    preview, _ = read_normal_map(results / "preview")
    assert preview.shape == (16, 24, 3)
    assert len((session / "lights.txt").read_text().splitlines()) == 8
    # the stick's formats, made at solve time (issue 31), travel with the results
    formats = results / "formats"
    assert {"normal_alpha.png", "albedo_linear.png", "depth.exr", "depth.png",
            "mesh.glb", "formats.json"} <= {p.name for p in formats.iterdir()}
    assert len(list((formats / "rti").glob("led-*.jpg"))) == 8
    assert (formats / "rti" / "smartflash.ptm").read_bytes().startswith(b"PTM_1.2\n")
    check_export(tmp_path, session)
    frames = sorted((tmp_path / "oled").glob("frame-*.png"))
    gif = Image.open(tmp_path / "oled.gif")
    assert gif.n_frames == len(frames) >= 8
    assert f"results:        {session / 'results'}" in out
    assert f"viewer:         {session / 'results' / 'viewer' / 'index.html'}" in out
    assert "stick's index:  " in out
    assert f"OLED animation: {tmp_path / 'oled.gif'}" in out


@pytest.mark.slow
def test_the_demo_calibrates_on_the_device_and_captures_raw_jpeg_with_response_and_ae(tmp_path):
    """The demo (issue 19's "done means"): the light calibration on the device finds the LEDs,
    their gains and, from the white card's bracket, the twin's picture-style curve; the fine
    mode meters before its RAW+JPEG capture; the result is within 1 deg; the export carries
    and verifies every RAW."""
    assert run(tmp_path, demo_script(2), size="648x432", poses=2) == 0
    folder = tmp_path / "data" / "calibration"
    latest = json.loads((folder / "latest.json").read_text())
    (named,) = [p for p in folder.glob("calib-*.json")]
    assert json.loads(named.read_text()) == latest
    found = np.array([led["position_mm"] for led in latest["leds"]])
    truth = SimRig.from_config(load_config().rig, count=8, seed=0)
    assert np.linalg.norm(found - truth.positions_mm, axis=1).max() < 3.0
    assert latest["gains_measured"] is True
    gains = np.array([led["gain"] for led in latest["leds"]])
    assert np.abs(gains / (truth.gains / truth.gains.mean()) - 1).max() < 0.02
    assert np.ptp(truth.gains) > 0.05          # the truth has a spread to find
    true_rig = json.loads((tmp_path / "rig-true.json").read_text())
    assert [led["gain"] for led in true_rig["leds"]] == pytest.approx(truth.gains.tolist())
    # With measured positions and gains the near-light result is within a few degrees (with
    # every gain taken as 1 it is above 10 degrees: the narrow cone of a 45 mm ring).
    quality = json.loads((tmp_path / "quality.json").read_text())
    assert quality["method"] == "near" and quality["gains_measured"] is True
    assert quality["coverage"] > 0.95 and quality["mean_deg"] <= 1.0    # 0.39 measured
    # the camera's response, fitted from the card's bracket: the twin's measured Canon curve
    response = latest["response"]
    assert response["frames"] >= 15 and response["stops"] == pytest.approx(8.0, abs=0.5)
    levels = np.linspace(0.0, 1.0, 65537)
    truth = np.interp(np.arange(256), tone_curve(levels, DEMO_PROFILE) * 255, levels)
    codes = np.arange(20, 241)
    fitted = np.array(response["luma"])
    shape = fitted[codes] / fitted[200] / (truth[codes] / truth[200])
    assert np.abs(shape - 1).max() < 0.03                                # 1.0 % measured
    # the fine mode: metered before the capture, 4 RAW+JPEG frames per LED, RAW solved
    (session,) = (tmp_path / "data" / "sessions").iterdir()
    manifest = read_manifest(session)
    exposure = manifest["exposure"]
    assert exposure["source"] == "auto" and 0.5 <= exposure["metering"]["expected_level"] <= 0.75
    assert manifest["capture"]["mode"] == "fine" and manifest["capture"]["frames_per_led"] == 4
    roles = {}
    for record in manifest["images"]:
        roles.setdefault((record["led"], record["frame"]), set()).add(record["role"])
    assert len(roles) == 36 and all(r == {"raw", "jpeg"} for r in roles.values())
    result = json.loads((session / "results" / "result.json").read_text())
    assert all(name.endswith(".dng") for name in result["images"])
    preview = json.loads((session / "results" / "preview" / "result.json").read_text())
    assert all(name.endswith(".jpg") for name in preview["images"])    # through the curve
    check_export(tmp_path, session)                                    # every RAW verified


def test_with_a_calibration_the_session_is_solved_with_near_lights(tmp_path):
    from smartflash.sim.camera_model import CameraModel as Model

    config = load_config()
    rig = SimRig.from_config(config.rig, count=8, seed=0)
    latest = tmp_path / "data" / "calibration" / "latest.json"
    rig.save(latest, Model.canon_1200d().scaled(96, 64))
    assert run(tmp_path, "wait:idle,press:shutter,wait:idle") == 0
    (session,) = (tmp_path / "data" / "sessions").iterdir()
    result = json.loads((session / "results" / "result.json").read_text())
    assert result["method"] == "near" and result["solved_pixels"] > 0
    data = viewer_data(session / "results")
    assert data["leds"]["kind"] == "positions" and data["leds"]["source"] == "latest.json"
    assert np.allclose(data["leds"]["positions_mm"], rig.positions_mm, atol=1e-3)
    assert data["quality"]["distance_mm"] == result["near"]["distance_mm"]
    assert data["maps"]["depth"].startswith("data:image/jpeg;base64,")
    assert len(data["frames"]) == 9 and data["frames"][0]["led"] is None
    lights = np.loadtxt(session / "lights.txt")
    v = rig.positions_mm - np.array([0.0, 0.0, config.rig.working_distance_mm])
    expected = v / np.linalg.norm(v, axis=1, keepdims=True) * np.array([1, -1, -1])
    assert np.allclose(lights, expected, atol=1e-5)


def test_the_result_says_when_the_calibration_has_no_measured_gains(tmp_path):
    import threading

    from smartflash.appliance.solving import SessionSolver
    from smartflash.sim.camera_model import CameraModel as Model

    config = load_config()
    assert run(tmp_path, "wait:idle,press:shutter,wait:idle") == 0
    (session,) = (tmp_path / "data" / "sessions").iterdir()
    rig = SimRig.from_config(config.rig, count=8, seed=0)
    measured, unmeasured = tmp_path / "measured.json", tmp_path / "unmeasured.json"
    rig.save(measured, Model.canon_1200d().scaled(96, 64), gains_measured=True)
    rig.save(unmeasured, Model.canon_1200d().scaled(96, 64), gains_measured=False)
    rows = {}
    for path in (measured, unmeasured):
        solver = SessionSolver("ls", 1, config.rig, lambda path=path: path)
        rows[path] = solver.solve(session, 8, lambda f, m: None, threading.Event(),
                                  lambda s: None).rows
    assert rows[measured][0].startswith("trust: ") and "no LED gains" not in rows[measured]
    assert "uncalibrated" not in rows[measured] + rows[unmeasured]
    assert rows[unmeasured][-1] == "no LED gains"


def test_scripts_are_checked_before_anything_runs(tmp_path):
    with pytest.raises(ScriptError, match="unknown action"):
        parse_script("press:shutter,jump:high")
    with pytest.raises(ScriptError, match="press takes one of"):
        parse_script("press:lens")
    assert parse_script(" press:shutter , wait:idle,") == [("press", "shutter"),
                                                          ("wait", "idle")]
    demo = parse_script(demo_script(3))
    assert demo.count(("tilt", "mirror")) == 3 and ("insert", "stick") in demo
    card = demo.index(("place", "card"))
    assert ("wait", "gain_guide") in demo[card - 2:card] and demo[card + 1] == ("press", "shutter")
    skipping = parse_script(demo_script(3, gains=False))
    assert ("place", "card") not in skipping
    at = skipping.index(("wait", "gain_guide"))
    assert ("hold", "mode") in skipping[at + 1:at + 3]
    assert run(tmp_path, "press:nothing") == 2
    assert not (tmp_path / "oled").exists()


def test_a_script_that_waits_for_the_wrong_state_fails(tmp_path):
    assert run(tmp_path, "wait:idle,unplug:camera,press:shutter,wait:idle") == 1


def test_sigterm_stops_the_simulated_appliance_with_leds_off(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "smartflash", "run", "--simulate", "--out",
                             str(tmp_path), "--size", "64x48"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(list((tmp_path / "oled").glob("*.png"))) < 2:
            time.sleep(0.05)            # the self-test is over once the ready page is shown
        proc.stdin.write(b"s\n")        # a key press: shutter (a pipe is read by lines)
        proc.stdin.flush()
        while time.monotonic() < deadline and not list(
                (tmp_path / "data" / "sessions").glob("*/results/result.json")):
            time.sleep(0.1)
        assert list((tmp_path / "data" / "sessions").glob("*/results/result.json"))
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err.decode()[-2000:]
    frames = sorted((tmp_path / "oled").glob("frame-*.png"))
    last = Image.open(frames[-1]).convert("1")
    from smartflash.appliance import pages

    stopped = pages.text_page("SMART FLASH", ["Stopped.", "LEDs off."]).image
    assert last.tobytes() == stopped.tobytes()
    assert (tmp_path / "oled.gif").is_file()
