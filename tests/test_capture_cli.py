"""`smartflash capture --simulate`: the real cycle on mock pins and the simulated camera."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from smartflash.cli import main
from smartflash.core.session import verify_session


def test_simulated_capture_writes_a_verified_session(tmp_path, capsys):
    assert main(["capture", "--simulate", "--out", str(tmp_path), "--size", "160x106"]) == 0
    session = Path(capsys.readouterr().out.strip())
    assert session.parent == tmp_path / "sessions"
    manifest = json.loads((session / "session.json").read_text())
    assert manifest["status"] == "complete"
    assert sorted(p.name for p in session.glob("*.jpg")) == sorted(
        ["ambient.jpg"] + [f"{i}.jpg" for i in range(8)])
    assert verify_session(session) == []
    assert manifest["config"]["leds"]["pins"] == [27, 17, 22, 23, 4, 14, 15, 18]
    assert manifest["camera"]["model"].startswith("Smart Flash simulated camera")
    frames = {p.stem: cv2.imread(str(p), cv2.IMREAD_GRAYSCALE).astype(float)
              for p in session.glob("*.jpg")}
    ambient = frames.pop("ambient").mean()
    means = [frames[str(i)].mean() for i in range(8)]
    assert min(means) > 2 * ambient          # every LED frame really was lit
    # Opposite LEDs light opposite sides of the sphere: LED 0 (top) vs LED 4 (bottom).
    top, bottom = frames["0"], frames["4"]
    h = top.shape[0]
    assert top[: h // 2].sum() > top[h // 2:].sum()
    assert bottom[h // 2:].sum() > bottom[: h // 2].sum()
    assert not np.array_equal(top, bottom)


def test_bad_config_is_one_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[leds]\npins = [27, 2]\n")
    assert main(["capture", "--simulate", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert f"{bad}: leds.pins[1] = 2 clashes with I2C" in capsys.readouterr().err
    assert not (tmp_path / "sessions").exists()


def test_simulated_capture_through_libgphoto2_virtual_camera(tmp_path):
    """The same cycle with every frame carried by python-gphoto2 (fresh interpreter, since
    VCAMERADIR must be set before gphoto2 is first imported)."""
    import subprocess
    import sys

    result = subprocess.run(
        [sys.executable, "-m", "smartflash", "capture", "--simulate", "--via-gphoto2",
         "--out", str(tmp_path), "--size", "160x106"],
        capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    session = Path(result.stdout.strip())
    manifest = json.loads((session / "session.json").read_text())
    assert manifest["status"] == "complete"
    assert "virtual_camera" in manifest["camera"]
    assert len(manifest["images"]) == 9
    assert verify_session(session) == []
