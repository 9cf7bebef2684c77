"""`--viewer`: a collection page over a batch's results, beside its report.

Each solved session gets its viewer page (pipeline/viewer/page.py, written by the task on its
worker: job.py); this page lists them with the collection page of the stick
(pipeline/viewer/collection.py: thumbnail, time, quality figures, link to each viewer),
newest first. Entries are named by their path from the page's folder to the folder holding
their results/ (the session, or its mirror under --out), so the links work from file://, and
each viewer's "all sessions" link is pointed back at this page.
Sessions that failed have no result and are left out (the report names them).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from smartflash.batch.job import FAILED
from smartflash.core.atomic import atomic_write_bytes
from smartflash.core.documents import OBJECT, Schema, load_json
from smartflash.pipeline.photometry.result_doc import RESULT_SCHEMA
from smartflash.pipeline.viewer.collection import Entry, collection_html
from smartflash.pipeline.viewer.page import THUMB_FILE, VIEWER_DIR

PAGE = "collection.html"


def _json(path: Path, schema: Schema = OBJECT) -> dict[str, Any]:
    """The object in `path`, bounded and matching `schema` (core/documents.py); {} where it
    is missing, unreadable or does not match."""
    try:
        data = load_json(path, ValueError, schema)
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}


def entry(row: dict[str, Any], page_dir: Path) -> Entry:
    """The collection's entry for one report row of a solved session."""
    results = Path(row["out"])
    manifest = _json(Path(row["session"]) / "session.json")
    camera = manifest.get("camera") if isinstance(manifest.get("camera"), dict) else {}
    viewer = results / VIEWER_DIR
    return Entry(name=Path(os.path.relpath(results.parent, page_dir)).as_posix(),
                 created=str(manifest.get("created") or ""),
                 camera=str(camera.get("model") or ""),
                 result=_json(results / "result.json", RESULT_SCHEMA) or None,
                 viewer=(viewer / "index.html").is_file(),
                 thumb=(viewer / THUMB_FILE).is_file(),
                 back=Path(os.path.relpath(page_dir / PAGE, viewer)).as_posix())


def write_collection(page_dir: Path, rows: list[dict[str, Any]]) -> Path:
    """page_dir/collection.html over the rows' results, written atomically."""
    entries = [entry(row, page_dir) for row in rows if row["status"] != FAILED]
    entries.sort(key=lambda e: (e.created, e.name), reverse=True)
    return atomic_write_bytes(page_dir / PAGE, collection_html(entries))
