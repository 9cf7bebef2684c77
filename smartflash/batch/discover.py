"""Find the sessions to solve under some root folders.

A folder is a session when `smartflash solve` reads it (DESIGN.md "The solve command"):
- an appliance session: it holds `session.json` (core/session.py) of a capture (no `kind`, or
  `kind` "capture");
- the prototype's layout: it holds an image named by light index 0 (`0.jpg`, any case, any
  image type of load.py) — `read_folder` then checks the rest and reports what is missing.

Calibration captures are not sessions and are skipped with everything below them: a
`session.json` of another kind ("calibration-pose", "calibration-gains"), a folder under
`calibration-sessions/`, and prototype-layout pose folders (`pose-K`, `gains`; the layout of
`smartflash calibrate lights` and of the twin's calibration scenes). A session's own
sub-folders (results/, previews) are not searched, nor hidden folders, nor the batch's
output tree.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from smartflash.core.documents import load_json
from smartflash.pipeline.photometry.load import IMAGE_SUFFIXES

MANIFEST = "session.json"
CAPTURE_KINDS = (None, "capture")
CALIBRATION_FOLDER = "calibration-sessions"
_POSE = re.compile(r"^(pose-\d+|gains)$")


@dataclass(frozen=True)
class Found:
    """A session folder, the root it was found under and its layout ("session" or "plain")."""

    path: Path
    root: Path
    layout: str

    def out_dir(self, out: Path | None) -> Path:
        """Where its results go: its own results/, or results/ in the mirror of its place
        under `out` (OUT/<root's name>/<path below the root>/results)."""
        if out is None:
            return self.path / "results"
        return out / self.root.name / self.path.relative_to(self.root) / "results"


UNREADABLE = "unreadable"  # a manifest that does not parse: solved, so it fails in its row


def _kind(manifest: Path) -> object:
    """The manifest's `kind`; UNREADABLE for a broken one (bounded: core/documents.py), which
    is taken for a capture, so its solve fails and the report names it instead of the batch
    skipping it unseen (issue 27)."""
    try:
        data = load_json(manifest, ValueError, what="manifest")
    except ValueError:
        return UNREADABLE
    return data.get("kind") if isinstance(data, dict) else UNREADABLE


def _layout(folder: Path, names: list[str]) -> str | None:
    """"session", "plain", "calibration" (skip it and below) or None (search below)."""
    if MANIFEST in names:
        kind = _kind(folder / MANIFEST)
        return "session" if kind in CAPTURE_KINDS or kind == UNREADABLE else "calibration"
    if _POSE.match(folder.name):
        return "calibration"
    for name in names:
        stem, suffix = os.path.splitext(name)
        if stem == "0" and suffix.lower() in IMAGE_SUFFIXES and (folder / name).is_file():
            return "plain"
    return None


def find_sessions(roots: list[Path], exclude: Path | None = None) -> list[Found]:
    """Every session under `roots` (each root may itself be one), sorted by path, each once;
    nothing under `exclude` (the output tree). Symbolic links to folders are not followed."""
    found: dict[Path, Found] = {}
    skip = exclude.resolve() if exclude is not None else None
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            raise NotADirectoryError(f"{root}: not a folder")
        for folder, dirs, files in os.walk(root):
            here = Path(folder)
            layout = _layout(here, files)
            if layout in ("session", "plain"):
                key = here.resolve()
                found.setdefault(key, Found(here, root, layout))
            if layout is not None or here.name == CALIBRATION_FOLDER:
                dirs[:] = []
                continue
            dirs[:] = sorted(d for d in dirs if not d.startswith(".")
                             and (skip is None or (here / d).resolve() != skip))
    return sorted(found.values(), key=lambda f: str(f.path))
