"""Results written aside and published only when complete.

A solve writes every file into a hidden sibling of its output folder (`.results.staging`,
which the stick export skips with every dot name). Only when the whole result stands are the
files moved into the output folder: the old result.json first goes (a folder without one holds
no result), each new file is renamed over its old namesake, result files of the old result
that the new one does not have are removed (an old depth.npy must not sit beside a new
result.json), and the new result.json comes last. Every staged file is already fsynced; the
folder is fsynced after the renames and again after result.json's, so after a power cut the
folder holds either the old result.json and its maps or the new ones, or none (issue 12: a
solve that ran out of disk left full-size robust maps beside an older preview's result.json).

A failed or cancelled solve only removes its staging folder: the previous results stay whole.
Sub-folders of the output folder (the appliance's `results/preview`) are left alone.
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

from smartflash.core.atomic import fsync_folder
from smartflash.pipeline.photometry.errors import SolveInputError

RESULT_JSON = "result.json"
# Every file name a solve writes (api.py); only these are removed as stale.
RESULT_FILES = frozenset({"normal.npy", "normal.png", "albedo.npy", "albedo.png",
                          "residual.npy", "inliers.npy", "residual.png", "inliers.png",
                          "lights.lp", "depth.npy", "mesh.ply", RESULT_JSON})


class SolveOutputError(SolveInputError):
    """The results could not be written (disk full, read-only, not a folder); the message
    names the output folder, and the previous results are kept."""

    prefix = "Solve output: "


def staging_folder(out: Path) -> Path:
    """The hidden sibling the results of `out` are written into first."""
    return out.parent / f".{out.name}.staging"


def open_staging(out: Path) -> Path:
    """A fresh, empty staging folder for `out` (one left by a killed solve is removed)."""
    staging = staging_folder(out)
    if os.path.lexists(out) and not out.is_dir():
        raise SolveOutputError(f"{out}: exists and is not a folder")
    discard(out)
    try:
        staging.mkdir(parents=True)
    except OSError as err:
        raise output_error(err, out) from err
    return staging


def discard(out: Path) -> None:
    """Remove the staging folder of `out`, if any."""
    staging = staging_folder(out)
    if staging.is_symlink():
        staging.unlink()
    elif staging.exists():
        shutil.rmtree(staging)


def publish(out: Path, files: dict[str, Path]) -> dict[str, Path]:
    """Move the complete staged result into `out` (result.json last); return the final paths
    of `files`."""
    staging = staging_folder(out)
    fsync_folder(staging)
    out.mkdir(parents=True, exist_ok=True)
    (out / RESULT_JSON).unlink(missing_ok=True)
    fsync_folder(out)
    names = {p.name for p in staging.iterdir()}
    for name in sorted(names - {RESULT_JSON}):
        os.replace(staging / name, out / name)
    for stale in RESULT_FILES - names:
        (out / stale).unlink(missing_ok=True)
    fsync_folder(out)
    if RESULT_JSON in names:
        os.replace(staging / RESULT_JSON, out / RESULT_JSON)
        fsync_folder(out)
    staging.rmdir()
    fsync_folder(out.parent)
    return {key: out / path.name if path.parent == staging else path
            for key, path in files.items()}


def output_error(err: OSError, out: Path) -> SolveOutputError:
    """An OS error while writing the results of `out`, named as what it is."""
    if err.errno == errno.ENOSPC:
        try:
            free = shutil.disk_usage(out.parent if not out.exists() else out).free
            left = f" ({free / 1e6:.0f} MB free)"
        except OSError:
            left = ""
        return SolveOutputError(f"{out}: disk full while writing the results{left}; the "
                                "previous results are kept: free some space",
                                oled="Disk full: results not written")
    return SolveOutputError(f"{out}: cannot write the results ({err.strerror or err}); the "
                            "previous results are kept")
