"""The python-gphoto2 adapter against libgphoto2's virtual PTP camera (bundled in the wheel).

libgphoto2 picks its port drivers when gphoto2 is first imported (VCAMERADIR set: the virtual
camera), and the whole suite shares one pytest process, so each camera check runs in a fresh
interpreter: this file run as a script with a scenario name prints one JSON line that the test
then checks. The pure parts (error mapping, value matching) are tested in-process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import types
from pathlib import Path
from typing import Any

import pytest

from smartflash.rig.camera import (
    MSG_NOT_FOUND,
    GPhotoCamera,
    camera_error,
    match_aperture,
    match_capture_target,
    match_image_format,
    match_iso,
    match_shutter_speed,
    parse_seconds,
)
from smartflash.rig.camera_api import (
    CameraBusyError,
    CameraClaimedError,
    CameraDisconnectedError,
    CameraError,
    CameraNotFoundError,
    CameraSettings,
    CameraStorageFullError,
    CameraTimeoutError,
)

# ---------------------------------------------------------------- scenarios (subprocess side)


def _scenario_open_summary() -> dict[str, Any]:
    camera = GPhotoCamera()
    started = time.monotonic()
    camera.open()
    opened_s = time.monotonic() - started
    camera.open()  # idempotent
    summary = camera.summary()
    camera.close()
    camera.close()  # idempotent
    return {"summary": summary, "open_s": opened_s, "is_open": camera.is_open}


def _scenario_capture_download_delete(mode: str) -> dict[str, Any]:
    source = next(Path(os.environ["VCAMERADIR"]).glob("*.jpg")).read_bytes()
    with GPhotoCamera(capture_mode=mode) as camera:  # type: ignore[arg-type]
        first = camera.capture()[0]
        data = camera.download(first)
        camera.delete(first)
        try:
            camera.download(first)
            after_delete = "still there"
        except CameraError as err:
            after_delete = type(err).__name__
        second = camera.capture()[0]
        second_data = camera.download(second)
        camera.delete(second)
    return {"folder": first.folder, "name": first.name, "second": second.name,
            "same_as_source": data == source and second_data == source,
            "after_delete": after_delete}


def _scenario_configure() -> dict[str, Any]:
    with GPhotoCamera() as camera:
        before = camera.summary()["settings"]
        warnings = camera.configure(CameraSettings(
            capture_target="card", image_format="jpeg", shutter_speed="1/10", iso="100",
            aperture="5.6"))
        applied = camera.summary()["settings"]
        deadline = camera.capture_deadline_s()
        bad = camera.configure(CameraSettings(shutter_speed="1/3"))
        after_bad = camera.summary()["settings"]
    return {"before": before, "warnings": warnings, "applied": applied, "deadline": deadline,
            "bad": bad, "after_bad": after_bad}


def _scenario_store_full(mode: str) -> dict[str, Any]:
    with GPhotoCamera(capture_mode=mode) as camera:  # type: ignore[arg-type]
        count = 0
        try:
            while count < 200:
                captured = camera.capture()[0]
                camera.download(captured)
                camera.delete(captured)
                count += 1
            error = None
        except CameraStorageFullError as err:
            error = str(err)
        camera.reconnect()
        again = camera.capture()[0]
        camera.delete(again)
    return {"count": count, "error": error, "after_reconnect": again.name}


def _scenario_reconnect() -> dict[str, Any]:
    with GPhotoCamera() as camera:
        camera.configure(CameraSettings(shutter_speed="1/10"))
        camera.close()
        try:
            camera.capture()
            closed = "captured"
        except CameraError as err:
            closed = str(err)
        camera.open()
        after_plain_open = camera.summary()["settings"]["shutter_speed"]
        warnings = camera.reconnect()
        after_reconnect = camera.summary()["settings"]["shutter_speed"]
        captured = camera.capture()[0]
        size = len(camera.download(captured))
    return {"closed": closed, "after_plain_open": after_plain_open,
            "after_reconnect": after_reconnect, "warnings": warnings, "size": size}


def _scenario_threads() -> dict[str, Any]:
    source = next(Path(os.environ["VCAMERADIR"]).glob("*.jpg")).read_bytes()
    results: list[bool] = []
    errors: list[str] = []
    with GPhotoCamera() as camera:
        def worker() -> None:
            try:
                for _ in range(5):
                    captured = camera.capture()[0]
                    results.append(camera.download(captured) == source)
                    camera.delete(captured)
            except CameraError as err:  # pragma: no cover - reported to the test
                errors.append(str(err))

        threads = [threading.Thread(target=worker) for _ in range(2)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    return {"results": results, "errors": errors}


def _scenario_busy_retry() -> dict[str, Any]:
    import gphoto2 as gp

    camera = GPhotoCamera(busy_retries=3, busy_backoff_s=0.01)
    camera.open()
    calls = {"n": 0}

    def busy_twice() -> str:
        calls["n"] += 1
        if calls["n"] <= 2:
            raise gp.GPhoto2Error(-110)
        return "done"

    def always_busy() -> str:
        calls["n"] += 1
        raise gp.GPhoto2Error(-110)

    result = camera._call("capture", busy_twice)
    calls_ok = calls["n"]
    calls["n"] = 0
    try:
        camera._call("capture", always_busy)
        busy = None
    except CameraBusyError as err:
        busy = str(err)
    camera.close()
    return {"result": result, "calls_ok": calls_ok, "calls_busy": calls["n"], "busy": busy}


class _NeverDelivers:
    """Wraps the gphoto2 camera: the shutter fires but no FILE_ADDED ever arrives."""

    def __init__(self, camera: Any) -> None:
        self._camera = camera

    def __getattr__(self, name: str) -> Any:
        return getattr(self._camera, name)

    def wait_for_event(self, timeout_ms: int) -> tuple[int, Any]:
        import gphoto2 as gp

        time.sleep(timeout_ms / 1000)
        return gp.GP_EVENT_TIMEOUT, None


def _scenario_deadline() -> dict[str, Any]:
    camera = GPhotoCamera(margin_s=0.3)
    camera.open()
    deadline = camera.capture_deadline_s()
    camera._camera = _NeverDelivers(camera._camera)
    started = time.monotonic()
    try:
        camera.capture()
        error = None
    except CameraTimeoutError as err:
        error = str(err)
    return {"deadline": deadline, "elapsed": time.monotonic() - started, "error": error}


class _CanonRawJpeg:
    """Wraps the gphoto2 camera and replays what libgphoto2's ptp2 driver reports for a Canon
    EOS in RAW + Large Fine JPEG (libgphoto2 issues 156 and 929; gphoto2 --wait-event logs):
    property-change noise, FILE_ADDED for the CR2, then for the JPG, then CAPTURE_COMPLETE
    (camera memory) or nothing more (card). A blocking capture returns the CR2 and announces
    the JPG by a FILE_ADDED afterwards."""

    def __init__(self, camera: Any, target: str) -> None:
        import gphoto2 as gp

        self._camera, self._gp, self.target = camera, gp, target
        self.events: list[tuple[int, Any]] = []
        self.shots = 0
        self.files: dict[str, bytes] = {}
        self.deleted: list[str] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._camera, name)

    def _path(self, name: str) -> Any:
        """What libgphoto2's CameraFilePath carries (it cannot be made from Python)."""
        folder = "/" if self.target == "sdram" else "/store_00020001/DCIM/100CANON"
        return types.SimpleNamespace(folder=folder, name=name)

    def _names(self) -> tuple[str, str]:
        n = self.shots
        self.shots += 1
        if self.target == "sdram":
            return f"capt{2 * n:04d}.cr2", f"capt{2 * n + 1:04d}.jpg"
        return f"IMG_{n + 1:04d}.CR2", f"IMG_{n + 1:04d}.JPG"

    def trigger_capture(self) -> None:
        gp = self._gp
        raw, jpg = self._names()
        self.files.update({raw: b"CR2 " + raw.encode(), jpg: b"JPG " + jpg.encode()})
        self.events = [(gp.GP_EVENT_UNKNOWN, "PTP Property d1d9 changed"),
                       (gp.GP_EVENT_UNKNOWN, "Button 4"),
                       (gp.GP_EVENT_FILE_ADDED, self._path(raw)),
                       (gp.GP_EVENT_UNKNOWN, "PTP Property d11b changed"),
                       (gp.GP_EVENT_FILE_ADDED, self._path(jpg))]
        if self.target == "sdram":
            self.events.append((gp.GP_EVENT_CAPTURE_COMPLETE, None))

    def capture(self, kind: int) -> Any:
        self.trigger_capture()
        del self.events[:3]             # the blocking call consumed up to the CR2
        return self._path(next(n for n in self.files if n.lower().endswith("cr2")
                               and n not in self.deleted))

    def wait_for_event(self, timeout_ms: int) -> tuple[int, Any]:
        if self.events:
            return self.events.pop(0)
        time.sleep(timeout_ms / 1000)
        return self._gp.GP_EVENT_TIMEOUT, None

    def file_get(self, folder: str, name: str, kind: int) -> Any:
        data = self.files[name]

        class _File:
            def get_data_and_size(self) -> bytes:
                return data
        return _File()

    def file_delete(self, folder: str, name: str) -> None:
        self.deleted.append(name)
        del self.files[name]


def _scenario_canon_raw_jpeg() -> dict[str, Any]:
    from smartflash.core.session import SessionStore, read_manifest
    from smartflash.rig.capture import CycleSettings, run_capture_cycle

    out: dict[str, Any] = {}
    for label, mode, target, expected in (("trigger_known", "trigger", "sdram", 2),
                                          ("trigger_complete", "trigger", "sdram", None),
                                          ("trigger_card_quiet", "trigger", "card", None),
                                          ("blocking_known", "capture", "sdram", 2)):
        camera = GPhotoCamera(capture_mode=mode, pair_wait_s=0.3)  # type: ignore[arg-type]
        camera.open()
        camera._camera = stream = _CanonRawJpeg(camera._camera, target)
        camera._expected_files = expected
        started = time.monotonic()
        files = camera.capture()
        elapsed = time.monotonic() - started
        data = [camera.download(f).decode() for f in files]
        out[label] = {"files": [[f.folder, f.name] for f in files], "data": data,
                      "elapsed": elapsed}
        camera._camera = stream._camera
        camera.close()
    camera = GPhotoCamera(pair_wait_s=0.3)
    camera.open()
    camera._camera = stream = _CanonRawJpeg(camera._camera, "card")
    camera._expected_files = 2

    class _Ring:  # the cycle needs only these of an LED ring for this check
        def __len__(self) -> int:
            return 2

        def all_off(self) -> None: ...

        def exposure(self, led: int) -> Any:
            import contextlib
            return contextlib.nullcontext()

    import tempfile
    with tempfile.TemporaryDirectory() as root:
        session = run_capture_cycle(_Ring(), camera, SessionStore(root).create(),  # type: ignore[arg-type]
                                    CycleSettings(settle_s=0.0))
        manifest = read_manifest(session.path)
    out["cycle"] = {"files": [[r["file"], r["role"], r["led"], r["frame"]]
                              for r in manifest["images"]],
                    "left_on_camera": sorted(stream.files), "deleted": stream.deleted}
    camera._camera = stream._camera
    camera.close()
    return out


def _scenario_missing() -> dict[str, Any]:
    import gphoto2 as gp

    attached = len(gp.Camera.autodetect())
    try:
        GPhotoCamera().open()
        error = None
    except CameraNotFoundError as err:
        error = str(err)
    return {"attached": attached, "error": error}


def _scenario_bad_port() -> dict[str, Any]:
    try:
        GPhotoCamera(port="serial:/dev/no-such-port").open()
        error = None
    except CameraNotFoundError as err:
        error = str(err)
    return {"error": error}


SCENARIOS = {
    "open_summary": _scenario_open_summary,
    "capture_trigger": lambda: _scenario_capture_download_delete("trigger"),
    "capture_blocking": lambda: _scenario_capture_download_delete("capture"),
    "configure": _scenario_configure,
    "store_full_trigger": lambda: _scenario_store_full("trigger"),
    "store_full_blocking": lambda: _scenario_store_full("capture"),
    "reconnect": _scenario_reconnect,
    "threads": _scenario_threads,
    "busy_retry": _scenario_busy_retry,
    "deadline": _scenario_deadline,
    "missing": _scenario_missing,
    "bad_port": _scenario_bad_port,
    "canon_raw_jpeg": _scenario_canon_raw_jpeg,
}

# ---------------------------------------------------------------- test side


@pytest.fixture(scope="module")
def vcamera_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with one small JPEG: the image the virtual camera serves on each capture."""
    from PIL import Image

    folder = tmp_path_factory.mktemp("vcamera")
    Image.new("RGB", (64, 48), (200, 120, 40)).save(folder / "frame.jpg", quality=90)
    return folder


def run_scenario(name: str, vcamera: Path | None) -> dict[str, Any]:
    """Run one scenario in a fresh interpreter (virtual camera when `vcamera` is a folder)."""
    env = {k: v for k, v in os.environ.items() if k not in ("VCAMERADIR", "IOLIBS", "CAMLIBS")}
    if vcamera is not None:
        env["VCAMERADIR"] = str(vcamera)
    proc = subprocess.run([sys.executable, __file__, name], env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, f"scenario {name} failed:\n{proc.stderr}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_open_is_quick_and_summary_names_the_camera(vcamera_dir: Path) -> None:
    out = run_scenario("open_summary", vcamera_dir)
    summary = out["summary"]
    assert summary["driver_model"] == "Nikon DSC D750"  # what the virtual camera claims
    assert summary["manufacturer"] == "GP" and summary["model"] == "VC"
    assert summary["serial"] and summary["port"].startswith("usb:")
    assert summary["lens"] is None  # the virtual camera has no lens widget
    assert set(summary["settings"]) == {"capture_target", "image_format", "shutter_speed",
                                        "iso", "aperture"}
    assert summary["settings"]["shutter_speed"].endswith("s")
    assert out["open_s"] < 2.0
    assert out["is_open"] is False


@pytest.mark.parametrize("scenario", ["capture_trigger", "capture_blocking"])
def test_capture_download_delete(vcamera_dir: Path, scenario: str) -> None:
    out = run_scenario(scenario, vcamera_dir)
    assert out["folder"].startswith("/store_")
    assert out["name"].upper().endswith(".JPG")
    assert out["same_as_source"] is True
    assert out["after_delete"] == "CameraError"  # the file is gone from the camera
    assert out["second"] != out["name"]


def test_configure_applies_offered_settings_and_warns_for_the_rest(vcamera_dir: Path) -> None:
    out = run_scenario("configure", vcamera_dir)
    applied = out["applied"]
    assert applied["capture_target"] == "Memory card"
    assert applied["shutter_speed"] == "0.1000s"  # "1/10" in the camera's spelling
    assert applied["aperture"] == "f/5.6"
    assert out["before"]["shutter_speed"] != applied["shutter_speed"]
    assert len(out["warnings"]) == 2
    assert any("ISO" in w for w in out["warnings"])
    assert any("image format" in w for w in out["warnings"])
    assert out["deadline"] == pytest.approx(2 * 0.1 + 10.0)
    # a value the camera does not offer: a warning listing its choices, setting unchanged
    assert len(out["bad"]) == 1 and "'1/3'" in out["bad"][0] and "0.0100s" in out["bad"][0]
    assert out["after_bad"]["shutter_speed"] == "0.1000s"


@pytest.mark.parametrize("scenario", ["store_full_trigger", "store_full_blocking"])
def test_store_full_after_about_26_captures(vcamera_dir: Path, scenario: str) -> None:
    out = run_scenario(scenario, vcamera_dir)
    assert out["error"] is not None and "store is full" in out["error"]
    assert 20 <= out["count"] <= 30
    assert out["after_reconnect"]  # a fresh session captures again


def test_reconnect_reapplies_settings(vcamera_dir: Path) -> None:
    out = run_scenario("reconnect", vcamera_dir)
    assert "not open" in out["closed"]
    # the virtual camera forgets the shutter speed on re-open; reconnect() sets it again
    assert out["after_plain_open"] != "0.1000s"
    assert out["after_reconnect"] == "0.1000s"
    assert len(out["warnings"]) == 0
    assert out["size"] > 100


def test_two_threads_share_one_session(vcamera_dir: Path) -> None:
    out = run_scenario("threads", vcamera_dir)
    assert out["errors"] == []
    assert out["results"] == [True] * 10


def test_busy_is_retried_then_reported(vcamera_dir: Path) -> None:
    out = run_scenario("busy_retry", vcamera_dir)
    assert out["result"] == "done" and out["calls_ok"] == 3
    assert out["calls_busy"] == 4  # first try + 3 retries
    assert out["busy"] is not None and "busy" in out["busy"]


def test_capture_deadline_raises_timeout(vcamera_dir: Path) -> None:
    out = run_scenario("deadline", vcamera_dir)
    assert out["deadline"] == pytest.approx(2 * 0.01 + 0.3)
    assert out["error"] is not None and "within 0.3 s" in out["error"]
    assert out["deadline"] - 0.01 <= out["elapsed"] < out["deadline"] + 0.5


def test_canon_raw_jpeg_capture_returns_both_files(vcamera_dir: Path) -> None:
    """A scripted Canon RAW+JPEG event stream: every file of a capture comes back, RAW first,
    however the camera ends the capture; the cycle stores both with their roles."""
    out = run_scenario("canon_raw_jpeg", vcamera_dir)
    sdram = [["/", "capt0000.cr2"], ["/", "capt0001.jpg"]]
    for label in ("trigger_known", "trigger_complete", "blocking_known"):
        assert out[label]["files"] == sdram, label
        assert out[label]["data"] == ["CR2 capt0000.cr2", "JPG capt0001.jpg"]
    card = "/store_00020001/DCIM/100CANON"
    assert out["trigger_card_quiet"]["files"] == [[card, "IMG_0001.CR2"], [card, "IMG_0001.JPG"]]
    # Known format: done at the second file; CAPTURE_COMPLETE: 0.1 s later; card: quiet 0.3 s.
    assert out["trigger_known"]["elapsed"] < 0.1
    assert 0.09 <= out["trigger_complete"]["elapsed"] < 0.3
    assert 0.29 <= out["trigger_card_quiet"]["elapsed"] < 0.6
    assert out["cycle"]["files"] == [
        ["ambient.cr2", "raw", None, 0], ["ambient.jpg", "jpeg", None, 0],
        ["0.cr2", "raw", 0, 0], ["0.jpg", "jpeg", 0, 0],
        ["1.cr2", "raw", 1, 0], ["1.jpg", "jpeg", 1, 0]]
    assert out["cycle"]["left_on_camera"] == [] and len(out["cycle"]["deleted"]) == 6


def test_missing_camera() -> None:
    out = run_scenario("missing", None)  # the real USB drivers, and no camera on this machine
    if out["attached"]:
        pytest.skip("a real camera is attached")
    assert out["error"] is not None and out["error"].startswith(MSG_NOT_FOUND)
    assert "-105" in out["error"]


def test_unknown_port_is_camera_not_found(vcamera_dir: Path) -> None:
    out = run_scenario("bad_port", vcamera_dir)
    assert out["error"] is not None and out["error"].startswith(MSG_NOT_FOUND)
    assert out["error"].endswith("[port serial:/dev/no-such-port]")


# ---------------------------------------------------------------- in-process: pure parts


@pytest.mark.parametrize(("code", "opened", "operation", "kind"), [
    (-105, False, "open", CameraNotFoundError),
    (-52, False, "open", CameraNotFoundError),
    (-52, True, "capture", CameraDisconnectedError),
    (-7, True, "download", CameraDisconnectedError),
    (-53, False, "open", CameraClaimedError),
    (-110, True, "capture", CameraBusyError),
    (-10, True, "capture", CameraTimeoutError),
    (-115, True, "capture", CameraStorageFullError),
    (-3, True, "capture", CameraStorageFullError),
])
def test_error_mapping(code: int, opened: bool, operation: str, kind: type) -> None:
    err = camera_error(code, "text from libgphoto2", operation, opened=opened)
    assert type(err) is kind
    assert f"libgphoto2 {code}" in str(err) and "text from libgphoto2" in str(err)


def test_claimed_message_names_gvfs_and_the_fix() -> None:
    message = str(camera_error(-53, "Could not claim the USB device", "open", opened=False))
    assert "gvfs-gphoto2-volume-monitor" in message
    assert "systemctl --user mask" in message


def test_other_errors_are_plain_camera_errors() -> None:
    err = camera_error(-3, "Out of memory", "download", opened=True)
    assert type(err) is CameraError and "during download" in str(err)


def test_parse_seconds() -> None:
    assert parse_seconds("1/60") == pytest.approx(1 / 60)
    assert parse_seconds("0.0100s") == pytest.approx(0.01)
    assert parse_seconds('30"') == 30.0
    assert parse_seconds("2.5") == 2.5
    assert parse_seconds("bulb") is None
    assert parse_seconds("1/0") is None


def test_value_matching() -> None:
    vusb = ["1.0000s", "0.1000s", "0.0500s", "0.0200s", "0.0100s", "0.0050s"]
    assert match_shutter_speed("1/100", vusb) == "0.0100s"
    assert match_shutter_speed("1/20", vusb) == "0.0500s"
    assert match_shutter_speed("1/30", vusb) is None  # no neighbour is taken
    canon = ["1/50", "1/60", "1/80", "0.3", "30"]
    assert match_shutter_speed("1/60", canon) == "1/60"
    assert match_shutter_speed("0.3s", canon) == "0.3"
    assert match_aperture("8", ["f/5.6", "f/8", "f/11"]) == "f/8"
    assert match_aperture("5.6", ["5", "5.6", "6.3"]) == "5.6"
    assert match_aperture("5", ["5.6", "6.3"]) is None
    assert match_iso("100", ["Auto", "100", "200"]) == "100"
    assert match_iso("auto", ["Auto", "100"]) == "Auto"
    assert match_iso("160", ["ISO 100", "ISO 160"]) == "ISO 160"
    assert match_capture_target("sdram", ["Internal RAM", "Memory card"]) == "Internal RAM"
    assert match_capture_target("card", ["Internal RAM", "Memory card"]) == "Memory card"
    assert match_capture_target("cloud", ["Internal RAM", "Memory card"]) is None


def test_image_format_matching_canon_nikon_sony() -> None:
    canon = ["Large Fine JPEG", "Large Normal JPEG", "Small Normal JPEG", "sRAW", "RAW",
             "RAW + Large Fine JPEG", "sRAW + Large Fine JPEG"]
    assert match_image_format("jpeg", canon) == "Large Fine JPEG"
    assert match_image_format("raw", canon) == "RAW"
    assert match_image_format("raw+jpeg", canon) == "RAW + Large Fine JPEG"
    nikon = ["JPEG Basic", "JPEG Normal", "JPEG Fine", "NEF (Raw)", "NEF+Basic", "NEF+Fine"]
    assert match_image_format("jpeg", nikon) == "JPEG Fine"
    assert match_image_format("raw", nikon) == "NEF (Raw)"
    assert match_image_format("raw+jpeg", nikon) == "NEF+Fine"
    assert match_image_format("raw", ["Standard", "Fine"]) is None
    assert match_image_format("tiff", canon) is None


def test_not_open_and_bad_mode_are_clear_errors() -> None:
    with pytest.raises(CameraError, match="not open"):
        GPhotoCamera().capture()
    with pytest.raises(ValueError, match="capture_mode"):
        GPhotoCamera(capture_mode="burst")  # type: ignore[arg-type]


if __name__ == "__main__":
    print(json.dumps(SCENARIOS[sys.argv[1]]()))
