"""Capture cycle: images, manifest integrity, and LED invariants under injected faults."""

from __future__ import annotations

import json
import time

import pytest
from ledcheck import all_low, max_simultaneous_on, on_intervals

from smartflash.core.session import SessionStore, read_manifest, verify_session
from smartflash.rig.camera_api import CameraBusyError, CameraSettings, CapturedFile
from smartflash.rig.capture import CaptureError, CycleSettings, run_capture_cycle
from smartflash.rig.leds import LedRing

PINS = [27, 17, 22, 23, 4, 14, 15, 18]


class RecordingCamera:
    """A camera double: records which LEDs were on at exposure; faults can be injected."""

    def __init__(self, ring: LedRing, fail_capture_at: int | None = None,
                 fail_download_at: int | None = None, error: BaseException | None = None,
                 hang_s: float = 0.0) -> None:
        self.ring = ring
        self.fail_capture_at = fail_capture_at
        self.fail_download_at = fail_download_at
        self.error = error or CameraBusyError("camera busy")
        self.hang_s = hang_s
        self.lit_at_exposure: list[list[bool]] = []
        self.deleted: list[str] = []
        self.store: dict[str, bytes] = {}

    def open(self) -> None: ...

    def close(self) -> None: ...

    def configure(self, settings: CameraSettings) -> list[str]:
        return []

    def summary(self) -> dict:
        return {"model": "recording double"}

    def capture(self) -> tuple[CapturedFile, ...]:
        index = len(self.lit_at_exposure)
        if index == self.fail_capture_at:
            raise self.error
        self.lit_at_exposure.append(self.ring.states())
        if self.hang_s and index == 2:
            time.sleep(self.hang_s)
        name = f"IMG_{index:04d}.JPG"
        self.store[name] = f"frame {index} lit {self.lit_at_exposure[-1]}".encode()
        return (CapturedFile("/store_00010001", name),)

    def download(self, captured: CapturedFile) -> bytes:
        if len(self.lit_at_exposure) - 1 == self.fail_download_at:
            raise self.error
        return self.store[captured.name]

    def delete(self, captured: CapturedFile) -> None:
        self.deleted.append(captured.name)
        del self.store[captured.name]


@pytest.fixture
def ring(mock_factory):
    ring = LedRing(PINS, pin_factory=mock_factory, max_on_s=0.4)
    ring.arm()
    yield ring
    ring.close()


@pytest.fixture
def store(tmp_path):
    return SessionStore(tmp_path)


FAST = CycleSettings(settle_s=0.001)


def test_complete_cycle_writes_nine_verified_images(ring, store, mock_factory):
    camera = RecordingCamera(ring)
    session = run_capture_cycle(ring, camera, store.create(), FAST)
    manifest = read_manifest(session.path)
    assert manifest["status"] == "complete"
    files = [record["file"] for record in manifest["images"]]
    assert files == ["ambient.jpg"] + [f"{i}.jpg" for i in range(8)]
    assert [record["led"] for record in manifest["images"]] == [None, *range(8)]
    assert verify_session(session.path) == []
    # Each frame saw exactly its own LED on; the ambient frame saw none.
    assert camera.lit_at_exposure[0] == [False] * 8
    for led in range(8):
        assert camera.lit_at_exposure[led + 1] == [i == led for i in range(8)]
    assert len(camera.deleted) == 9 and not camera.store
    assert max_simultaneous_on(mock_factory, PINS) == 1
    for pin in PINS:
        assert len(on_intervals(mock_factory, pin)) == 1
    assert all_low(mock_factory, PINS)


def test_tampered_image_fails_verification(ring, store):
    session = run_capture_cycle(ring, RecordingCamera(ring), store.create(), FAST)
    (session.path / "3.jpg").write_bytes(b"tampered")
    assert verify_session(session.path) == [f"{session.path / '3.jpg'}: sha256 does not match "
                                            "the manifest"]


@pytest.mark.parametrize("where", ["capture", "download"])
def test_camera_error_keeps_partial_session_and_leds_off(ring, store, mock_factory, where):
    kwargs = {"fail_capture_at": 4} if where == "capture" else {"fail_download_at": 4}
    camera = RecordingCamera(ring, **kwargs)
    session = store.create()
    with pytest.raises(CaptureError, match="camera busy") as info:
        run_capture_cycle(ring, camera, session, FAST)
    assert str(session.path) in str(info.value)
    manifest = read_manifest(session.path)
    assert manifest["status"] == "incomplete"
    assert "frame 4 of 9" in manifest["error"]
    assert [r["file"] for r in manifest["images"]] == ["ambient.jpg", "0.jpg", "1.jpg", "2.jpg"]
    assert verify_session(session.path) == []
    assert all_low(mock_factory, PINS)
    assert max_simultaneous_on(mock_factory, PINS) == 1


def test_keyboard_interrupt_propagates_with_leds_off(ring, store, mock_factory):
    camera = RecordingCamera(ring, fail_capture_at=2, error=KeyboardInterrupt())
    session = store.create()
    with pytest.raises(KeyboardInterrupt):
        run_capture_cycle(ring, camera, session, FAST)
    assert all_low(mock_factory, PINS)
    assert read_manifest(session.path)["status"] == "incomplete"


def test_hanging_exposure_is_cut_by_the_watchdog(ring, store, mock_factory):
    camera = RecordingCamera(ring, hang_s=1.0)   # frame 2 = LED 1 hangs for 1 s
    session = store.create()
    with pytest.raises(CaptureError, match="watchdog forced all LEDs off"):
        run_capture_cycle(ring, camera, session, FAST)
    (interval,) = on_intervals(mock_factory, PINS[1])
    assert 0.4 <= interval < 0.5
    assert all_low(mock_factory, PINS)
    assert read_manifest(session.path)["status"] == "incomplete"


def test_sessions_are_never_reused(ring, store):
    first = run_capture_cycle(ring, RecordingCamera(ring), store.create(), FAST)
    second = run_capture_cycle(ring, RecordingCamera(ring), store.create(), FAST)
    assert first.path != second.path
    assert ":" not in second.path.name
    assert json.loads((first.path / "session.json").read_text())["status"] == "complete"
    assert store.sessions() == [first.path, second.path]
