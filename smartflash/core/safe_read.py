"""Reading a named file only when it is a regular file of sensible size.

A file named by a user or a manifest can be a FIFO (a reader blocks forever), a device such as
/dev/zero (a reader never reaches the end) or a folder (issue 12): every parser and decoder
reads through `read_regular`, which opens without blocking, checks the kind and the size on
the open descriptor (no race between check and read) and says in one line what is wrong.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

TEXT_MAX_BYTES = 16 << 20  # a manifest, config or rig file: far below this
def read_regular(path: Path, error: type[Exception], what: str = "file",
                 max_bytes: int | None = None) -> np.ndarray:
    """The bytes of `path` (uint8 array), which must be a regular file: a FIFO would block a
    reader forever and a device such as /dev/zero never ends (issue 12). The file is opened
    non-blocking, so not even the open waits for a FIFO's writer; `max_bytes` bounds what a
    small text file may hold."""
    import numpy as np  # here, not above: config loading must stay stdlib-only (the installer)

    return _read_into(path, error, what, max_bytes, lambda size: np.empty(size, np.uint8))


def _read_into(path: Path, error: type[Exception], what: str, max_bytes: int | None,
               allocate: Callable[[int], Any]) -> Any:
    """`read_regular`'s checks, then the file read into `allocate(size)`, cut to what came."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except OSError as err:
        raise error(f"{path}: cannot read {what} ({err.strerror or err})") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise error(f"{path}: {what} is not a regular file "
                    f"({_KINDS.get(stat.S_IFMT(info.st_mode), 'special file')})")
    with os.fdopen(fd, "rb", buffering=0) as handle:
        if max_bytes is not None and info.st_size > max_bytes:
            raise error(f"{path}: {what} is {info.st_size} bytes, more than the "
                        f"{max_bytes} such a file can need")
        data = allocate(info.st_size)
        view, got = memoryview(data), 0
        try:
            while got < len(view) and (n := handle.readinto(view[got:])):
                got += n
        except OSError as err:
            raise error(f"{path}: cannot read {what} ({err.strerror or err})") from None
    return data[:got]


_KINDS = {stat.S_IFIFO: "a FIFO", stat.S_IFCHR: "a character device",
          stat.S_IFBLK: "a block device", stat.S_IFDIR: "a folder", stat.S_IFSOCK: "a socket"}


def read_regular_text(path: str | os.PathLike[str], error: type[Exception],
                      what: str = "file", max_bytes: int = TEXT_MAX_BYTES) -> str:
    """The UTF-8 text of a regular file of at most `max_bytes` (`error` otherwise)."""
    data = _read_into(Path(path), error, what, max_bytes, bytearray)
    try:
        return bytes(data).decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{path}: {what} is not UTF-8 text ({err.reason} at byte "
                    f"{err.start})") from None
