"""USB-stick detection from mountinfo and the verified export of sessions onto the stick.

Detection reads the kernel's mount table (`/proc/self/mountinfo`, proc(5)) and takes the first
mount of a removable-media file system below one of the mount roots (where udisks, the
systemd-mount udev rule or a user mounts sticks). The path of the table and the roots are
parameters, so the simulation hands in its own table and folder and runs this same code.

Export copies each complete session not yet exported to `<stick>/smartflash/<session>/`.
Every file is written as `<name>.part`, fsynced, read back past the page cache and checked
against the manifest's sha256 (or the hash of the bytes read from the source for files the
manifest does not list), and only then renamed to its name: a stick pulled mid-copy leaves
nothing that looks complete, and the next insert skips the files already verified and resumes.
Nothing on the stick is executed, no symlink is followed on either side, names are checked to be
FAT32/exFAT-safe, and free space is checked before the first byte is written. Originals are
deleted only when asked and after the whole session verified.
"""

from __future__ import annotations

import errno
import hashlib
import logging
import os
import re
import shutil
import stat
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from smartflash.core.atomic import fsync_folder
from smartflash.core.errors import ApplianceError, Cancelled
from smartflash.core.session import (
    MANIFEST,
    STATUS_COMPLETE,
    SessionError,
    is_fat_safe,
    open_session,
    read_manifest,
)

log = logging.getLogger(__name__)

MOUNTINFO = Path("/proc/self/mountinfo")
MOUNT_ROOTS = (Path("/media"), Path("/run/media"), Path("/mnt"))
STICK_FSTYPES = frozenset({"vfat", "exfat", "msdos", "ntfs", "ntfs3", "fuseblk", "ext4",
                           "ext3", "ext2"})
EXPORT_FOLDER = "smartflash"
PART = ".part"
CHUNK = 1 << 20
FAT32_MAX_FILE = 2 ** 32 - 1
SPACE_MARGIN = 1 << 20
_ESCAPE = re.compile(r"\\([0-7]{3})")


class ExportError(ApplianceError, RuntimeError):
    """The export stopped; the message says why and what to do."""

    prefix = "Export: "


class StickRemovedError(ExportError):
    """The stick went away during the export."""

    oled = "Stick removed during export. Nothing lost."
    fix = "Re-insert to resume"


class StickFullError(ExportError):
    """Not enough free space on the stick (checked before copying)."""

    oled = "USB stick full."
    fix = "Use a bigger stick"


@dataclass(frozen=True)
class Mount:
    """One line of mountinfo: where, what file system, from which device."""

    mount_point: Path
    fstype: str
    source: str


def _unescape(field_text: str) -> str:
    """mountinfo writes space, tab, newline and backslash as octal escapes (\\040 ...)."""
    return _ESCAPE.sub(lambda m: chr(int(m.group(1), 8)), field_text)


def parse_mountinfo(text: str) -> list[Mount]:
    """Mounts listed in mountinfo text (proc(5): fields, optional fields, '-', fstype, source)."""
    mounts = []
    for line in text.splitlines():
        parts = line.split()
        if "-" not in parts[6:]:
            continue
        sep = parts.index("-", 6)
        if len(parts) < sep + 3 or len(parts) < 5:
            continue
        mounts.append(Mount(Path(_unescape(parts[4])), parts[sep + 1], _unescape(parts[sep + 2])))
    return mounts


class StickDetector:
    """Finds a mounted USB stick in a mountinfo table below the given mount roots."""

    def __init__(self, mountinfo: str | os.PathLike[str] = MOUNTINFO,
                 mount_roots: Sequence[str | os.PathLike[str]] = MOUNT_ROOTS,
                 fstypes: frozenset[str] = STICK_FSTYPES) -> None:
        self.mountinfo = Path(mountinfo)
        self.mount_roots = [Path(root) for root in mount_roots]
        self.fstypes = fstypes

    def _below_root(self, point: Path) -> bool:
        return any(point != root and point.is_relative_to(root) for root in self.mount_roots)

    def find(self) -> Mount | None:
        """The first stick mounted now, or None (an unreadable table counts as no stick)."""
        try:
            text = self.mountinfo.read_text(encoding="utf-8", errors="replace")
        except OSError as err:
            log.debug("cannot read %s: %s", self.mountinfo, err)
            return None
        for mount in parse_mountinfo(text):
            if mount.fstype in self.fstypes and self._below_root(mount.mount_point):
                return mount
        return None

    def present(self, mount: Mount) -> bool:
        """True while `mount` is still in the table."""
        return self.find() == mount


def fat_safe_name(name: str) -> str:
    """`name` with every character FAT32/exFAT or the export refuse replaced by '_'."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", name)
    if not safe or not safe[0].isalnum():
        safe = "x" + safe
    return safe[:255 - len(PART)]


@dataclass(frozen=True)
class FileCopy:
    """One file to copy: source, destination relative to the stick, size, expected sha256."""

    source: Path
    relative: Path
    size: int
    sha256: str | None


@dataclass
class ExportReport:
    """What an export did."""

    sessions: list[str] = field(default_factory=list)
    files_copied: int = 0
    files_skipped: int = 0
    bytes_copied: int = 0
    deleted: list[str] = field(default_factory=list)


Progress = Callable[[int, int, str], None]


def _walk(folder: Path) -> Iterator[Path]:
    """Regular files under `folder`, never following symlinks, temp files (".x") left out."""
    with os.scandir(folder) as entries:
        for entry in sorted(entries, key=lambda e: e.name):
            if entry.name.startswith(".") or entry.is_symlink():
                continue
            if entry.is_dir(follow_symlinks=False):
                yield from _walk(Path(entry.path))
            elif entry.is_file(follow_symlinks=False):
                yield Path(entry.path)


def exported(manifest: dict) -> bool:
    """True when the manifest records a verified export."""
    return any(record.get("verified") for record in manifest.get("exports", []))


def pending_sessions(session_dirs: Sequence[Path]) -> list[Path]:
    """Complete sessions without a verified export, oldest first."""
    out = []
    for folder in session_dirs:
        try:
            manifest = read_manifest(folder)
        except SessionError as err:
            log.warning("not exporting %s", err)
            continue
        if manifest.get("status") == STATUS_COMPLETE and not exported(manifest):
            out.append(folder)
    return out


def plan_session(folder: Path) -> list[FileCopy]:
    """The files of one session, manifest last, with the manifest's checksums for images."""
    if not is_fat_safe(folder.name):
        raise ExportError(f"{folder}: session name is not FAT-safe; rename it")
    known = {record["file"]: record for record in read_manifest(folder)["images"]}
    plan, manifest = [], None
    for path in _walk(folder):
        relative = path.relative_to(folder)
        target = Path(EXPORT_FOLDER, folder.name, *(fat_safe_name(p) for p in relative.parts))
        size = path.stat(follow_symlinks=False).st_size
        record = known.get(str(relative))
        item = FileCopy(path, target, size, record["sha256"] if record else None)
        if relative.name == MANIFEST and len(relative.parts) == 1:
            manifest = item
        else:
            plan.append(item)
    missing = set(known) - {str(p.source.relative_to(folder)) for p in plan}
    if missing:
        raise ExportError(f"{folder}: images missing from the session: {sorted(missing)}")
    if manifest is not None:
        plan.append(manifest)
    return plan


def _sha256_uncached(path: Path) -> str:
    """sha256 of a file as stored: the page cache is dropped first so the stick is re-read."""
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    try:
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        digest = hashlib.sha256()
        while chunk := os.read(fd, CHUNK):
            digest.update(chunk)
        return digest.hexdigest()
    finally:
        os.close(fd)


def _make_dirs(stick: Path, relative: Path) -> Path:
    """Create the folders of `relative` below `stick`, refusing any that is a symlink."""
    folder = stick
    for part in relative.parts:
        folder = folder / part
        try:
            info = os.lstat(folder)
        except FileNotFoundError:
            os.mkdir(folder)
            continue
        if not stat.S_ISDIR(info.st_mode):
            raise ExportError(f"{folder}: exists on the stick and is not a folder "
                              "(symlinks are never followed); remove it")
    return folder


class Exporter:
    """Copies pending sessions onto a mounted stick with per-file verification."""

    def __init__(self, delete_after_export: bool = False, chunk_bytes: int = CHUNK) -> None:
        self.delete_after_export = delete_after_export
        self.chunk_bytes = chunk_bytes

    def run(self, session_dirs: Sequence[Path], stick: Mount, *,
            present: Callable[[], bool] = lambda: True, progress: Progress | None = None,
            cancel: threading.Event | None = None) -> ExportReport:
        """Export every pending session in `session_dirs` to `stick`; raise ExportError."""
        report = ExportReport()
        root = stick.mount_point
        plans = [(folder, plan_session(folder)) for folder in pending_sessions(session_dirs)]
        todo = [(folder, [(item, self._verified(root / item.relative, item)) for item in plan])
                for folder, plan in plans]
        self._check_space(stick, [item for _, items in todo for item, done in items
                                  if not done])
        total = sum(item.size for _, items in todo for item, done in items if not done)
        done_bytes = 0
        for folder, items in todo:
            for item, done in items:
                if cancel is not None and cancel.is_set():
                    raise Cancelled("export cancelled; sessions copied so far are kept")
                if done:
                    report.files_skipped += 1
                    continue

                def step(n: int, base: int = done_bytes,
                         label: str = f"{folder.name}/{item.source.name}") -> None:
                    if progress:
                        progress(base + n, total, label)

                self._copy(root, item, present, step)
                done_bytes += item.size
                report.files_copied += 1
                report.bytes_copied += item.size
            self._record(folder, stick, len(items))
            report.sessions.append(folder.name)
            if self.delete_after_export:
                shutil.rmtree(folder)
                report.deleted.append(folder.name)
        if progress:
            progress(total, total, "done")
        return report

    @staticmethod
    def _verified(target: Path, item: FileCopy) -> bool:
        """True when `target` is already a complete copy of `item` (resume after a pull)."""
        try:
            info = os.lstat(target)
        except OSError:
            return False
        if not stat.S_ISREG(info.st_mode) or info.st_size != item.size:
            return False
        expected = item.sha256 or _source_sha(item.source)
        return _sha256_uncached(target) == expected

    @staticmethod
    def _check_space(stick: Mount, items: list[FileCopy]) -> None:
        need = sum(item.size for item in items)
        try:
            vfs = os.statvfs(stick.mount_point)
        except OSError as err:
            raise StickRemovedError(f"{stick.mount_point}: stick not readable ({err})") from err
        free = vfs.f_bavail * vfs.f_frsize
        if need + SPACE_MARGIN > free:
            raise StickFullError(f"stick {stick.mount_point} has {free / 1e6:.1f} MB free, "
                                 f"the export needs {need / 1e6:.1f} MB: use a bigger stick "
                                 "or free some space")
        if stick.fstype in ("vfat", "msdos"):
            big = [item for item in items if item.size > FAT32_MAX_FILE]
            if big:
                raise ExportError(f"{big[0].source}: larger than FAT32's 4 GiB file limit; "
                                  "use an exFAT stick")

    def _copy(self, root: Path, item: FileCopy, present: Callable[[], bool],
              step: Callable[[int], None]) -> None:
        target = root / item.relative
        part = target.with_name(target.name + PART)
        try:
            folder = _make_dirs(root, item.relative.parent)
            digest = hashlib.sha256()
            src = os.open(item.source, os.O_RDONLY | os.O_NOFOLLOW)
            try:
                dst = os.open(part, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW,
                              0o644)
                try:
                    written = 0
                    while chunk := os.read(src, self.chunk_bytes):
                        if not present():
                            raise StickRemovedError("USB stick removed during the export")
                        digest.update(chunk)
                        view = memoryview(chunk)
                        while view:
                            view = view[os.write(dst, view):]
                        written += len(chunk)
                        step(written)
                    os.fsync(dst)
                finally:
                    os.close(dst)
            finally:
                os.close(src)
            expected = item.sha256 or digest.hexdigest()
            if digest.hexdigest() != expected:
                raise ExportError(f"{item.source}: does not match its checksum in the "
                                  "manifest; the original is damaged, not exported")
            if _sha256_uncached(part) != expected:
                part.unlink(missing_ok=True)
                raise ExportError(f"{target}: copy on the stick does not verify (bad stick?)")
            if not present():
                raise StickRemovedError("USB stick removed during the export")
            os.replace(part, target)
            fsync_folder(folder)
        except ExportError:
            raise
        except OSError as err:
            if not present():
                raise StickRemovedError("USB stick removed during the export") from err
            if err.errno == errno.ENOSPC:
                raise StickFullError(f"{target}: the stick is full") from err
            raise ExportError(f"{target}: {err.strerror or err}") from err

    @staticmethod
    def _record(folder: Path, stick: Mount, files: int) -> None:
        session = open_session(folder)
        session.manifest.setdefault("exports", []).append({
            "when": datetime.now(UTC).isoformat(timespec="seconds"),
            "stick": stick.source, "path": f"{EXPORT_FOLDER}/{folder.name}",
            "files": files, "verified": True})
        session.save()


def _source_sha(path: Path) -> str:
    digest = hashlib.sha256()
    with open(os.open(path, os.O_RDONLY | os.O_NOFOLLOW), "rb") as handle:
        while chunk := handle.read(CHUNK):
            digest.update(chunk)
    return digest.hexdigest()
