"""Atomic file writes: temp file in the same folder, fsync, rename, fsync the folder.

A reader (or a power cut) sees either the old file or the complete new one, never a torn one.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO


def fsync_folder(folder: Path) -> None:
    """Make the entries of `folder` (new names, renames) durable."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_with(path: str | os.PathLike[str], writer: Callable[[BinaryIO], None],
                      mode: int = 0o644, sync_folder: bool = True) -> Path:
    """Write `path` atomically with permissions `mode`; `writer` gets the open temp file.

    On FAT (the Pi's boot partition, USB sticks) every file has the mode the mount options
    give and chmod fails with EPERM: the file then keeps that mode. `sync_folder=False` skips
    the folder fsync that makes the rename itself durable: after a power cut the reader then
    sees the old or the new file, both complete; for a caller that rewrites the same file often
    and syncs the folder at the end.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            with contextlib.suppress(PermissionError):
                os.fchmod(handle.fileno(), mode)  # mkstemp's 0600 would hide it from readers
            writer(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    if sync_folder:
        fsync_folder(target.parent)
    return target


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, mode: int = 0o644) -> Path:
    """Write `data` to `path` atomically."""
    return atomic_write_with(path, lambda handle: handle.write(data), mode)


def atomic_write_json(path: str | os.PathLike[str], obj: Any, sync_folder: bool = True) -> Path:
    """Write `obj` as indented UTF-8 JSON to `path` atomically."""
    data = (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode("utf-8")
    return atomic_write_with(path, lambda handle: handle.write(data), sync_folder=sync_folder)


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of `data`."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike[str], chunk_size: int = 1 << 20) -> str:
    """Hex sha256 of the file at `path`, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(chunk_size), b""):
            digest.update(chunk)
    return digest.hexdigest()
