"""Checking an output path before the work that fills it.

A calibration or a render can take minutes; finding only at the end that `--out` names a
folder, lies under a file or sits on a read-only file system wastes them and used to end in
a traceback (issue 12). `check_output_file` and `check_output_folder` say what is wrong in one
line first, by probing the nearest existing folder with a temporary file (permission bits do
not tell: root ignores them, and a read-only mount refuses everyone).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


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
    """`path` may be written as a file: not a folder, not under a file, in a writable place."""
    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: is a folder; give a file name")
    _probe(_nearest_folder(path, error), path, error)
    return path


def check_output_folder(path: str | os.PathLike[str], error: type[Exception]) -> Path:
    """`path` may be used (or created) as a folder to write into."""
    path = Path(path)
    if os.path.lexists(path) and not path.is_dir():
        raise error(f"{path}: exists and is not a folder")
    _probe(path if path.is_dir() else _nearest_folder(path, error), path, error)
    return path
