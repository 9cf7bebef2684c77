"""Simulated frames served through libgphoto2's virtual PTP camera, so the real adapter runs.

`RoutedCamera` asks the twin's camera for each exposure (`expose()`: the frame lit by the LEDs
on during it, encoded), writes the bytes into the virtual camera's folder and then captures and
downloads them with `GPhotoCamera`: trigger, FILE_ADDED, file_get and file_delete all go
through python-gphoto2 and libgphoto2's ptp2 driver, as on the Pi.

Facts about the virtual camera (libgphoto2 2.5.34 "vusb", bundled in the python-gphoto2 wheel)
this module is built on, checked on that wheel:
- it serves the first JPEG of `VCAMERADIR` on every capture and reads that file at download
  time, for as many bytes as the file had when the camera was opened: the file keeps one fixed
  size (the "slot") and each frame is written over it, padded with zeros after its end marker;
- its store reports full after about 26 captures per session, deleted or not, so the session
  is re-opened before that (about 0.3 s), after a delete or else before a capture, when no
  capture awaits its download;
- libgphoto2 picks the virtual port driver through `IOLIBS`, which gphoto2 sets on import from
  `VCAMERADIR`; `prepare_vcamera_dir` also switches an already imported gphoto2 over.
"""

from __future__ import annotations

import atexit
import importlib.util
import io
import os
import shutil
import struct
import sys
import tempfile
import threading
from dataclasses import replace
from pathlib import Path, PurePosixPath
from typing import Any, Protocol

from smartflash.rig.camera import GPhotoCamera
from smartflash.rig.camera_api import CameraError, CameraSettings, CapturedFile

SLOT_NAME = "frame.jpg"
CAPTURES_PER_SESSION = 24     # the virtual store fills after about 26
_HEADER_BYTES = 64 * 1024     # room for encoder headers and metadata in `slot_bytes_for`
_SIGNATURES = ((b"\xff\xd8\xff", ".JPG"), (b"\x89PNG\r\n\x1a\n", ".PNG"),
               (b"II*\x00", ".TIF"), (b"MM\x00*", ".TIF"))


class FrameSource(Protocol):
    """The twin's camera as RoutedCamera needs it (smartflash.sim.camera.SimulatedCamera)."""

    def open(self) -> None: ...

    def close(self) -> None: ...

    def configure(self, settings: CameraSettings) -> list[str]: ...

    def summary(self) -> dict[str, Any]: ...

    def expose(self) -> bytes:
        """Expose one frame now (lit by the LEDs on during it); its encoded file bytes."""
        ...


def slot_bytes_for(width: int, height: int, channels: int = 3, bytes_per_sample: int = 2) -> int:
    """A slot that holds any encoding of a width x height frame: its uncompressed size plus
    room for headers (JPEG and PNG never grow past that by more than a few hundred bytes)."""
    if min(width, height, channels, bytes_per_sample) < 1:
        raise ValueError(f"need positive sizes, got {width}x{height}x{channels}x"
                         f"{bytes_per_sample}")
    return width * height * channels * bytes_per_sample + _HEADER_BYTES


def _placeholder_jpeg() -> bytes:
    from PIL import Image

    buffer = io.BytesIO()
    Image.new("L", (8, 8)).save(buffer, "JPEG")
    return buffer.getvalue()


def _vusb_dir() -> Path:
    spec = importlib.util.find_spec("gphoto2")
    if spec is None or not spec.submodule_search_locations:
        raise CameraError("python-gphoto2 is not installed: pip install gphoto2")
    vusb = Path(next(iter(spec.submodule_search_locations))) / "libgphoto2" / "vusb"
    if not vusb.is_dir():
        raise CameraError(f"this python-gphoto2 has no virtual camera ({vusb} missing): "
                          "install the PyPI wheel, which bundles it")
    return vusb


def prepare_vcamera_dir(folder: str | os.PathLike[str] | None = None,
                        slot_bytes: int = slot_bytes_for(648, 432)) -> Path:
    """Make `folder` (when None, a temporary folder removed at exit) the virtual camera's,
    holding a placeholder of `slot_bytes`, and point libgphoto2 at it (`VCAMERADIR`, `IOLIBS`).

    Call before the camera is opened: the virtual camera reads the slot's size then.
    """
    vusb = _vusb_dir()
    placeholder = _placeholder_jpeg()
    if slot_bytes < len(placeholder):
        raise ValueError(f"slot_bytes {slot_bytes} is smaller than a JPEG can be "
                         f"({len(placeholder)} bytes)")
    if folder is None:
        target = Path(tempfile.mkdtemp(prefix="smartflash-vcamera-"))
        atexit.register(shutil.rmtree, target, ignore_errors=True)
    else:
        target = Path(folder)
        target.mkdir(parents=True, exist_ok=True)
    others = sorted(p.name for p in target.iterdir()
                    if p.suffix.lower() in (".jpg", ".jpeg") and p.name != SLOT_NAME)
    if others:
        raise ValueError(f"{target} holds other JPEGs ({', '.join(others)}); the virtual "
                         "camera would serve the first one: use an empty folder")
    (target / SLOT_NAME).write_bytes(placeholder + bytes(slot_bytes - len(placeholder)))
    os.environ["VCAMERADIR"] = str(target)
    if "gphoto2" in sys.modules:  # imported already: switch its port drivers over
        os.environ["IOLIBS"] = str(vusb)
    return target


def _is_dng(data: bytes) -> bool:
    """A TIFF whose first IFD carries DNGVersion (tag 50706): a DNG (TIFF 6.0 section 2)."""
    order = {b"II": "<", b"MM": ">"}.get(data[:2])
    if order is None or len(data) < 8:
        return False
    (offset,) = struct.unpack(order + "I", data[4:8])
    if offset + 2 > len(data):
        return False
    (count,) = struct.unpack(order + "H", data[offset:offset + 2])
    tags = data[offset + 2:offset + 2 + 12 * count]
    return any(struct.unpack(order + "H", tags[i:i + 2])[0] == 50706
               for i in range(0, len(tags) - 1, 12))


def _public_name(vcamera_name: str, data: bytes) -> str:
    """The virtual camera names every file .JPG; name it after what it holds."""
    suffix = ".DNG" if _is_dng(data) else next(
        (ext for magic, ext in _SIGNATURES if data.startswith(magic)), None)
    path = PurePosixPath(vcamera_name)
    return path.name if suffix is None else path.stem + suffix


class RoutedCamera:
    """The `Camera` protocol: frames from `source`, carried by the virtual PTP camera.

    `vcamera_dir` is the folder made by `prepare_vcamera_dir`; `gphoto` the adapter to carry
    them (a default `GPhotoCamera` when None). Exposure settings go to the source, which models
    them; the virtual camera gets the capture target.
    """

    def __init__(self, source: FrameSource, vcamera_dir: str | os.PathLike[str], *,
                 gphoto: GPhotoCamera | None = None,
                 captures_per_session: int = CAPTURES_PER_SESSION) -> None:
        self.source = source
        self.slot = Path(vcamera_dir) / SLOT_NAME
        self.gphoto = gphoto or GPhotoCamera()
        self.captures_per_session = captures_per_session
        self._lock = threading.RLock()
        self._slot_bytes = 0
        self._in_slot: CapturedFile | None = None
        self._pending: dict[CapturedFile, tuple[CapturedFile, bytes]] = {}
        self._downloaded: dict[CapturedFile, CapturedFile] = {}
        self._session_captures = 0

    def open(self) -> None:
        with self._lock:
            if not self.slot.is_file():
                raise CameraError(f"virtual camera slot {self.slot} missing: call "
                                  "prepare_vcamera_dir() before opening")
            self._slot_bytes = self.slot.stat().st_size
            self.source.open()
            self.gphoto.open()
            self._forget_session()

    def close(self) -> None:
        with self._lock:
            self.gphoto.close()
            self.source.close()

    def reconnect(self) -> list[str]:
        """Re-open the virtual camera's session (files of the old one are gone)."""
        with self._lock:
            warnings = self.gphoto.reconnect()
            self._forget_session()
            return warnings

    def configure(self, settings: CameraSettings) -> list[str]:
        with self._lock:
            pair: list[str] = []
            if settings.image_format == "raw+jpeg":
                # libgphoto2's virtual camera announces one file per capture.
                pair = ["virtual camera: image format 'raw+jpeg' not offered (one file per "
                        "capture); keeping 'jpeg'"]
                settings = replace(settings, image_format="jpeg")
            warnings = pair + self.source.configure(settings)
            transport = self.gphoto.configure(
                CameraSettings(capture_target=settings.capture_target))
            return warnings + [f"virtual camera: {w}" for w in transport]

    def supports_burst(self) -> bool:
        """What the virtual camera's config offers (no `eosremoterelease`: False)."""
        with self._lock:
            return self.gphoto.supports_burst()

    def capture(self) -> tuple[CapturedFile, ...]:
        """Expose (the source) and capture the frame through the virtual camera: one file
        per capture, all the virtual camera can announce (RAW+JPEG pairs come from the
        world camera)."""
        with self._lock:
            if not self.gphoto.is_open:
                raise CameraError("camera is not open: call open() first")
            self._renew_if_due()
            data = self.source.expose()
            self._load(data)
            (carried,) = self.gphoto.capture()
            self._session_captures += 1
            captured = CapturedFile(carried.folder, _public_name(carried.name, data))
            self._pending[captured] = (carried, data)
            self._in_slot = captured
            return (captured,)

    def download(self, captured: CapturedFile) -> bytes:
        """The frame's bytes as python-gphoto2 downloads them (without the slot's padding)."""
        with self._lock:
            if captured not in self._pending:
                raise CameraError(f"no image {captured.folder}/{captured.name} awaiting "
                                  "download on the virtual camera")
            carried, data = self._pending[captured]
            if self._in_slot != captured:  # a later capture overwrote the slot
                self._load(data)
                self._in_slot = captured
            served = self.gphoto.download(carried)[:len(data)]
            if served != data:
                raise CameraError(f"the virtual camera served other bytes than {self.slot} "
                                  "held: was the slot changed after the camera was opened?")
            del self._pending[captured]
            self._downloaded[captured] = carried
            return served

    def delete(self, captured: CapturedFile) -> None:
        with self._lock:
            carried = self._downloaded.pop(captured, None)
            if carried is None and captured in self._pending:
                carried = self._pending.pop(captured)[0]
            if carried is None:
                raise CameraError(f"no image {captured.folder}/{captured.name} on the virtual "
                                  "camera")
            self.gphoto.delete(carried)
            self._renew_if_due()  # here, after the LED is off, rather than in the next capture

    def shutter_speeds(self) -> list[str] | None:
        """The source's (it models the exposure; the virtual camera only carries files)."""
        speeds = getattr(self.source, "shutter_speeds", None)
        return speeds() if speeds is not None else None

    def summary(self) -> dict[str, Any]:
        with self._lock:
            return {**self.source.summary(), "virtual_camera": self.gphoto.summary()}

    def _load(self, data: bytes) -> None:
        """Write `data` over the slot, zero-padded so the slot keeps its size."""
        if len(data) > self._slot_bytes:
            raise CameraError(
                f"a simulated frame of {len(data)} bytes does not fit the virtual camera's "
                f"{self._slot_bytes}-byte slot {self.slot}: prepare it with "
                f"prepare_vcamera_dir(slot_bytes={len(data)}) or more")
        with open(self.slot, "r+b") as handle:
            handle.write(data)
            handle.write(bytes(self._slot_bytes - len(data)))

    def _renew_if_due(self) -> None:
        """Re-open the virtual camera before its store fills, when no capture awaits download
        (closing the virtual camera takes about 0.3 s)."""
        if self._session_captures >= self.captures_per_session and not self._pending:
            self.reconnect()

    def _forget_session(self) -> None:
        self._pending.clear()
        self._downloaded.clear()
        self._in_slot = None
        self._session_captures = 0
