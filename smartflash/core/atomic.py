"""Atomic file writes: temp file in the same folder, fsync, rename, fsync the folder.

A reader (or a power cut) sees either the old file or the complete new one, never a torn one.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import stat
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from smartflash.core.outpath import NAME_MAX, fit_name


def fsync_folder(folder: Path) -> None:
    """Make the entries of `folder` (new names, renames) durable."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


WRITEBACK_STEP = 32 << 20  # bytes


class EarlyWriteback:
    """Starts the system's writeback of a file as it grows, every WRITEBACK_STEP bytes, so
    that the fsync at the end waits only for the last part instead of the whole file.

    posix_fadvise(POSIX_FADV_DONTNEED) on Linux starts asynchronous writeback of the dirty
    range (it does not wait for it) and drops the range from the page cache once clean and
    not memory-mapped: the writer keeps its own copy of what it wrote (a file filled through
    a memory map keeps its pages). Where the call does not exist this does nothing."""

    def __init__(self, handle: BinaryIO | int) -> None:
        self.handle = handle
        self.done = 0
        try:
            self.fd = handle if isinstance(handle, int) else handle.fileno()
            self.active = hasattr(os, "posix_fadvise") and self.fd >= 0
        except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation: in memory
            self.active = False

    def __call__(self, position: int | None = None) -> None:
        """Call after a write (a file object: at its position; a descriptor: up to byte
        `position`): starts writeback of what was written since the last start."""
        if not self.active:
            return
        if position is None:
            assert not isinstance(self.handle, int)
            position = self.handle.tell()
        if position - self.done >= WRITEBACK_STEP:
            if not isinstance(self.handle, int):
                self.handle.flush()
            os.posix_fadvise(self.fd, self.done, position - self.done, os.POSIX_FADV_DONTNEED)
            self.done = position


@dataclass(frozen=True)
class Staged:
    """A complete, synced temporary file next to `target`, waiting for commit()."""

    temp: Path
    target: Path

    def commit(self, sync_folder: bool = True) -> Path:
        """Rename onto the target (and make the rename durable unless `sync_folder` is
        False: for a caller that commits several files and syncs the folder once). A folder
        or a special file (device, FIFO, socket) under the target's name is never replaced:
        OSError, and the temporary file is removed."""
        try:
            refuse_special(self.target)
        except OSError:
            self.discard()
            raise
        os.replace(self.temp, self.target)
        if sync_folder:
            fsync_folder(self.target.parent)
        return self.target

    def discard(self) -> None:
        self.temp.unlink(missing_ok=True)


def refuse_special(target: Path) -> None:
    """OSError unless `target` is absent, a regular file or a symlink (a rename replaces the
    link, not what it points to): a device, FIFO or socket is never replaced by a file."""
    try:
        mode = os.lstat(target).st_mode
    except FileNotFoundError:
        return
    if stat.S_ISDIR(mode):
        raise IsADirectoryError(errno.EISDIR, "is a folder", os.fspath(target))
    if not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
        raise OSError(errno.EEXIST, "not a regular file; never replaced", os.fspath(target))


def stage_with(path: str | os.PathLike[str], writer: Callable[[BinaryIO], None],
               mode: int = 0o644) -> Staged:
    """Write and fsync a temporary file next to `path` with permissions `mode` (`writer` gets
    the open file); renaming it into place is left to Staged.commit(). A caller writing many
    large files at once renames them together after the last fsync: a rename waits for the
    journal while other files' fsyncs run (14-120 ms each, measured at 18 MP).

    On FAT (the Pi's boot partition, USB sticks) every file has the mode the mount options
    give and chmod fails with EPERM: the file then keeps that mode."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, temp = temp_beside(target, mode)
    try:
        with os.fdopen(fd, "wb") as handle:
            writer(handle)
            handle.flush()
            os.fsync(handle.fileno())
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    return Staged(temp, target)


def temp_beside(target: Path, mode: int = 0o644) -> tuple[int, Path]:
    """A new hidden temporary file next to `target`, open for writing (its descriptor), with
    permissions `mode`: mkstemp's 0600 would hide it from readers (on FAT chmod fails and the
    file keeps the mount's mode). The hidden name fits NAME_MAX whatever the target's length
    (mkstemp adds 8 characters and the suffix 4)."""
    prefix = fit_name(f".{target.name}.", NAME_MAX - 12)
    fd, name = tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=target.parent)
    try:
        with contextlib.suppress(PermissionError):
            os.fchmod(fd, mode)
    except BaseException:
        os.close(fd)
        Path(name).unlink(missing_ok=True)
        raise
    return fd, Path(name)


def atomic_write_with(path: str | os.PathLike[str], writer: Callable[[BinaryIO], None],
                      mode: int = 0o644, sync_folder: bool = True) -> Path:
    """Write `path` atomically with permissions `mode`; `writer` gets the open temp file.

    A reader (or a power cut) sees the old file or the complete new one (stage_with, then
    the rename). `sync_folder=False` skips the folder fsync that makes the rename itself
    durable: after a power cut the reader then sees the old or the new file, both complete;
    for a caller that rewrites the same file often and syncs the folder at the end.
    """
    return stage_with(path, writer, mode).commit(sync_folder)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, mode: int = 0o644) -> Path:
    """Write `data` to `path` atomically."""
    return atomic_write_with(path, lambda handle: handle.write(data), mode)


def json_bytes(obj: Any) -> bytes:
    """`obj` as the indented UTF-8 JSON atomic_write_json writes."""
    return (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode("utf-8")


def atomic_write_json(path: str | os.PathLike[str], obj: Any, sync_folder: bool = True) -> Path:
    """Write `obj` as indented UTF-8 JSON to `path` atomically."""
    data = json_bytes(obj)
    return atomic_write_with(path, lambda handle: handle.write(data), sync_folder=sync_folder)


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of `data`."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike[str], chunk_size: int = 1 << 20) -> str:
    """Hex sha256 of the regular file at `path`, read in chunks. Anything else is an OSError
    (EINVAL): opened without blocking, a FIFO cannot hang the caller, nor /dev/zero run on."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OSError(errno.EINVAL, "not a regular file", os.fspath(path))
    digest = hashlib.sha256()
    with os.fdopen(fd, "rb") as handle:
        for chunk in iter(lambda: handle.read(chunk_size), b""):
            digest.update(chunk)
    return digest.hexdigest()
