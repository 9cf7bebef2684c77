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
Nothing on the stick is executed. No symlink is followed on either side: every folder on the
stick is opened level by level relative to its parent with O_NOFOLLOW (openat(2)), so a stick
whose `smartflash` folder (or a session folder in it) links back to the SD card is refused
instead of "verifying" the originals against themselves; a stick entry that is the original
itself (a bind mount, a hard link) never counts as a copy. Names are checked to be
FAT32/exFAT-safe, and free space, rounded up to whole clusters, is checked before the first
byte is written. A damaged session (a file missing, unreadable or not matching its sha256) is
left out and named in the report; the others are exported. Originals are deleted only when
asked, after the whole session verified and every copy was read back from the stick again.
After every export the stick's `smartflash/index.html` lists the sessions on the stick
(viewer/collection.py), each linking to the viewer its results carry.

The stick is untrusted media (issue 27): a session on it that cannot be read (someone else's
or a damaged one: wrong types, deep nesting, not a regular file) is left off the page and
named in the report (`foreign`) and the log, never stopping the export; a write-protected
stick and one that fills during the copy each raise their own error, whose page says so in
plain words with the stick's own figures.
"""

from __future__ import annotations

import contextlib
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

from smartflash.core.errors import ApplianceError, Cancelled
from smartflash.core.session import (
    MANIFEST,
    STATUS_COMPLETE,
    SessionError,
    is_fat_safe,
    open_session,
    read_manifest,
)
from smartflash.pipeline.viewer.collection import COLLECTION_FILE, collection_html, scan_sessions

log = logging.getLogger(__name__)

MOUNTINFO = Path("/proc/self/mountinfo")
MOUNT_ROOTS = (Path("/media"), Path("/run/media"), Path("/mnt"))
STICK_FSTYPES = frozenset({"vfat", "exfat", "msdos", "ntfs", "ntfs3", "fuseblk", "ext4",
                           "ext3", "ext2"})
EXPORT_FOLDER = "smartflash"
CALIBRATION_FOLDER = "calibration"     # the calibration files, under EXPORT_FOLDER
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


class SessionDamagedError(ExportError):
    """One session cannot be exported (a file missing, unreadable or not matching its
    checksum): it is left out and named, and the others are exported."""


class StickFullError(ExportError):
    """Not enough free space on the stick (checked before copying, and met while copying):
    the page says how much is needed and free, on the stick, not the SD card."""

    oled = "USB stick full."
    fix = "Use a bigger stick"


class StickReadOnlyError(ExportError):
    """The stick refuses writes: its lock switch, a read-only mount, or a stick the kernel
    made read-only after errors."""

    fix = "Unlock it or use another"


def stick_full(where: Path | str, need: int, free: int) -> StickFullError:
    """The stick-full error for `need` bytes still to copy and `free` bytes free."""
    figures = f"{need / 1e6:.1f} MB needed, {free / 1e6:.1f} MB free"
    return StickFullError(f"{where}: stick full, {figures}: use a bigger stick or free some "
                          "space", oled=f"Stick full: {figures}")


def stick_read_only(where: Path | str, err: OSError | None = None) -> StickReadOnlyError:
    """The write-protected error for the stick at `where`."""
    why = f" ({err.strerror})" if err is not None and err.strerror else ""
    return StickReadOnlyError(f"{where}: the stick is write-protected{why}; nothing was "
                              "written", oled="Stick is write-protected: nothing copied")


_READ_ONLY = (errno.EROFS, errno.EACCES, errno.EPERM)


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
    """What an export did; `skipped` maps each damaged session left out to the reason."""

    sessions: list[str] = field(default_factory=list)
    files_copied: int = 0
    files_skipped: int = 0
    bytes_copied: int = 0
    deleted: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    calibration_files: int = 0
    foreign: dict[str, str] = field(default_factory=dict)   # stick sessions not listed

    def summary(self) -> list[str]:
        """OLED lines (21 columns): how many went to the stick and, each on its own line, the
        sessions left out (a session name is at most 18 characters)."""
        lines = [f"Exported {len(self.sessions)} session(s)"]
        if self.skipped:
            lines.append(f"Skipped {len(self.skipped)} damaged:")
            lines.extend(sorted(self.skipped))
        if self.foreign:
            lines.append(f"Stick: {len(self.foreign)} unreadable:")
            lines.extend(name[:21] for name in sorted(self.foreign))
        return lines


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


def _pending(session_dirs: Sequence[Path], skipped: dict[str, str]) -> list[Path]:
    out = []
    for folder in session_dirs:
        try:
            manifest = read_manifest(folder)
        except SessionError as err:
            log.warning("not exporting %s", err)
            skipped[folder.name] = str(err)
            continue
        if manifest.get("status") == STATUS_COMPLETE and not exported(manifest):
            out.append(folder)
    return out


def pending_sessions(session_dirs: Sequence[Path]) -> list[Path]:
    """Complete sessions without a verified export, oldest first."""
    return _pending(session_dirs, {})


def plan_session(folder: Path) -> list[FileCopy]:
    """The files of one session, manifest last, with the manifest's checksums for images."""
    if not is_fat_safe(folder.name):
        raise SessionDamagedError(f"{folder}: session name is not FAT-safe; rename it")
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
        raise SessionDamagedError(f"{folder}: images missing from the session: "
                                  f"{sorted(missing)}")
    if manifest is not None:
        plan.append(manifest)
    return plan


def plan_calibration(folder: Path) -> list[FileCopy]:
    """The device's calibration files (every file under DATA_ROOT/calibration: intrinsics,
    LED positions with their gains, latest.json, response curves) for
    smartflash/calibration/ on the stick; checked against what is read from the SD card."""
    if not folder.is_dir():
        return []
    return [FileCopy(path, Path(EXPORT_FOLDER, CALIBRATION_FOLDER,
                                *(fat_safe_name(p) for p in path.relative_to(folder).parts)),
                     path.stat(follow_symlinks=False).st_size, None)
            for path in _walk(folder)]


def _sha256_uncached(name: str | Path, dir_fd: int | None = None) -> str:
    """sha256 of a file as stored: the page cache is dropped first so the stick is re-read."""
    fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW, dir_fd=dir_fd)
    try:
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        digest = hashlib.sha256()
        while chunk := os.read(fd, CHUNK):
            digest.update(chunk)
        return digest.hexdigest()
    finally:
        os.close(fd)


_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW


def _open_folder(root_fd: int, root: Path, relative: Path, create: bool) -> int:
    """A descriptor of the folder `relative` below the stick's root, opened level by level
    relative to its parent with O_NOFOLLOW: a symlink at any level (the stick's smartflash
    folder, a session folder) is refused, never followed, and nothing can swap a level for a
    link between the check and the use. With `create`, missing levels are made."""
    fd = os.dup(root_fd)
    path = root
    try:
        for part in relative.parts:
            path = path / part
            try:
                child = os.open(part, _DIR_FLAGS, dir_fd=fd)
            except FileNotFoundError:
                if not create:
                    raise
                os.mkdir(part, dir_fd=fd)
                os.fsync(fd)
                child = os.open(part, _DIR_FLAGS, dir_fd=fd)
            except OSError as err:
                if err.errno in (errno.ELOOP, errno.ENOTDIR):
                    raise ExportError(f"{path}: exists on the stick and is not a folder "
                                      "(symlinks are never followed); remove it") from None
                raise
            os.close(fd)
            fd = child
        return fd
    except BaseException:
        os.close(fd)
        raise


def _same_file(info: os.stat_result, source: Path) -> bool:
    """True when the stick's entry is the source itself (a bind mount or a hard link of the
    SD card): it is then no copy at all."""
    try:
        other = os.stat(source, follow_symlinks=False)
    except OSError:
        return False
    return (info.st_dev, info.st_ino) == (other.st_dev, other.st_ino)


class Exporter:
    """Copies pending sessions onto a mounted stick with per-file verification."""

    def __init__(self, delete_after_export: bool = False, chunk_bytes: int = CHUNK) -> None:
        self.delete_after_export = delete_after_export
        self.chunk_bytes = chunk_bytes

    def run(self, session_dirs: Sequence[Path], stick: Mount, *,
            present: Callable[[], bool] = lambda: True, progress: Progress | None = None,
            cancel: threading.Event | None = None,
            calibration: Path | None = None) -> ExportReport:
        """Export every pending session in `session_dirs` to `stick`, leaving out (and
        naming in the report) each damaged one, then the calibration files in `calibration`
        that the stick does not hold yet; raise ExportError when the stick fails. Every
        attempt ends by rebuilding the stick's collection page from the sessions on it, also
        one that copies nothing or fails (stick full, cancelled) while the stick is there."""
        report = ExportReport()
        root = stick.mount_point
        try:
            root_fd = os.open(root, os.O_RDONLY | os.O_DIRECTORY)
        except OSError as err:
            raise StickRemovedError(f"{root}: stick not readable ({err.strerror})") from err
        try:
            if _mounted_read_only(root_fd):
                raise stick_read_only(root)
            try:
                total = self._export_all(root_fd, root, session_dirs, stick, report, present,
                                         progress, cancel, calibration)
            except (ExportError, Cancelled) as err:
                if not isinstance(err, StickRemovedError | StickReadOnlyError) and present():
                    with contextlib.suppress(ExportError):  # the first error is the one told
                        _write_collection(root_fd, root, present, report)
                raise
            _write_collection(root_fd, root, present, report)
        finally:
            os.close(root_fd)
        if progress:
            progress(total, total, "done")
        return report

    def _export_all(self, root_fd: int, root: Path, session_dirs: Sequence[Path], stick: Mount,
                    report: ExportReport, present: Callable[[], bool],
                    progress: Progress | None, cancel: threading.Event | None,
                    calibration: Path | None) -> int:
        """The copying part of `run`; the bytes it had to copy."""
        todo = []
        for folder in _pending(session_dirs, report.skipped):
            try:
                plan = plan_session(folder)
            except (SessionDamagedError, SessionError, OSError) as err:
                self._skip(report, folder, err)
                continue
            todo.append((folder, [(item, self._verified(root_fd, root, item))
                                  for item in plan]))
        calibration_items = [(item, self._verified(root_fd, root, item))
                             for item in plan_calibration(calibration)] \
            if calibration is not None else []
        self._check_space(stick, [item for _, items in [*todo, (None, calibration_items)]
                                  for item, done in items if not done])
        total = sum(item.size for _, items in [*todo, (None, calibration_items)]
                    for item, done in items if not done)
        done_bytes = 0
        for folder, items in todo:
            try:
                done_bytes = self._export_session(root_fd, root, folder, items, report,
                                                  present, progress, cancel, done_bytes,
                                                  total)
            except SessionDamagedError as err:
                self._skip(report, folder, err)
                continue
            self._record(folder, stick, len(items))
            report.sessions.append(folder.name)
            if self.delete_after_export:
                self._delete_verified(root_fd, root, folder, items)
                report.deleted.append(folder.name)
        if calibration_items:
            copied = report.files_copied
            self._export_session(root_fd, root, calibration, calibration_items, report,
                                 present, progress, cancel, done_bytes, total)
            report.calibration_files = report.files_copied - copied
        return total

    @staticmethod
    def _skip(report: ExportReport, folder: Path, err: BaseException) -> None:
        log.error("export: leaving out damaged session %s: %s", folder.name, err)
        report.skipped[folder.name] = str(err)

    def _export_session(self, root_fd: int, root: Path, folder: Path,
                        items: list[tuple[FileCopy, bool]], report: ExportReport,
                        present: Callable[[], bool], progress: Progress | None,
                        cancel: threading.Event | None, done_bytes: int, total: int) -> int:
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

            try:
                self._copy(root_fd, root, item, present, step)
            except StickFullError:
                # from None: the error page names the stick, not the SD card's ENOSPC
                raise stick_full(root / item.relative, total - done_bytes,
                                 _free_bytes(root_fd)) from None
            done_bytes += item.size
            report.files_copied += 1
            report.bytes_copied += item.size
        return done_bytes

    def _delete_verified(self, root_fd: int, root: Path, folder: Path,
                         items: list[tuple[FileCopy, bool]]) -> None:
        """Delete the original only after every copy on the stick is read back once more and
        matches (the manifest on the stick is the one copied before the export was
        recorded, so only the images and other files are compared)."""
        for item, _ in items:
            if item.source.name == MANIFEST and item.source.parent == folder:
                continue
            if not self._verified(root_fd, root, item):
                raise ExportError(f"{root / item.relative}: copy does not verify before "
                                  f"deleting the original; {folder.name} is kept")
        shutil.rmtree(folder)

    @staticmethod
    def _verified(root_fd: int, root: Path, item: FileCopy) -> bool:
        """True when the stick already holds a complete copy of `item`, read back from the
        stick itself (resume after a pull; never through a symlink, never the original)."""
        try:
            fd = _open_folder(root_fd, root, item.relative.parent, create=False)
        except FileNotFoundError:
            return False
        try:
            info = os.stat(item.relative.name, dir_fd=fd, follow_symlinks=False)
            if (not stat.S_ISREG(info.st_mode) or info.st_size != item.size
                    or _same_file(info, item.source)):
                return False
            expected = item.sha256 or _source_sha(item.source)
            return _sha256_uncached(item.relative.name, dir_fd=fd) == expected
        except FileNotFoundError:
            return False
        finally:
            os.close(fd)

    @staticmethod
    def _check_space(stick: Mount, items: list[FileCopy]) -> None:
        """Free space for the files rounded up to whole clusters (FAT and exFAT allocate
        clusters of 4 KiB to 128 KiB; statvfs's f_frsize is that unit), one cluster per
        folder for its entries, and a margin."""
        try:
            vfs = os.statvfs(stick.mount_point)
        except OSError as err:
            raise StickRemovedError(f"{stick.mount_point}: stick not readable ({err})") from err
        unit = max(1, vfs.f_frsize)
        folders = {item.relative.parent for item in items}
        need = sum(-(-item.size // unit) * unit for item in items) + len(folders) * unit
        free = vfs.f_bavail * vfs.f_frsize
        if need + SPACE_MARGIN > free:
            raise stick_full(f"stick {stick.mount_point}", need + SPACE_MARGIN, free)
        if stick.fstype in ("vfat", "msdos"):
            big = [item for item in items if item.size > FAT32_MAX_FILE]
            if big:
                raise ExportError(f"{big[0].source}: larger than FAT32's 4 GiB file limit; "
                                  "use an exFAT stick")

    def _read_source(self, src: int, item: FileCopy) -> bytes:
        try:
            return os.read(src, self.chunk_bytes)
        except OSError as err:
            raise SessionDamagedError(f"{item.source}: cannot be read "
                                      f"({err.strerror}); the original is damaged") from err

    def _copy(self, root_fd: int, root: Path, item: FileCopy, present: Callable[[], bool],
              step: Callable[[int], None]) -> None:
        target = root / item.relative
        name, part = item.relative.name, item.relative.name + PART
        try:
            src = os.open(item.source, os.O_RDONLY | os.O_NOFOLLOW)
        except OSError as err:
            raise SessionDamagedError(f"{item.source}: cannot be opened ({err.strerror}); "
                                      "the original is damaged or was replaced") from err
        try:
            folder = _open_folder(root_fd, root, item.relative.parent, create=True)
            try:
                digest = hashlib.sha256()
                dst = os.open(part, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW,
                              0o644, dir_fd=folder)
                try:
                    written = 0
                    while chunk := self._read_source(src, item):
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
                expected = item.sha256 or digest.hexdigest()
                if digest.hexdigest() != expected:
                    os.unlink(part, dir_fd=folder)
                    raise SessionDamagedError(f"{item.source}: does not match its checksum in "
                                              "the manifest; the original is damaged, "
                                              "not exported")
                if _sha256_uncached(part, dir_fd=folder) != expected:
                    os.unlink(part, dir_fd=folder)
                    raise ExportError(f"{target}: copy on the stick does not verify "
                                      "(bad stick?)")
                if not present():
                    raise StickRemovedError("USB stick removed during the export")
                os.replace(part, name, src_dir_fd=folder, dst_dir_fd=folder)
                os.fsync(folder)
            finally:
                os.close(folder)
        except ExportError:
            raise
        except OSError as err:
            if not present():
                raise StickRemovedError("USB stick removed during the export") from err
            if err.errno == errno.ENOSPC:
                raise StickFullError(f"{target}: the stick is full") from err
            if err.errno in _READ_ONLY:
                raise stick_read_only(root, err) from None
            raise ExportError(f"{target}: {err.strerror or err}") from err
        finally:
            os.close(src)

    @staticmethod
    def _record(folder: Path, stick: Mount, files: int) -> None:
        session = open_session(folder)
        session.manifest.setdefault("exports", []).append({
            "when": datetime.now(UTC).isoformat(timespec="seconds"),
            "stick": stick.source, "path": f"{EXPORT_FOLDER}/{folder.name}",
            "files": files, "verified": True})
        session.save()


def _write_collection(root_fd: int, root: Path, present: Callable[[], bool],
                      report: ExportReport | None = None) -> None:
    """Rebuild the stick's smartflash/index.html (viewer/collection.py) from the sessions on
    the stick now: written as .part, synced, read back and checked like every copied file.
    A session on the stick that cannot be read (someone else's, damaged: a result.json of
    the wrong types, nested too deep) is left off the page and named in `report.foreign`
    and the log; it never stops the export."""
    unreadable: dict[str, str] = {}
    data = collection_html(scan_sessions(root / EXPORT_FOLDER, unreadable))
    for name, why in sorted(unreadable.items()):
        log.warning("export: stick session %s not listed: %s", name, why)
    if report is not None:
        report.foreign.update(unreadable)
    part = COLLECTION_FILE + PART
    try:
        folder = _open_folder(root_fd, root, Path(EXPORT_FOLDER), create=True)
    except OSError as err:
        if not present():
            raise StickRemovedError("USB stick removed during the export") from err
        if err.errno in _READ_ONLY:
            raise stick_read_only(root, err) from None
        raise ExportError(f"{root / EXPORT_FOLDER}: {err.strerror or err}") from err
    try:
        dst = os.open(part, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o644,
                      dir_fd=folder)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(dst, view):]
            os.fsync(dst)
        finally:
            os.close(dst)
        if _sha256_uncached(part, dir_fd=folder) != hashlib.sha256(data).hexdigest():
            os.unlink(part, dir_fd=folder)
            raise ExportError(f"{root / EXPORT_FOLDER / COLLECTION_FILE}: does not verify "
                              "(bad stick?)")
        os.replace(part, COLLECTION_FILE, src_dir_fd=folder, dst_dir_fd=folder)
        os.fsync(folder)
    except OSError as err:
        if not present():
            raise StickRemovedError("USB stick removed during the export") from err
        with contextlib.suppress(OSError):
            os.unlink(part, dir_fd=folder)
        if err.errno in _READ_ONLY:
            raise stick_read_only(root, err) from None
        if err.errno == errno.ENOSPC:
            raise stick_full(root / EXPORT_FOLDER / COLLECTION_FILE, len(data),
                             _free_bytes(root_fd)) from None
        raise ExportError(f"{root / EXPORT_FOLDER / COLLECTION_FILE}: "
                          f"{err.strerror or err}") from err
    finally:
        os.close(folder)


def _mounted_read_only(root_fd: int) -> bool:
    """True when the stick is mounted read-only (statvfs's ST_RDONLY: a locked stick, or one
    the kernel remounted read-only after errors)."""
    try:
        return bool(os.fstatvfs(root_fd).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _free_bytes(root_fd: int) -> int:
    """Bytes free on the stick for an unprivileged writer (0 where it cannot be read)."""
    try:
        vfs = os.fstatvfs(root_fd)
    except OSError:
        return 0
    return vfs.f_bavail * vfs.f_frsize


def _source_sha(path: Path) -> str:
    digest = hashlib.sha256()
    with open(os.open(path, os.O_RDONLY | os.O_NOFOLLOW), "rb") as handle:
        while chunk := handle.read(CHUNK):
            digest.update(chunk)
    return digest.hexdigest()
