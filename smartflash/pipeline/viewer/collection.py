"""The collection page: one static index.html listing every session in a folder (the stick's
`smartflash/`), newest first, each with its thumbnail, time, quality figures and a link to
its viewer.

The list is read from the folder itself (every sub-folder holding a session.json), so it shows
exactly the sessions that are there, whoever exported them. Symlinks are never followed.
Every string from a session is HTML-escaped; the page has no script and loads only the
sessions' own thumbnails (an <img> may show a sibling file from file://; only reading its
pixels is refused).
"""

from __future__ import annotations

import html
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from smartflash.core.documents import OBJECT, Schema, load_json
from smartflash.core.errors import PipelineError
from smartflash.pipeline.photometry.result_doc import RESULT_SCHEMA
from smartflash.pipeline.viewer.page import THUMB_FILE, VIEWER_DIR

COLLECTION_FILE = "index.html"
MANIFEST = "session.json"


@dataclass
class Entry:
    """One session as the collection shows it; `back`: the page's path from the viewer's
    folder where it is not the stick's ../../../index.html (a batch's collection page)."""

    name: str
    created: str
    camera: str
    result: dict[str, Any] | None
    viewer: bool
    thumb: bool
    back: str | None = None


class Unreadable(PipelineError, ValueError):
    """A session's document that cannot be shown: the message says why."""

    fix = "Copy that session again, or move it off the stick"


def _json(path: Path, schema: Schema = OBJECT) -> dict[str, Any] | None:
    """The object in `path`, None where it is missing; Unreadable where it is anything else:
    a stick's sessions may be anyone's (a symlink, a FIFO, a huge file, nesting deep enough to
    exhaust a parser, wrong types), read bounded and checked by core/documents.py."""
    if path.is_symlink():
        raise Unreadable(f"{path.name} is a symbolic link")
    if not os.path.lexists(path):
        return None
    try:
        data = load_json(path, Unreadable, schema)
    except Unreadable as err:  # named by the file alone: the page and the OLED are narrow
        raise Unreadable(str(err).replace(str(path), path.name, 1)) from None
    if not isinstance(data, dict):
        raise Unreadable(f"{path.name} is not a JSON object")
    return data


def _regular(path: Path) -> bool:
    return path.is_file() and not path.is_symlink()


def scan_sessions(folder: Path, unreadable: dict[str, str] | None = None) -> list[Entry]:
    """The sessions in `folder` (sub-folders with a session.json), newest first. A session
    whose session.json or result.json cannot be read or has the wrong types is left out and,
    where `unreadable` is given, named there with the reason."""
    entries = []
    try:
        listing = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError:
        return []
    for item in listing:
        if item.name.startswith(".") or not item.is_dir(follow_symlinks=False):
            continue
        session = Path(item.path)
        results = session / "results"
        try:
            manifest = _json(session / MANIFEST)
            if manifest is None:
                continue
            result = _json(results / "result.json", RESULT_SCHEMA)
        except Unreadable as err:
            if unreadable is not None:
                unreadable[item.name] = str(err)
            continue
        viewer = results / VIEWER_DIR
        camera = manifest.get("camera") if isinstance(manifest.get("camera"), dict) else {}
        entries.append(Entry(name=item.name, created=str(manifest.get("created") or ""),
                             camera=str(camera.get("model") or ""),
                             result=result,
                             viewer=_regular(viewer / "index.html"),
                             thumb=_regular(viewer / THUMB_FILE)))
    entries.sort(key=lambda e: (e.created, e.name), reverse=True)
    return entries


def _figures(result: dict[str, Any] | None) -> str:
    if result is None:
        return "not solved"
    parts = [str(result.get("method", "?"))]
    trust = result.get("trust")
    if isinstance(trust, dict) and trust.get("grade"):
        parts.insert(0, f"trust {trust['grade']}" + ("" if trust.get("calibrated", True)
                                                     else ", uncalibrated"))
    masked, solved = result.get("mask_pixels"), result.get("solved_pixels")
    if masked:
        parts.append(f"coverage {100.0 * (solved or 0) / masked:.1f}\u00a0%")
    if result.get("flagged_share") is not None:
        parts.append(f"saturated or dark {100.0 * result['flagged_share']:.1f}\u00a0%")
    near = result.get("near")
    if isinstance(near, dict) and near.get("distance_mm") is not None:
        parts.append(f"distance {float(near['distance_mm']):.1f} mm")
    if result.get("width"):
        parts.append(f"{result['width']}\u00d7{result.get('height')}")
    return " \u00b7 ".join(parts)


STYLE = """body{margin:0;padding:14px 20px;background:#16181c;color:#e6e6e6;
font:14px/1.4 system-ui,sans-serif}h1{font-size:20px;margin:0 0 4px}p{color:#9aa0a8;margin:0 0 12px}
a{color:#f0b429}ul{list-style:none;padding:0;display:flex;flex-wrap:wrap;gap:14px}
li{background:#1f2228;border-radius:6px;padding:8px;width:276px}
li img,li .none{display:block;width:256px;height:171px;object-fit:contain;background:#000}
li .none{display:flex;align-items:center;justify-content:center;color:#9aa0a8}
li b{display:block;margin-top:6px}li span{display:block;color:#9aa0a8;font-size:12px}"""


def collection_html(entries: list[Entry]) -> bytes:
    """The page for `entries` (already in the order to show)."""
    items = []
    for e in entries:
        base = quote(e.name)
        query = "?from=collection" + (f"&back={quote(e.back)}" if e.back else "")
        href = (f"{base}/results/{VIEWER_DIR}/index.html{query}" if e.viewer
                else f"{base}/")
        picture = (f'<img src="{base}/results/{VIEWER_DIR}/{THUMB_FILE}" alt="">' if e.thumb
                   else '<div class="none">no picture</div>')
        when = e.created.replace("T", " ")[:19]
        items.append(f'<li class="session" data-session="{html.escape(e.name)}">'
                     f'<a href="{html.escape(href)}">{picture}<b>{html.escape(e.name)}</b></a>'
                     f'<span class="time">{html.escape(when)}</span>'
                     f'<span class="quality">{html.escape(_figures(e.result))}</span>'
                     f'<span>{html.escape(e.camera)}</span></li>')
    count = f"{len(entries)} session{'s' if len(entries) != 1 else ''}, newest first"
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            "<title>Smart Flash sessions</title><link rel=\"icon\" href=\"data:,\">"
            f"<style>{STYLE}</style></head><body><h1>Smart Flash sessions</h1>"
            f"<p>{count}. Open one to relight it.</p><ul>{''.join(items)}</ul>"
            "</body></html>\n")
    return page.encode("utf-8")


def collection_page(folder: Path) -> bytes:
    """The collection page of the sessions now in `folder`."""
    return collection_html(scan_sessions(folder))
