"""Results written aside and published only when complete, into a folder the solve owns.

The output rule (core/outpath.py, DESIGN.md "Writing") for a solve:
- the output folder is the solve's where it created it, where it is empty, or where every
  file under a result name (RESULT_FILES) is one a solve wrote there: the folder's record
  (outpath.WRITTEN) lists the names and sizes each publish wrote, and a folder with no record
  is adopted only where it holds nothing but a solve's files and its result.json is a
  solve's (results written before records were kept). Anything else under a result name
  (a person's mesh.ply) refuses the solve in one line before any work, and nothing in the
  folder changes;
- a session's results/ that leads out of the session (a symlink) is refused; an `--out` that
  is a symlink or a mount point is written at its target;
- every file is written into a hidden staging folder inside the output folder's real path
  (`.smartflash.staging`), so it lies on the target's own file system: `--out` at a USB disk's
  mount point, or a symlink to one, never renames across devices (issue 27: "Invalid
  cross-device link" after the old result.json was gone). The staging name has a fixed
  length, so an output folder's name may have any legal length.

Only when the whole result stands are the files moved into the output folder: the old
result's files (only those the record says a solve wrote) go aside into a hidden folder
(`.smartflash.previous`), result.json first, so the folder holds no result while the new
files are renamed in, result.json last; then the old files aside are deleted (an old
depth.npy must not sit beside a new result.json). Every check that can refuse (ownership,
the same file system) runs before anything moves, and a rename that fails puts the old
result back, so "the previous results are kept" is then true. Every staged file is already
fsynced and the folder is fsynced after the files go aside and before and after the new
result.json, so after a power cut the folder holds either the old result.json and its maps
or the new ones, or none (issue 12); a kill in between leaves the old result aside, removed
by the next publish. The record is rewritten before the renames to accept the old and new
sizes, and after them to the new, so a kill at any point leaves the files the solve's.

A failed or cancelled solve only removes its staging folder (and the output folder, when the
solve created it and it is empty): the previous results stay whole. Sub-folders of the output
folder (the appliance's `results/preview`, `viewer/`) are left alone.
"""

from __future__ import annotations

import errno
import logging
import os
import shutil
import stat
from pathlib import Path

from smartflash.core import outpath
from smartflash.core.atomic import fsync_folder
from smartflash.pipeline.photometry.errors import SolveInputError

log = logging.getLogger(__name__)

RESULT_JSON = "result.json"
# Every file name a solve writes (api.py, export.py); only these are ever replaced or removed.
RESULT_FILES = frozenset({"normal.npy", "normal.png", "albedo.npy", "albedo.png",
                          "residual.npy", "inliers.npy", "residual.png", "inliers.png",
                          "lights.lp", "depth.npy", "depth.png", "mesh.ply", "materials.png",
                          RESULT_JSON})
STAGING = ".smartflash.staging"
PREVIOUS = ".smartflash.previous"   # the old result, moved aside while the new one goes in
CREATED = ".created"       # in the staging folder: the solve made the output folder


class SolveOutputError(SolveInputError):
    """The results could not be written (disk full, read-only, not a folder, not the
    solve's); the message names the output folder and says what became of the previous
    results."""

    prefix = "Solve output: "


def staging_folder(out: Path) -> Path:
    """The hidden folder the results of `out` are written into first: inside the output
    folder's real path, so on its file system."""
    return Path(os.path.realpath(out)) / STAGING


SUBFOLDERS = frozenset({"preview", "viewer", "formats"})  # a results folder's own sub-folders


def final_folder(folder: Path) -> Path:
    """The folder the files written into `folder` end up in: a staging folder's output
    folder (names relative to it, as in lights.lp, stay right), any other folder itself."""
    return folder.parent if folder.name == STAGING else folder


def is_solve_result(folder: Path) -> bool:
    """True when `folder` is a results folder solved before records were kept: it holds
    only a solve's own files (result names, preview/, viewer/, hidden names) and its
    result.json is a solve's record (an object naming its method and images)."""
    try:
        with os.scandir(folder) as entries:
            if not all(e.name in RESULT_FILES or e.name in SUBFOLDERS or e.name.startswith(".")
                       for e in entries):
                return False
    except OSError:
        return False
    data = outpath.small_json(folder / RESULT_JSON, 64 << 20)
    return (isinstance(data, dict) and isinstance(data.get("method"), str)
            and isinstance(data.get("images"), list))


def _is_leftover(staging: Path) -> bool:
    """True when `staging` is a real folder a killed solve left: only regular files, each
    under a result name, a hidden temporary name or the marker."""
    try:
        if not stat.S_ISDIR(os.lstat(staging).st_mode):
            return False
        with os.scandir(staging) as entries:
            return all(e.is_file(follow_symlinks=False)
                       and (e.name in RESULT_FILES or e.name.startswith("."))
                       for e in entries)
    except OSError:
        return False


def check_output(out: Path, input_folder: Path | None = None) -> Path:
    """The real folder a solve of `input_folder` writes `out` into, or a one-line
    SolveOutputError; nothing is changed. Run before the work, and again at publish."""
    if input_folder is not None and outpath.lexically_inside(out, input_folder) \
            and not outpath.is_inside(out, input_folder):
        raise SolveOutputError(f"{out}: leads out of {input_folder} (to "
                               f"{os.path.realpath(out)}); a session's results stay in the "
                               "session: remove the link or give --out")
    outpath.check_output_folder(out, SolveOutputError)
    real = Path(os.path.realpath(out))
    if not real.is_dir():
        return real
    foreign = outpath.foreign_files(real, RESULT_FILES, is_solve_result)
    if foreign:
        shown = ", ".join(foreign[:4]) + (", ..." if len(foreign) > 4 else "")
        raise SolveOutputError(f"{out}: holds {shown}, which no solve wrote there; nothing was "
                               "changed: give --out a new or empty folder")
    for hidden in (real / STAGING, real / PREVIOUS):
        if os.path.lexists(hidden) and not _is_leftover(hidden):
            raise SolveOutputError(f"{hidden}: exists and is not a solve's own folder; "
                                   "nothing was changed: remove it or give --out another "
                                   "folder")
    return real


def open_staging(out: Path, input_folder: Path | None = None) -> Path:
    """A fresh, empty staging folder for `out` on `out`'s file system (one left by a killed
    solve is removed); the output folder is made where missing."""
    real = check_output(out, input_folder)
    created = not real.exists()
    try:
        real.mkdir(parents=True, exist_ok=True)
        staging = real / STAGING
        if os.path.lexists(staging):
            shutil.rmtree(staging)
        staging.mkdir()
        if created:
            (staging / CREATED).touch()
    except OSError as err:
        raise output_error(err, out) from err
    if not outpath.same_device(staging, real):
        discard(out)
        raise SolveOutputError(f"{staging}: is on another file system than {out}; nothing "
                               "was changed: remove it")
    return staging


def discard(out: Path) -> None:
    """Remove the staging folder of `out`, if any, and the output folder where the solve
    made it and it stayed empty."""
    staging = staging_folder(out)
    if not _is_leftover(staging):
        return
    created = (staging / CREATED).exists()
    shutil.rmtree(staging)
    if created:
        try:
            staging.parent.rmdir()
        except OSError:
            pass  # not empty: someone put a file there meanwhile


def publish(out: Path, files: dict[str, Path]) -> dict[str, Path]:
    """Move the complete staged result into `out` (result.json last); return the final paths
    of `files`. SolveOutputError (the staging folder removed) when `out` is no longer the
    solve's or a file cannot be moved."""
    real = check_output(out)
    staging = real / STAGING
    try:
        fsync_folder(staging)
        names = {p.name for p in staging.iterdir()} - {CREATED}
        foreign = outpath.foreign_files(real, names, is_solve_result)
        if foreign:
            raise SolveOutputError(f"{out}: holds {foreign[0]}, which no solve wrote there; "
                                   "nothing was changed: give --out a new or empty folder")
        old = outpath.owned_files(real, RESULT_FILES | names, is_solve_result)
        new = {name: os.lstat(staging / name).st_size for name in names}
        merged = {name: [size] for name, size in old.items()}
        for name, size in new.items():
            merged.setdefault(name, []).append(size)
        outpath.record_written(real, merged)
    except SolveOutputError:
        discard(out)
        raise
    except OSError as err:
        discard(out)
        raise output_error(err, out) from err
    previous = real / PREVIOUS
    aside: list[str] = []
    moved: list[str] = []
    try:
        if os.path.lexists(previous):     # left by a killed publish (check_output: ours)
            shutil.rmtree(previous)
        previous.mkdir()
        # The old result goes aside, result.json first: from here the folder holds no result
        # until the new result.json is in; nothing of the old one is deleted before that.
        for name in sorted(old, key=lambda n: n != RESULT_JSON):
            os.replace(real / name, previous / name)
            aside.append(name)
        fsync_folder(previous)
        fsync_folder(real)
        for name in sorted(names, key=lambda n: n == RESULT_JSON):   # result.json last
            if name == RESULT_JSON:
                fsync_folder(real)
            os.replace(staging / name, real / name)
            moved.append(name)
        fsync_folder(real)
    except OSError as err:
        kept = _roll_back(real, previous, moved, aside, old)
        discard(out)
        raise output_error(err, out, replaced=not kept) from err
    try:  # the new result stands: the old one, aside, goes (only files a solve wrote)
        shutil.rmtree(previous)
        outpath.record_written(real, {name: [size] for name, size in new.items()})
        (staging / CREATED).unlink(missing_ok=True)
        staging.rmdir()
        fsync_folder(real)
    except OSError as err:
        log.warning("%s: the new results are in place; tidying up failed: %s", out, err)
    return {key: out / path.name if path.parent == staging else path
            for key, path in files.items()}


def _roll_back(real: Path, previous: Path, moved: list[str], aside: list[str],
               old: dict[str, int]) -> bool:
    """Put the old result back after a failed publish (result.json last); True when it
    stands again as it was."""
    try:
        for name in sorted(moved, key=lambda n: n != RESULT_JSON):   # result.json first
            (real / name).unlink(missing_ok=True)
        for name in sorted(aside, key=lambda n: n == RESULT_JSON):
            os.replace(previous / name, real / name)
        previous.rmdir()
        fsync_folder(real)
        outpath.record_written(real, {name: [size] for name, size in old.items()})
    except OSError as err:
        log.error("%s: the previous results could not be put back: %s", real, err)
        return False
    return True


def output_error(err: OSError, out: Path, replaced: bool = False) -> SolveOutputError:
    """An OS error while writing the results of `out`, named as what it is; it says what
    became of the previous results as it is (`replaced`: the error came while the new files
    were moved in and the old ones, moved aside, could not be put back)."""
    real = Path(os.path.realpath(out))
    if replaced:
        fate = (f"the new results are incomplete and the previous ones could not be put "
                f"back: they are in {real / PREVIOUS}")
    elif (real / RESULT_JSON).is_file():
        fate = "the previous results are kept"
    else:
        fate = "no results were written"
    if err.errno == errno.ENOSPC:
        try:
            free = shutil.disk_usage(real if real.exists() else real.parent).free
            left = f" ({free / 1e6:.0f} MB free)"
        except OSError:
            left = ""
        return SolveOutputError(f"{out}: disk full while writing the results{left}; {fate}: "
                                "free some space", oled="Disk full: results not written")
    return SolveOutputError(f"{out}: cannot write the results ({err.strerror or err}); {fate}")
