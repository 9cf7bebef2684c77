"""The output rule: where a command may write, checked before the work that fills it.

Every command that writes calls this module (DESIGN.md, "Writing"):
- a file named by `--out` is the command's own: it is replaced whole (atomic.py), never a
  folder, a device, a FIFO or a socket (`/dev/null` as `--out`, run as root, used to be
  replaced by a regular file); a symlink is written through to its target, staged beside
  the target on the target's own file system;
- a folder named by `--out` is the command's own only where it created it, where it is
  empty, or where it holds nothing under the names the command writes but files it wrote
  itself: `written_record` keeps, in the folder, the names and sizes a command wrote, so
  "stale" results are only ever the command's own (issue 27: a person's mesh.ply in a folder
  they aimed `--out` at was deleted as stale);
- hidden temporary names built from a name of any legal length fit NAME_MAX (`fit_name`).

A calibration or a render can take minutes; finding only at the end that `--out` names a
folder, lies under a file or sits on a read-only file system wastes them and used to end in
a traceback (issue 12). The checks say what is wrong in one line first, probing the nearest
existing folder with a temporary file (permission bits do not tell: root ignores them, and a
read-only mount refuses everyone).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import stat
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from smartflash.core.documents import load_json

NAME_MAX = 255                       # bytes in one name on Linux file systems (and FAT's 255)
WRITTEN = ".smartflash-written.json"  # the record of what a command wrote into a folder
_RECORD_LIMIT = 1 << 20               # bytes: a record lists a few dozen names


def fit_name(text: str, room: int = NAME_MAX) -> str:
    """`text` if it fits `room` bytes (UTF-8), else its head cut to fit with a hash of the
    whole appended, so that two long names never share a shortened one."""
    data = text.encode("utf-8", "surrogateescape")
    if len(data) <= room:
        return text
    tag = "~" + hashlib.sha256(data).hexdigest()[:16]
    head = data[:max(0, room - len(tag))].decode("utf-8", "ignore")
    return head + tag


def special_kind(mode: int) -> str | None:
    """'a device', 'a FIFO', 'a socket' for a special file's mode, None for anything else."""
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return None


def _nearest_folder(path: Path, error: type[Exception]) -> Path:
    """The nearest existing ancestor of `path`; `error` when one of them is not a folder."""
    for parent in path.parents:
        if os.path.lexists(parent):
            if not parent.is_dir():
                raise error(f"{path}: cannot be created, {parent} is a file, not a folder")
            return parent
    return Path(".")


def _probe(folder: Path, path: Path, error: type[Exception]) -> None:
    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".smartflash-probe-"):
            pass
    except OSError as err:
        raise error(f"{path}: cannot write in {folder} ({err.strerror or err})") from None


def check_output_file(path: str | os.PathLike[str], error: type[Exception]) -> Path:
    """The path to write for the file `path`: not a folder, not a special file, not under a
    file, in a writable place. A symlink gives its target (written through, staged on the
    target's file system); the caller writes the returned path."""
    path = Path(path)
    target = Path(os.path.realpath(path)) if path.is_symlink() else path
    try:
        info = os.stat(target)
    except (FileNotFoundError, NotADirectoryError):  # absent, or under a file: said below
        info = None
    except OSError as err:
        raise error(f"{path}: cannot be written ({err.strerror or err})") from None
    if info is not None:
        if stat.S_ISDIR(info.st_mode):
            raise error(f"{path}: is a folder; give a file name")
        kind = special_kind(info.st_mode)
        if kind is not None:
            raise error(f"{path}: is {kind}, not a regular file; it is never replaced: "
                        "give a file name")
    _probe(_nearest_folder(target, error), path, error)
    return target


def check_output_folder(path: str | os.PathLike[str], error: type[Exception]) -> Path:
    """`path` may be used (or created) as a folder to write into (a symlink to a folder is
    followed: its target is the folder written)."""
    path = Path(path)
    if os.path.lexists(path) and not path.is_dir():
        kind = None
        with contextlib.suppress(OSError):
            kind = special_kind(os.stat(path).st_mode)
        raise error(f"{path}: exists and is not a folder" + (f" (it is {kind})" if kind else ""))
    _probe(path if path.is_dir() else _nearest_folder(path, error), path, error)
    return path


def is_inside(path: str | os.PathLike[str], root: str | os.PathLike[str]) -> bool:
    """True when `path`, every symlink resolved, lies in `root` (also resolved)."""
    return Path(os.path.realpath(path)).is_relative_to(os.path.realpath(root))


def lexically_inside(path: str | os.PathLike[str], root: str | os.PathLike[str]) -> bool:
    """True when `path` names a place below `root` before any symlink is resolved."""
    return Path(os.path.abspath(path)).is_relative_to(os.path.abspath(root))


# -- what a command wrote into a folder ------------------------------------------------------

def small_json(path: Path, limit: int = _RECORD_LIMIT) -> object:
    """The JSON document in the regular file `path` (at most `limit` bytes, read by the
    bounded reader of core/documents.py; a symlink is never followed), None when it is
    missing, a link, not a regular file, too big, too deep or not JSON."""
    if os.path.islink(path):
        return None
    try:
        return load_json(path, ValueError, max_bytes=limit)
    except (ValueError, OSError):
        return None


def written_record(folder: Path) -> dict[str, list[int]] | None:
    """{name: sizes it may have} of what a command wrote into `folder`, None without a
    readable record."""
    data = small_json(folder / WRITTEN)
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, dict):
        return None
    return {name: [s for s in sizes if type(s) is int]
            for name, sizes in files.items()
            if isinstance(name, str) and "/" not in name and isinstance(sizes, list)}


def record_written(folder: Path, sizes: dict[str, list[int]]) -> None:
    """Keep in `folder` that the command wrote `sizes` ({name: sizes it may have}); written
    atomically, so a reader sees the old record or the new one."""
    from smartflash.core.atomic import atomic_write_json

    atomic_write_json(folder / WRITTEN, {"files": {k: sorted(set(v))
                                                    for k, v in sorted(sizes.items())}})


def add_written(folder: Path, name: str, size: int) -> None:
    """Keep that the command also writes `name` with `size` bytes (a file it rewrites after
    publishing, as the trust grade rewrites result.json), where `folder` has a record. Call
    it before the write: a crash between the two then leaves a record that allows both the
    old and the new file, never a file of ours that the record disowns."""
    record = written_record(folder)
    if record is not None:
        record.setdefault(name, []).append(size)
        record_written(folder, record)


def owned_files(folder: Path, names: Iterable[str],
                adopt: Callable[[Path], bool] | None = None) -> dict[str, int]:
    """{name: size} of the entries of `folder` among `names` that the command wrote: regular
    files (never a symlink, a folder or a special file) that the folder's record lists with
    their present size. A folder with no record is the command's where `adopt(folder)` says
    so (results written before records were kept): its regular files among `names` are."""
    record = written_record(folder)
    legacy = record is None and adopt is not None and adopt(folder)
    owned = {}
    for name in names:
        try:
            info = os.lstat(folder / name)
        except OSError:
            continue
        if not stat.S_ISREG(info.st_mode):
            continue
        if legacy or (record is not None and info.st_size in record.get(name, ())):
            owned[name] = info.st_size
    return owned


def foreign_files(folder: Path, names: Iterable[str],
                  adopt: Callable[[Path], bool] | None = None) -> list[str]:
    """The entries of `folder` among `names` that exist and that the command did not write
    (owned_files): it must neither replace nor delete them."""
    names = sorted(set(names))
    owned = owned_files(folder, names, adopt)
    return [name for name in names
            if name not in owned and os.path.lexists(folder / name)]


def same_device(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """True when `a` and `b` (folders) lie on one file system: a rename between them
    cannot fail with EXDEV."""
    return os.stat(a).st_dev == os.stat(b).st_dev


def check_subfolder(path: str | os.PathLike[str], error: type[Exception]) -> Path:
    """`path`, a sub-folder a command writes inside a folder it owns (a results folder's
    viewer/): absent or a real folder, never a symlink leading elsewhere, never a file."""
    path = Path(path)
    if os.path.islink(path) or (os.path.lexists(path) and not path.is_dir()):
        raise error(f"{path}: exists and is not a folder of its own (a link or a file); "
                    "nothing was written: remove it")
    return path
