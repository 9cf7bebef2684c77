"""RoutedCamera: simulated frames carried by libgphoto2's virtual PTP camera.

As in test_camera_gphoto2.py, everything that opens the virtual camera runs in a fresh
interpreter (this file run as a script with a scenario name, printing one JSON line), since
libgphoto2's port drivers are chosen per process.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from smartflash.rig.camera_api import CameraError, CameraSettings
from smartflash.sim.vcamera import SLOT_NAME, RoutedCamera, prepare_vcamera_dir, slot_bytes_for

PINS = [27, 17, 22, 23, 4, 14, 15, 18]


class StandIn:
    """A frame source with known bytes: frame k is a small image whose size varies with k."""

    def __init__(self, image_format: str = "JPEG", big_at: int | None = None) -> None:
        self.image_format = image_format
        self.big_at = big_at
        self.exposed: list[bytes] = []
        self.settings: list[CameraSettings] = []

    def open(self) -> None: ...

    def close(self) -> None: ...

    def configure(self, settings: CameraSettings) -> list[str]:
        self.settings.append(settings)
        return ["stand-in has no ISO"] if settings.iso else []

    def summary(self) -> dict[str, Any]:
        return {"model": "stand-in"}

    def expose(self) -> bytes:
        from PIL import Image

        k = len(self.exposed)
        side = 400 if k == self.big_at else 16 + 8 * (k % 5)
        rng = np.random.default_rng(k)
        pixels = rng.integers(0, 255, (side, side, 3), dtype="uint8")
        buffer = io.BytesIO()
        Image.fromarray(pixels).save(buffer, self.image_format)
        self.exposed.append(buffer.getvalue())
        return self.exposed[-1]


# ---------------------------------------------------------------- scenarios (subprocess side)


def _routed(source: Any, folder: Path, slot_bytes: int = 64 * 1024) -> RoutedCamera:
    camera = RoutedCamera(source, prepare_vcamera_dir(folder, slot_bytes))
    camera.open()
    return camera


def _scenario_many(folder: Path) -> dict[str, Any]:
    source = StandIn()
    camera = _routed(source, folder)
    same, names = [], []
    for _ in range(60):  # beyond the virtual store's ~26 captures per session
        captured = camera.capture()[0]
        same.append(camera.download(captured) == source.exposed[-1])
        camera.delete(captured)
        names.append(captured.name)
    summary = camera.summary()
    camera.close()
    return {"same": same, "names": names, "sizes": sorted({len(b) for b in source.exposed}),
            "summary": summary}


def _scenario_interleaved(folder: Path) -> dict[str, Any]:
    source = StandIn()
    camera = _routed(source, folder)
    first, second = camera.capture()[0], camera.capture()[0]
    data_first, data_second = camera.download(first), camera.download(second)
    try:
        camera.download(first)
        again = "downloaded twice"
    except CameraError as err:
        again = str(err)
    camera.delete(first)
    camera.delete(second)
    camera.close()
    return {"first": data_first == source.exposed[0], "second": data_second == source.exposed[1],
            "distinct": source.exposed[0] != source.exposed[1], "again": again}


def _scenario_oversize(folder: Path) -> dict[str, Any]:
    source = StandIn(big_at=1)
    camera = _routed(source, folder, slot_bytes=8 * 1024)
    ok = camera.download(camera.capture()[0]) == source.exposed[0]
    try:
        camera.capture()
        error = None
    except CameraError as err:
        error = str(err)
    after = camera.download(camera.capture()[0]) == source.exposed[2]
    camera.close()
    return {"ok": ok, "error": error, "big": len(source.exposed[1]), "after": after}


def _scenario_png_after_import(folder: Path) -> dict[str, Any]:
    import gphoto2  # noqa: F401  imported before the folder is prepared

    source = StandIn("PNG")
    camera = _routed(source, folder)
    warnings = camera.configure(CameraSettings(capture_target="sdram", iso="100"))
    captured = camera.capture()[0]
    same = camera.download(captured) == source.exposed[0]
    target = camera.summary()["virtual_camera"]["settings"]["capture_target"]
    camera.close()
    return {"name": captured.name, "same": same, "warnings": warnings, "target": target,
            "source_iso": source.settings[0].iso}


def _scenario_cycle(folder: Path) -> dict[str, Any]:
    """A real capture cycle: LED ring on mock pins, the twin's camera, the virtual camera."""
    from gpiozero.pins.mock import MockFactory
    from PIL import Image

    from smartflash.core.session import SessionStore, verify_session
    from smartflash.rig.capture import CycleSettings, run_capture_cycle
    from smartflash.rig.leds import LedRing
    from smartflash.sim.camera import build_simulated_camera

    factory = MockFactory()
    ring = LedRing(PINS, pin_factory=factory, max_on_s=2.0)

    def led_levels() -> list[float]:
        return [float(factory.pin(pin).state) for pin in PINS]

    source = build_simulated_camera(None, led_levels, size=(96, 64))
    camera = RoutedCamera(source, prepare_vcamera_dir(folder / "vcam", slot_bytes_for(96, 64)))
    camera.open()
    session = SessionStore(folder / "data").create(info={"camera": camera.summary()})
    ring.arm()
    run_capture_cycle(ring, camera, session, CycleSettings(settle_s=0.01))
    ring.close()
    camera.close()
    means = {}
    for record in session.manifest["images"]:
        image = np.asarray(Image.open(session.path / record["file"]), dtype=float)
        means[record["file"]] = float(image.mean())
    return {"means": means, "problems": verify_session(session.path),
            "complete": session.complete,
            "driver": session.manifest["camera"]["virtual_camera"]["driver_model"]}


def _scenario_raw_cycle(folder: Path) -> dict[str, Any]:
    """A lone raw file per capture (the twin's DNG) through the virtual camera."""
    from gpiozero.pins.mock import MockFactory

    from smartflash.core.session import SessionStore, verify_session
    from smartflash.pipeline.photometry.load import decode_image
    from smartflash.rig.capture import CycleSettings, run_capture_cycle
    from smartflash.rig.leds import LedRing
    from smartflash.sim.camera import build_simulated_camera, mock_led_levels

    factory = MockFactory()
    ring = LedRing(PINS, pin_factory=factory, max_on_s=2.0)
    levels = mock_led_levels(factory, type("Leds", (), {"pins": PINS, "active_high": True}))
    source = build_simulated_camera(None, levels, size=(96, 64), image_format="raw")
    camera = RoutedCamera(source, prepare_vcamera_dir(folder / "vcam", slot_bytes_for(96, 64)))
    camera.open()
    session = SessionStore(folder / "data").create()
    ring.arm()
    run_capture_cycle(ring, camera, session, CycleSettings(settle_s=0.01, leds=(0, 4)))
    ring.close()
    camera.close()
    return {"files": [(r["file"], r["role"]) for r in session.manifest["images"]],
            "means": [float(decode_image(session.path / r["file"]).grey.mean())
                      for r in session.manifest["images"]],
            "problems": verify_session(session.path)}


def _scenario_stand_in(folder: Path) -> dict[str, Any]:
    """Three checks in one interpreter (each a fresh folder and session): start-up is the cost."""
    return {"many": _scenario_many(folder / "many"),
            "interleaved": _scenario_interleaved(folder / "interleaved"),
            "oversize": _scenario_oversize(folder / "oversize")}


SCENARIOS = {
    "stand_in": _scenario_stand_in,
    "png_after_import": _scenario_png_after_import,
    "cycle": _scenario_cycle,
    "raw_cycle": _scenario_raw_cycle,
}

# ---------------------------------------------------------------- test side


def run_scenario(name: str, folder: Path) -> dict[str, Any]:
    env = {k: v for k, v in os.environ.items() if k not in ("VCAMERADIR", "IOLIBS", "CAMLIBS")}
    proc = subprocess.run([sys.executable, __file__, name, str(folder)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, f"scenario {name} failed:\n{proc.stderr}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def stand_in(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return run_scenario("stand_in", tmp_path_factory.mktemp("stand_in"))


def test_frames_survive_the_trip_past_the_store_full(stand_in: dict[str, Any]) -> None:
    out = stand_in["many"]
    assert out["same"] == [True] * 60
    assert len(out["sizes"]) > 10  # frames of many sizes, each trimmed back exactly
    assert all(name.startswith("GPH_") and name.endswith(".JPG") for name in out["names"])
    assert out["summary"]["model"] == "stand-in"
    assert out["summary"]["virtual_camera"]["driver_model"] == "Nikon DSC D750"


def test_two_captures_before_their_downloads(stand_in: dict[str, Any]) -> None:
    out = stand_in["interleaved"]
    assert out["distinct"] and out["first"] and out["second"]
    assert "awaiting download" in out["again"]


def test_a_frame_bigger_than_the_slot_is_a_clear_error(stand_in: dict[str, Any]) -> None:
    out = stand_in["oversize"]
    assert out["ok"] and out["after"]
    assert out["error"] is not None
    assert f"{out['big']} bytes" in out["error"] and "8192-byte slot" in out["error"]
    assert f"slot_bytes={out['big']}" in out["error"]


def test_png_frames_and_gphoto2_imported_first(tmp_path: Path) -> None:
    out = run_scenario("png_after_import", tmp_path)
    assert out["name"].endswith(".PNG") and out["same"]
    assert out["warnings"] == ["stand-in has no ISO"]  # exposure settings go to the source
    assert out["source_iso"] == "100"
    assert out["target"] == "Internal RAM"  # the capture target went to the virtual camera


def test_capture_cycle_through_the_virtual_camera(tmp_path: Path) -> None:
    out = run_scenario("cycle", tmp_path)
    assert out["complete"] and out["problems"] == []
    assert out["driver"] == "Nikon DSC D750"
    means = out["means"]
    assert sorted(means) == ["0.jpg", "1.jpg", "2.jpg", "3.jpg", "4.jpg", "5.jpg", "6.jpg",
                             "7.jpg", "ambient.jpg"]
    ambient = means.pop("ambient.jpg")
    assert min(means.values()) > ambient + 20  # each LED lit its frame; ambient stayed dark


def test_a_lone_raw_file_per_capture_through_the_virtual_camera(tmp_path: Path) -> None:
    out = run_scenario("raw_cycle", tmp_path)
    assert out["problems"] == []
    assert out["files"] == [["ambient.dng", "raw"], ["0.dng", "raw"], ["4.dng", "raw"]]
    ambient, *lit = out["means"]
    assert min(lit) > 5 * ambient      # LibRaw read each carried DNG; each LED lit its frame


def test_prepare_vcamera_dir_writes_a_fixed_size_jpeg_slot(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VCAMERADIR", "unset")  # restored after the test
    monkeypatch.setenv("IOLIBS", os.environ.get("IOLIBS", "unset"))
    folder = prepare_vcamera_dir(tmp_path / "v", slot_bytes=5000)
    slot = folder / SLOT_NAME
    assert slot.stat().st_size == 5000
    assert slot.read_bytes()[:3] == b"\xff\xd8\xff"
    assert os.environ["VCAMERADIR"] == str(folder)


def test_prepare_vcamera_dir_refuses_other_jpegs_and_tiny_slots(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VCAMERADIR", "unset")
    (tmp_path / "holiday.JPG").write_bytes(b"\xff\xd8\xff")
    with pytest.raises(ValueError, match="holiday.JPG"):
        prepare_vcamera_dir(tmp_path)
    with pytest.raises(ValueError, match="slot_bytes 10 "):
        prepare_vcamera_dir(tmp_path / "other", slot_bytes=10)
    assert os.environ["VCAMERADIR"] == "unset"


def test_a_temporary_folder_is_removed_at_exit() -> None:
    code = "from smartflash.sim.vcamera import prepare_vcamera_dir; print(prepare_vcamera_dir())"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, check=True)
    folder = Path(proc.stdout.strip())
    assert folder.name.startswith("smartflash-vcamera-")
    assert not folder.exists()


def test_slot_bytes_for() -> None:
    assert slot_bytes_for(100, 50) == 100 * 50 * 3 * 2 + 64 * 1024
    assert slot_bytes_for(100, 50, channels=1, bytes_per_sample=1) == 5000 + 64 * 1024
    with pytest.raises(ValueError):
        slot_bytes_for(0, 50)


def test_unopened_camera_and_unknown_files_are_errors(tmp_path: Path) -> None:
    from smartflash.rig.camera_api import CapturedFile

    camera = RoutedCamera(StandIn(), tmp_path)
    with pytest.raises(CameraError, match="prepare_vcamera_dir"):
        camera.open()
    with pytest.raises(CameraError, match="not open"):
        camera.capture()
    with pytest.raises(CameraError, match="awaiting download"):
        camera.download(CapturedFile("/", "nothing.JPG"))
    with pytest.raises(CameraError, match="no image"):
        camera.delete(CapturedFile("/", "nothing.JPG"))


if __name__ == "__main__":
    print(json.dumps(SCENARIOS[sys.argv[1]](Path(sys.argv[2]))))
