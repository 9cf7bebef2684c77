"""Write a session's viewer: `results/viewer/` with index.html, viewer.js, viewer.css, the
generated data.js and thumb.jpg (the collection page's picture).

data.js sets `window.SMARTFLASH_VIEWER` to everything the page shows: the maps (normal as
RGBA PNG, albedo, shaded depth, residual and coverage) and the captured frames as data URIs,
the light directions, the LED positions with their uncertainty from the calibration, the
quality figures and the session's metadata. A page opened from file:// may show sibling
images but not read their pixels (each file is its own origin), and relighting needs the
pixels: data URIs are same-origin. The pictures are reduced to `long_side` pixels (2048 by
default), the overview the page opens on; a larger result also gets full-resolution JPEG
tiles (tiles.py) that the page loads as one zooms in, so an 18 MP session stays within its
15 MB. data.js also carries what measuring needs (the depth on a grid, the calibration's
scale at the result's pixels) and links to the result's own full-size files. The solve
hands its maps over already reduced, with its full-size normals for the tiles (reduced.py,
`solve_folder(..., viewer_side=...)`), so writing the viewer right after a solve decodes
only albedo.png again (for the tiles).
Strings from the session reach the page as JSON and are shown as text, never as markup.
"""

from __future__ import annotations

import html
import json
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import quote

import cv2
import numpy as np

from smartflash.core.atomic import atomic_write_bytes
from smartflash.core.outpath import check_subfolder
from smartflash.core.rigfile import RigFileError, load_rig
from smartflash.core.session import SessionError, read_manifest
from smartflash.pipeline.photometry.load import JPEG_SUFFIXES, RAW_SUFFIXES, SENSOR_ROWS
from smartflash.pipeline.photometry.quality import quality_figures
from smartflash.pipeline.photometry.result_doc import read_result
from smartflash.pipeline.viewer import maps
from smartflash.pipeline.viewer.reduced import Reduced, ViewerError, from_files, guarded_imread
from smartflash.pipeline.viewer.tiles import TILE_SIZE, write_tiles

VIEWER_DIR = "viewer"
DATA_FILE = "data.js"
THUMB_FILE = "thumb.jpg"
STATIC_FILES = ("index.html", "viewer.js", "viewer.css")
DEFAULT_LONG_SIDE = 2048
THUMB_LONG_SIDE = 256      # the collection page
BROWSER_PICTURES = (".jpg", ".jpeg", ".png")   # frames the strip may link to (never a RAW)
THUMB_LIGHT = np.array([-0.35, 0.45, 0.82]) / np.linalg.norm([-0.35, 0.45, 0.82])


@dataclass
class ViewerFiles:
    """What was written: the folder, its files, their total size and the time it took."""

    folder: Path
    files: list[Path]
    bytes: int
    seconds: float


def write_viewer(results_dir: str | Path, session_dir: str | Path | None = None,
                 calibration: str | Path | None = None,
                 long_side: int = DEFAULT_LONG_SIDE, reduced: Reduced | None = None,
                 tile_size: int = TILE_SIZE) -> ViewerFiles:
    """Write `results_dir/viewer/` for the result in `results_dir` (result.json and the maps
    `smartflash solve` writes) of the capture in `session_dir` (default: the folder holding
    `results_dir`). `calibration` is the rig or calibration file the LEDs were taken from
    (default: the one a near-light solve names). `reduced`: the result as the solve
    reduced it in memory (SolveResult.viewer); without it the result files are read. A
    result larger than the page's pictures also gets its full-resolution tiles (tiles.py,
    `tile_size` square), which the page loads as one zooms in."""
    t0 = time.perf_counter()
    results = Path(results_dir)
    meta = _read_json(results / "result.json", "solve the session first")
    session = Path(session_dir) if session_dir is not None else results.parent
    if calibration is None and meta.get("method") == "near":
        calibration = meta.get("lights_source")
    with ThreadPoolExecutor(max_workers=2) as pool:
        frames = pool.submit(_frames, session, meta, results / VIEWER_DIR,
                             reduced.frames if reduced is not None else {})
        small = reduced if reduced is not None else from_files(results, meta, long_side)
        if small.full != (meta.get("width"), meta.get("height")):
            raise ViewerError(f"{results / 'result.json'}: not the {small.full[0]}x"
                              f"{small.full[1]} result the maps were reduced from")
        pictures, thumb, legends = _pictures(small, meta, calibration)
        folder = check_subfolder(results / VIEWER_DIR, ViewerError)  # the output rule
        folder.mkdir(parents=True, exist_ok=True)
        tiles = write_tiles(results, folder, small.full, tile_size, normal=small.full_normal,
                            inliers=small.full_inliers) \
            if max(small.full) > max(small.size) else None
        small.full_normal = small.full_inliers = None   # 200 MB at 18 MP: not kept
        data = {"version": 2, "session": _session_info(session, meta),
                "size": [int(v) for v in small.size],
                "full_size": [meta.get("width"), meta.get("height")],
                "maps": pictures, "legends": legends, "lights": meta.get("lights", []),
                "leds": _leds(calibration, meta), "quality": quality(results, meta, legends),
                "frames": frames.result(), "tiles": tiles.info if tiles else None,
                "scale": measure_scale(meta, calibration, small.depth_sample),
                "depth_grid": _depth_grid(small), "downloads": downloads(results),
                "trust": meta.get("trust")}
    script = ("window.SMARTFLASH_VIEWER = " + json.dumps(data, separators=(",", ":"))
              + ";\n").encode("utf-8")
    written = [atomic_write_bytes(folder / THUMB_FILE, thumb),
               atomic_write_bytes(folder / DATA_FILE, script), *(tiles.files if tiles else [])]
    static = resources.files("smartflash.pipeline.viewer").joinpath("static")
    for name in STATIC_FILES:
        body = static.joinpath(name).read_bytes()
        if name == "index.html":
            body = body.replace(TRUST_SLOT, trust_banner(meta.get("trust")))
        written.append(atomic_write_bytes(folder / name, body))
    size = sum(path.stat().st_size for path in written)
    return ViewerFiles(folder, written, size, time.perf_counter() - t0)


TRUST_SLOT = b'<p id="trust" hidden></p>'
TRUST_COLOURS = {"good": "#1f4d2b", "fair": "#5c4a12", "poor": "#6b1d1d"}


def trust_banner(trust: dict[str, Any] | None) -> bytes:
    """The banner over the viewer: the result's trust grade and its reasons
    (pipeline/photometry/trust.py), filled in here so that it needs no script."""
    if not isinstance(trust, dict) or trust.get("grade") not in TRUST_COLOURS:
        return TRUST_SLOT
    grade = str(trust["grade"])
    reasons = [str(r) for r in trust.get("reasons") or []]
    if not trust.get("calibrated") and "uncalibrated" not in reasons:
        reasons.insert(0, "uncalibrated")
    text = f"Trust: {grade}" + (f" \u2014 {', '.join(reasons)}" if reasons else "")
    if "uncalibrated" in reasons:
        text += ". Solved with the nominal LED positions: the shape is only approximate."
    style = (f"background:{TRUST_COLOURS[grade]};color:#fff;padding:6px 10px;"
             "border-radius:4px;margin:6px 0")
    return (f'<p id="trust" class="trust trust-{grade}" data-grade="{grade}" '
            f'style="{style}">{html.escape(text)}</p>').encode()


def _read_json(path: Path, hint: str) -> dict[str, Any]:
    """result.json, bounded and checked (photometry/result_doc.py)."""
    if not os.path.lexists(path):
        raise ViewerError(f"{path}: not found; {hint}")
    return read_result(path, ViewerError)


def _pictures(small: Reduced, meta: dict[str, Any], calibration
              ) -> tuple[dict[str, Any], bytes, dict[str, Any]]:
    """The pictures as data URIs, the thumbnail JPEG and the legends' ranges, made from the
    reduced result and encoded on two threads (OpenCV and zlib release the GIL)."""
    share = small.share
    keep = share >= 0.5
    top = len(meta.get("images", [])) or small.top_inliers
    legends: dict[str, Any] = {"coverage": {"top": top}}
    jobs: dict[str, Any] = {
        "normal": lambda: maps.reduce_normal(small.normal, share),
        "coverage": lambda: maps.colour_map(small.coverage, np.ones(share.shape, bool), top)}
    if small.residual is not None and small.residual_sample is not None \
            and small.residual_sample.size:
        median, p90, high = np.percentile(small.residual_sample, [50, 90, 99])
        legends["residual"] = {"top": float(high), "median": float(median), "p90": float(p90)}
        jobs["residual"] = lambda: maps.colour_map(small.residual, keep, float(high),
                                                   cv2.COLORMAP_INFERNO)
    if small.depth is not None:
        spacing = _depth_spacing(meta, calibration, small.depth_sample,
                                 small.full[0] / small.size[0])
        jobs["depth"] = lambda: maps.shaded_depth(small.depth, share, spacing)
        legends["depth"] = {"units": meta.get("depth_units", "")}
    with ThreadPoolExecutor(max_workers=2) as pool:
        pictures = dict(zip(jobs, pool.map(lambda job: job(), jobs.values()), strict=True))
        pictures["albedo"] = small.albedo
        uris = dict(zip(pictures, pool.map(_uri, pictures.items()), strict=True))
    thumb_size = maps.viewer_size(small.size[0], small.size[1], THUMB_LONG_SIDE)
    thumb = maps.relight(cv2.resize(pictures["normal"], thumb_size,
                                    interpolation=cv2.INTER_NEAREST),
                         maps.reduce_srgb(pictures["albedo"], thumb_size), THUMB_LIGHT)
    return uris, maps.encode(thumb, "jpg", 85), legends


# The normals stay lossless (the page computes with them); the other maps are for the eye.
ENCODING = {"normal": ("png", 0), "albedo": ("jpg", 92)}
OTHER_MAPS = ("jpg", 88)


def _uri(item: tuple[str, np.ndarray]) -> str:
    kind, quality = ENCODING.get(item[0], OTHER_MAPS)
    return maps.data_uri(maps.encode(item[1], kind, quality), kind)


def _depth_spacing(meta: dict[str, Any], calibration, sample: np.ndarray | None,
                   reduction: float) -> float:
    """One viewer pixel's width in the depth's units: full-resolution pixel widths for the
    distant-light methods; mm at the median depth for near (z / fx, fx from the calibration
    scaled to these images), or, without it, as if the field of view were 50 degrees."""
    scale = float(meta.get("preview_scale") or 1)
    if meta.get("method") != "near":
        return reduction * scale
    full_width = float(meta.get("width") or 0) * scale
    fx = full_width / (2 * math.tan(math.radians(25)))
    try:
        rig = load_rig(calibration) if calibration else None
    except RigFileError:
        rig = None
    if rig is not None:
        image_size = rig.extra.get("image_size")
        ratio = full_width / image_size[0] if isinstance(image_size, list) and image_size \
            else 1.0
        fx = float(rig.K[0][0]) * ratio
    z = float(np.median(sample)) if sample is not None and sample.size else 1.0
    return z / fx * reduction * scale


def _frame_picture(path: Path) -> np.ndarray | None:
    """A small sRGB picture of one captured frame (JPEG decoded at 1/2-1/8 by libjpeg's
    DCT scaling; 16-bit PNG/TIFF are linear and get the sRGB curve), None if unreadable."""
    if path.suffix.lower() in JPEG_SUFFIXES:
        width = _jpeg_width(path)
        flag = cv2.IMREAD_COLOR
        for factor, reduced in ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4),
                                (2, cv2.IMREAD_REDUCED_COLOR_2)):
            if width and width / factor >= maps.FRAME_LONG_SIDE:
                flag = reduced
                break
        image = guarded_imread(path, flag | SENSOR_ROWS)
    else:
        image = guarded_imread(path, cv2.IMREAD_UNCHANGED)
        if image is not None and image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        if image is not None and image.ndim == 3 and image.shape[2] == 4:
            image = image[..., :3]
    if image is None or image.dtype not in (np.uint8, np.uint16):
        return None
    size = maps.viewer_size(image.shape[1], image.shape[0], maps.FRAME_LONG_SIDE)
    if image.dtype == np.uint16:   # linear: average, then the sRGB curve
        small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        return maps.linear_to_srgb8(small.astype(np.float32) / 65535.0)
    return maps.reduce_srgb(image, size)


def _jpeg_width(path: Path) -> int | None:
    """Image width from the JPEG's start-of-frame marker (ITU T.81 B.2.2), without decoding."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(1 << 16)
    except OSError:
        return None
    i = 2
    while i + 9 < len(head):
        if head[i] != 0xFF:
            return None
        marker = head[i + 1]
        length = int.from_bytes(head[i + 2:i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return int.from_bytes(head[i + 7:i + 9], "big")
        i += 2 + length
    return None


def _frames(session: Path, meta: dict[str, Any], viewer: Path,
            given: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """The ambient frame and one frame per light: name, LED, direction, picture (from
    `given`, the pictures the solve's decode made, else decoded from the file), link."""
    lights = meta.get("lights") or []
    leds = meta.get("leds") or []
    entries = []
    if meta.get("ambient"):
        entries.append((meta["ambient"], None, None))
    for k, name in enumerate(meta.get("images", [])):
        entries.append((name, leds[k] if k < len(leds) else k,
                        lights[k] if k < len(lights) else None))
    out = []
    for name, led, light in entries:
        path = session / name
        # a RAW frame is shown by the camera's JPEG of the same exposure where there is one
        shown = next((p for p in (path.with_suffix(".jpg"), path.with_suffix(".JPG"))
                      if path.suffix.lower() in RAW_SUFFIXES and p.is_file()), path)
        picture = given.get(name) if name in given else \
            _frame_picture(shown) if shown.is_file() else None
        out.append({"name": name, "led": led, "light": light,
                    "href": Path(_relative(shown, viewer)).as_posix()
                    if shown.suffix.lower() in BROWSER_PICTURES and shown.is_file() else None,
                    "uri": None if picture is None
                    else maps.data_uri(maps.encode(picture, "jpg", 80), "jpg")})
    return out


def _relative(path: Path, folder: Path) -> str:
    return os.path.relpath(path.resolve(), folder.resolve())


def _leds(calibration, meta: dict[str, Any]) -> dict[str, Any]:
    """The LEDs as calibrated (positions in mm, camera frame, 1-sigma per axis, gains), or
    only the directions the solve used when there is no calibration file."""
    if calibration:
        try:
            rig = load_rig(calibration)
        except RigFileError as err:
            return {"kind": "directions", "source": str(meta.get("lights_source", "")),
                    "note": str(err)}
        return {"kind": "positions", "source": Path(calibration).name,
                "date": rig.extra.get("date", ""),
                "gains_measured": rig.extra.get("gains_measured"),
                "positions_mm": rig.positions_mm.round(3).tolist(),
                "uncertainty_mm": [led.extra.get("uncertainty_mm") for led in rig.leds],
                "residual_px": [led.extra.get("residual_px") for led in rig.leds],
                "gains": rig.gains.round(4).tolist()}
    return {"kind": "directions", "source": Path(str(meta.get("lights_source", ""))).name}


def quality(results: Path, meta: dict[str, Any], legends: dict[str, Any]) -> dict[str, Any]:
    """The figures that say whether the capture was good: coverage and median residual as
    the OLED shows them (photometry/quality.py), the residual's 90th percentile, the fitted
    distance, the share of saturated or dark samples and the lights' spread."""
    figures = quality_figures(results, meta)
    near = meta.get("near") or {}
    return {"method": meta.get("method"), "coverage": figures["coverage"],
            "solved_pixels": int(meta.get("solved_pixels") or 0),
            "mask_pixels": int(meta.get("mask_pixels") or 0),
            "residual_median": figures["residual"],
            "residual_p90": legends.get("residual", {}).get("p90"),
            "distance_mm": near.get("distance_mm"), "distance_converged": near.get("converged"),
            "flagged_share": meta.get("flagged_share"),
            "flagged_share_per_image": meta.get("flagged_share_per_image"),
            "light_condition_number": meta.get("light_condition_number"),
            "preview_scale": meta.get("preview_scale")}


def _session_info(session: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Name, time, camera and exposure from session.json (a prototype folder has none)."""
    try:
        manifest = read_manifest(session)
    except SessionError:
        manifest = {}
    camera = manifest.get("camera") or {}
    return {"name": manifest.get("session") or session.name,
            "created": manifest.get("created"), "status": manifest.get("status"),
            "software": manifest.get("software"), "camera": camera,
            "solved": meta.get("timings", {}),
            "mask": Path(str(meta.get("mask"))).name if meta.get("mask") else None,
            "lights_source": Path(str(meta.get("lights_source", ""))).name,
            "depth_units": meta.get("depth_units")}


def _depth_grid(small: Reduced) -> dict[str, Any] | None:
    """The depth the page measures profiles on (maps.depth_grid) as a lossless PNG."""
    if small.depth is None:
        return None
    picture, offset, step = maps.depth_grid(small.depth, small.share)
    return {"uri": maps.data_uri(maps.encode(picture, "png"), "png"),
            "size": [picture.shape[1], picture.shape[0]], "offset": offset, "step": step}


def measure_scale(meta: dict[str, Any], calibration, depth_sample: np.ndarray | None
                  ) -> dict[str, Any]:
    """How the page turns pixels into lengths. Calibrated (K from the rig file) with a
    metric depth (a near-light solve: camera z in mm): "mm", the intrinsics at the result's
    pixel grid, each point back-projected at its depth (x = (u - cx) z / fx); without the
    depth, at the fitted distance. Otherwise "px": full-resolution pixel widths (the
    distant-light depth is in those units too, so a length may still include it)."""
    units = str(meta.get("depth_units") or "")
    out: dict[str, Any] = {"units": "px", "depth_metric": False, "z_mm": None, "K": None,
                           "depth_units": units, "source": None}
    try:
        rig = load_rig(calibration) if calibration else None
    except RigFileError:
        rig = None
    near = meta.get("near") or {}
    metric = units.startswith("mm")
    z = float(np.median(depth_sample)) if metric and depth_sample is not None \
        and depth_sample.size else near.get("distance_mm")
    if rig is None or not z:
        return out
    width = float(meta.get("width") or 0)
    image_size = rig.extra.get("image_size")
    scale = float(meta.get("preview_scale") or 1)
    factor = width / float(image_size[0]) if isinstance(image_size, list) and image_size \
        and image_size[0] else 1.0 / scale
    K = np.asarray(rig.K, float)
    out.update(units="mm", depth_metric=metric, z_mm=float(z), source=Path(calibration).name,
               K=[K[0, 0] * factor, K[1, 1] * factor, (K[0, 2] + 0.5) * factor - 0.5,
                  (K[1, 2] + 0.5) * factor - 0.5])
    return out


# the full maps a user may download, known ones first with what they are
DOWNLOADS = {"normal.png": "normals, 16-bit PNG, (n + 1) / 2, green up",
             "normal.npy": "normals, float32 NumPy array", "albedo.png": "albedo, sRGB PNG",
             "albedo.npy": "albedo, float32 NumPy array", "depth.npy": "depth, float32 NumPy",
             "depth.png": "depth, 16-bit PNG (offset and step in result.json)",
             "mesh.ply": "mesh, binary PLY", "lights.lp": "light directions (RTI .lp)",
             "result.json": "how the result was made"}


def downloads(results: Path) -> list[dict[str, Any]]:
    """The result's own files (plain files beside the viewer folder, none hidden) as links
    from the viewer: name, relative address, bytes and, for the known ones, what they hold."""
    try:
        names = sorted(p.name for p in results.iterdir()
                       if p.is_file() and not p.is_symlink() and not p.name.startswith("."))
    except OSError:
        return []
    order = list(DOWNLOADS)
    names.sort(key=lambda n: (order.index(n) if n in order else len(order), n))
    return [{"name": n, "href": "../" + quote(n), "bytes": (results / n).stat().st_size,
             "what": DOWNLOADS.get(n, "")} for n in names]
