"""The one place the format writers' files reach the disk, under the output rule.

A writer hands over `Product`s: a file's bytes, or a function that writes the file at a path
it is given (OpenEXR's and trimesh's writers take a path). `write_products` checks every
target first and refuses to replace a file this command did not write: `formats.json`, the
folder's manifest, lists each file written here with its sha256, and only a listed file whose
content still matches may be replaced (a file a person edited or put there is kept). Each file
is written under a hidden name, fsynced, entered in the manifest and renamed into place
(DESIGN.md, Writing). Names are FAT-safe ASCII (the stick).
"""

from __future__ import annotations

import os
import re
import stat
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from smartflash.core.atomic import (
    atomic_write_json,
    fsync_folder,
    sha256_file,
    temp_beside,
)
from smartflash.core.documents import load_json
from smartflash.core.outpath import check_output_folder
from smartflash.pipeline.formats.source import FormatsError

MANIFEST = "formats.json"
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*(/[A-Za-z0-9][A-Za-z0-9._-]*)*$")


@dataclass
class Product:
    """One output file: `data` (bytes) or `write(path)`; `about` says what it holds."""

    name: str
    about: dict[str, Any]
    data: bytes | None = None
    write: Callable[[Path], None] | None = None


def _manifest(out: Path) -> dict[str, Any]:
    path = out / MANIFEST
    if not os.path.lexists(path):
        return {}
    try:   # bounded (core/documents.py): a FIFO or a deep document is no manifest of ours
        record = load_json(path, FormatsError, what="formats manifest")
    except FormatsError:
        raise FormatsError(f"{path}: exists but is not this command's manifest; choose "
                           "another --out") from None
    if not isinstance(record, dict) or not isinstance(record.get("files"), dict):
        raise FormatsError(f"{path}: exists but is not this command's manifest; choose "
                           "another --out")
    return record


def check_targets(out: Path, names: list[str]) -> dict[str, Any]:
    """Refuse before any work where a target exists that this command did not write (not
    in formats.json, or changed since), or is a link, a folder or a special file."""
    check_output_folder(out, FormatsError)
    if (out / MANIFEST).is_symlink():
        raise FormatsError(f"{out / MANIFEST}: is a link; choose another --out")
    record = _manifest(out) if out.is_dir() else {}
    known = record.get("files", {})
    for name in names:
        if not SAFE_NAME.match(name):
            raise FormatsError(f"{out / name}: not a FAT-safe ASCII name")
        target = out / name
        for parent in list(Path(name).parents)[:-1]:
            if (out / parent).is_symlink() or ((out / parent).exists()
                                               and not (out / parent).is_dir()):
                raise FormatsError(f"{out / parent}: is not a plain folder; choose another "
                                   "--out")
        if not os.path.lexists(target):
            continue
        mode = os.lstat(target).st_mode
        if not stat.S_ISREG(mode):
            raise FormatsError(f"{target}: exists and is not a plain file; not replaced")
        allowed = {known.get(name), record.get("replacing", {}).get(name)} - {None}
        if sha256_file(target) not in allowed:
            raise FormatsError(f"{target}: exists and was not written by smartflash convert "
                               "(or changed since); not replaced, choose another --out")
    return record


def _staged(target: Path, product: Product) -> tuple[Path, str]:
    """The product written and synced under a hidden name beside `target`; its sha256."""
    fd, temp = temp_beside(target)
    try:
        if product.data is not None:
            with os.fdopen(fd, "wb") as handle:
                handle.write(product.data)
                handle.flush()
                os.fsync(handle.fileno())
        elif product.write is not None:
            os.close(fd)
            product.write(temp)
            with open(temp, "rb+") as handle:
                os.fsync(handle.fileno())
        else:
            os.close(fd)
            raise ValueError(f"{product.name}: a product needs data or a writer")
        return temp, sha256_file(temp)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise


def write_products(out: str | os.PathLike[str], products: list[Product],
                   source: dict[str, Any]) -> dict[str, Path]:
    """Write every product into `out` (the output rule above) and formats.json with each
    file's sha256, what it holds, and `source` (what was converted). The manifest names each
    file before it is renamed into place (with the sha256 of the file it replaces), so a
    crash at any point leaves only files a later run may replace."""
    out = Path(out)
    names = [p.name for p in products]
    if len(set(names)) != len(names):
        raise ValueError("two products with one name")
    record = check_targets(out, names)
    out.mkdir(parents=True, exist_ok=True)
    files = dict(record.get("files", {}))
    about = dict(record.get("about", {}))
    written: dict[str, Path] = {}

    def manifest(replacing: dict[str, str]) -> Path:
        return atomic_write_json(out / MANIFEST, {
            "written_by": "smartflash convert", "source": source, "files": files,
            "about": about, **({"replacing": replacing} if replacing else {})})

    for product in products:
        target = out / product.name
        target.parent.mkdir(parents=True, exist_ok=True)
        temp, digest = _staged(target, product)
        previous = files.get(product.name)
        files[product.name] = digest
        about[product.name] = product.about
        try:
            manifest({product.name: previous} if previous else {})
            os.replace(temp, target)
        except BaseException:
            temp.unlink(missing_ok=True)
            raise
        written[product.name] = target
    for folder in {t.parent for t in written.values()}:
        fsync_folder(folder)
    written[MANIFEST] = manifest({})
    return written
