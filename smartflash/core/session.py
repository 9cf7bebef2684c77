"""The session store: one folder per capture, a `session.json` manifest, atomic writes.

Layout of a session folder (DESIGN.md; the solve command and the stick export read it;
the manifest's fields are in docs/session-format.md):

    <data_root>/sessions/<YYYYMMDD-HHMMSS>[-NN]/
        ambient.jpg            all LEDs off (ambient.cr2 beside it for RAW+JPEG)
        0.jpg ... 7.jpg        one frame per LED, named by ring index (0.cr2 ... beside them);
                               with several frames per LED 0-0.jpg, 0-1.jpg, ...
        session.json           manifest: config, capture mode, exposure, per file its LED,
                               frame, role (raw/jpeg/image), timings and sha256, status

Format 2 (this version) lists every file in `images` with its `role` and `frame` (the
repetition of its LED, from 0): the files of one exposure share LED and frame. Format 1 had
one file per LED and neither field; `frames_of` reads both.

Folder and file names are FAT32/exFAT-safe ASCII (no `:`). A session folder is created with an
exclusive `mkdir` and an image is never written over an existing file, so nothing captured is
ever lost or overwritten; the manifest is rewritten atomically after every exposure (all its
files), so a crash leaves an `incomplete` session whose checksums still verify.
"""

from __future__ import annotations

import errno
import os
import re
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path, PurePosixPath
from typing import Any

from smartflash import __version__
from smartflash.core.atomic import atomic_write_json, sha256_bytes, sha256_file
from smartflash.core.documents import Arr, Num, Obj, Opt, Str, load_json, validate
from smartflash.core.errors import CoreError
from smartflash.core.imagefiles import ROLES, file_role

MANIFEST = "session.json"
FORMAT_VERSION = 2
STATUS_COMPLETE = "complete"
STATUS_INCOMPLETE = "incomplete"
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class SessionError(CoreError, RuntimeError):
    """A session folder or manifest is missing, malformed or does not verify."""

    prefix = "Storage: "


def is_fat_safe(name: str) -> bool:
    """True for a plain ASCII name that FAT32 and exFAT accept unchanged."""
    return bool(_SAFE_NAME.match(name)) and len(name) <= 255


@dataclass
class Session:
    """An open session folder and its manifest (kept in memory, saved after each change)."""

    path: Path
    manifest: dict[str, Any]

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def complete(self) -> bool:
        return self.manifest.get("status") == STATUS_COMPLETE

    def save(self, sync_folder: bool = True) -> None:
        """Write the manifest atomically (temp file, fsync, rename, folder fsync)."""
        self.manifest["updated"] = _now_iso()
        atomic_write_json(self.path / MANIFEST, self.manifest, sync_folder=sync_folder)

    def add_image(self, file_name: str, data: bytes, led: int | None,
                  timings: dict[str, float] | None = None, *, frame: int = 0,
                  role: str | None = None, save: bool = True) -> dict[str, Any]:
        """Store one image file (never over an existing file) and record it in the manifest:
        file `frame` of LED `led` (None: ambient) in `role` (default: from the extension).
        `save=False` leaves the manifest's write to the caller (one write for the files of
        one exposure: a crash between them leaves a stored file unlisted, never a listed one
        missing)."""
        if not is_fat_safe(file_name) or file_name == MANIFEST:
            raise SessionError(f"{self.path}: refusing unsafe image name {file_name!r}")
        role = role or file_role(file_name)
        if role not in ROLES:
            raise SessionError(f"{self.path}: {file_name!r} is not an image file "
                               f"(role {role!r}; expected one of {', '.join(ROLES)})")
        _publish_new(self.path / file_name, data)
        record = {"file": file_name, "led": led, "frame": int(frame), "role": role,
                  "bytes": len(data), "sha256": sha256_bytes(data),
                  "timings": dict(timings or {})}
        self.manifest["images"].append(record)
        # Image and manifest contents are fsynced; the folder entries are made durable by the
        # status change that ends every cycle (mark_complete / mark_incomplete): one folder
        # fsync per cycle instead of one per frame.
        if save:
            self.save(sync_folder=False)
        return record

    def mark_complete(self) -> None:
        self.manifest["status"] = STATUS_COMPLETE
        self.manifest["error"] = None
        self.save()

    def mark_incomplete(self, error: str) -> None:
        self.manifest["status"] = STATUS_INCOMPLETE
        self.manifest["error"] = error
        self.save()


def _publish_new(target: Path, data: bytes) -> None:
    """Write `data` as `target`, which must not exist: into a hidden temporary file first,
    fsynced, then linked to its name (link(2) fails on an existing name: nothing is ever
    overwritten). A process killed mid-write leaves only `.name.tmp`, never a partial file
    under the image's name that would look complete."""
    if os.path.lexists(target):
        raise FileExistsError(errno.EEXIST, "image already exists", str(target))
    temp = target.with_name(f".{target.name}.tmp")
    fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o644)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        try:
            os.link(temp, target)
        except OSError as err:
            if err.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP):
                raise
            # no hard links here (FAT, some network file systems): rename, checked first
            if os.path.lexists(target):
                raise FileExistsError(errno.EEXIST, "image already exists",
                                      str(target)) from None
            os.rename(temp, target)
    finally:
        Path(temp).unlink(missing_ok=True)


def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def _folder_stem(when: float) -> str:
    return time.strftime("%Y%m%d-%H%M%S", time.localtime(when))


class SessionStore:
    """All sessions under one root folder."""

    def __init__(self, root: str | os.PathLike[str], kind: str = "sessions") -> None:
        self.root = Path(root).expanduser()
        self.folder = self.root / kind

    def create(self, kind: str = "capture", info: dict[str, Any] | None = None) -> Session:
        """Make a new, never-used session folder named by local time (`-NN` on a clash)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        stem = _folder_stem(time.time())
        for attempt in range(100):
            name = stem if attempt == 0 else f"{stem}-{attempt:02d}"
            path = self.folder / name
            try:
                path.mkdir()
            except FileExistsError:
                continue
            manifest: dict[str, Any] = {
                "format_version": FORMAT_VERSION, "software": f"smartflash {__version__}",
                "session": name, "kind": kind, "created": _now_iso(),
                "status": STATUS_INCOMPLETE, "error": None, "images": [], "exports": []}
            manifest.update(info or {})
            session = Session(path, manifest)
            session.save()
            return session
        raise SessionError(f"{self.folder}: 100 sessions in the same second; clock broken?")

    def sessions(self) -> list[Path]:
        """Session folders (those holding a manifest), oldest first."""
        if not self.folder.is_dir():
            return []
        return sorted(p for p in self.folder.iterdir()
                      if p.is_dir() and not p.is_symlink() and (p / MANIFEST).is_file())


# What a reader of session.json relies on (docs/session-format.md); `led` and `frame` are
# checked by frames_of. A file name is a relative name without NUL; a sha256, where recorded,
# is 64 hex digits (null or a number would leave the file unverified).
SHA256 = Str(max_len=64, pattern=r"[0-9a-f]{64}")
_NAME = Str(max_len=1024)  # an empty or outside name: refused by the reader, saying so
_RECORD = Obj({"file": _NAME, "role": Opt(Str(choices=ROLES)), "sha256": SHA256,
               "bytes": Num(0, integer=True), "timings": Obj(values=Opt(Num()))},
              required=("file",))
MANIFEST_SCHEMA = Obj({
    "format_version": Num(1, 1000, integer=True), "images": Arr(_RECORD, max_len=100_000),
    "status": Opt(Str()), "error": Opt(Str(max_len=100_000)), "session": Opt(Str()),
    "lights_file": _NAME, "mask_file": _NAME,
    "capture": Obj({"mode": Opt(Str()), "leds": Arr(Num(0, 4095, integer=True)),
                    "frames_per_led": Num(1, 10_000, integer=True),
                    "ambient_frames": Num(0, 10_000, integer=True)}),
    "exposure": Obj({"seconds": Opt(Num(0, 3600))}),
}, required=("images",))


def read_manifest(session_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a session's manifest (bounded: core/documents.py), checked against
    MANIFEST_SCHEMA, with an error naming the file and the key on failure."""
    path = Path(session_dir) / MANIFEST
    if not os.path.lexists(path):
        raise SessionError(f"{path}: no session manifest")
    return check_manifest(load_json(path, SessionError, what="manifest",
                                    unreadable="unreadable manifest"), path, SessionError)


def check_manifest(data: Any, path: Path, error: type[Exception]) -> dict[str, Any]:
    """`data` when it is a manifest a reader can trust (MANIFEST_SCHEMA, and the sha256 of
    every image or of none: a record without one among recorded ones would go unverified)."""
    if not isinstance(data, dict) or not isinstance(data.get("images"), list):
        raise error(f"{path}: manifest lacks an 'images' list")
    validate(data, MANIFEST_SCHEMA, path, error)
    hashed = ["sha256" in r for r in data["images"]]
    if any(hashed) and not all(hashed):
        i = hashed.index(False)
        raise error(f"{path}: images[{i}].sha256 is missing (the other images have one)")
    return data


def record_name(name: str) -> str:
    """A manifest's file name as the folder entry it names (`./4.jpg` and `4.jpg` are one
    file), so a record's checksum is found whatever spelling it used."""
    return PurePosixPath(name.replace("\\", "/")).as_posix()


@dataclass(frozen=True)
class Frame:
    """One exposure: LED `led` (None: ambient), repetition `index`, its files by role."""

    led: int | None
    index: int
    files: dict[str, str]

    def file(self, preference: tuple[str, ...]) -> str | None:
        """The file of the first role in `preference` that this frame has."""
        return next((self.files[r] for r in preference if r in self.files), None)


def frames_of(manifest: dict[str, Any]) -> list[Frame]:
    """The manifest's frames in capture order (format 1 and 2). A record lacking `role` takes
    it from its extension, one lacking `frame` is frame 0. Raises SessionError for a record
    that is not a {file, led} object, or two files of one role in one frame."""
    frames: dict[tuple[int | None, int], Frame] = {}
    for i, record in enumerate(manifest.get("images", [])):
        if not isinstance(record, dict) or not isinstance(record.get("file"), str):
            raise SessionError(f"images[{i}] needs a 'file' name")
        led, index = record.get("led"), record.get("frame", 0)
        if not (led is None or (isinstance(led, int) and not isinstance(led, bool) and led >= 0)):
            raise SessionError(f"images[{i}].led must be an LED index or null")
        if not isinstance(index, int) or isinstance(index, bool) or index < 0:
            raise SessionError(f"images[{i}].frame must be a whole number >= 0")
        role = record.get("role") or file_role(record["file"])
        if role not in ROLES:
            raise SessionError(f"images[{i}]: {record['file']!r} has no image role "
                               f"(role {role!r})")
        frame = frames.setdefault((led, index), Frame(led, index, {}))
        if role in frame.files:
            what = "ambient" if led is None else f"LED {led}"
            raise SessionError(f"images[{i}]: {what} frame {index} has two {role} files "
                               f"({frame.files[role]}, {record['file']})")
        frame.files[role] = record["file"]
    return list(frames.values())


def open_session(session_dir: str | os.PathLike[str]) -> Session:
    """Re-open an existing session (to record results or exports in its manifest)."""
    return Session(Path(session_dir), read_manifest(session_dir))


def verify_session(session_dir: str | os.PathLike[str]) -> list[str]:
    """Problems found checking every image against the manifest; empty means intact."""
    folder = Path(session_dir)
    manifest = read_manifest(folder)
    problems = []
    for record in manifest["images"]:
        path = folder / record["file"]
        if not path.is_file():
            problems.append(f"{path}: missing")
        elif "sha256" not in record:
            problems.append(f"{path}: no sha256 recorded")
        elif sha256_file(path) != record["sha256"]:
            problems.append(f"{path}: sha256 does not match the manifest")
    return problems
