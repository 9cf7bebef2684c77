"""Which formats a result converts to, the tools each is for, and the call that writes them.

`convert` reads a results folder (source.py), makes each asked format's files (maps.py,
mesh.py, rti.py) and hands them to output.write_products. `stick_formats` makes the light ones
at solve time on the device from the maps the solve already reduced for the viewer, into
`results/formats/`, which the stick export carries with the results.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smartflash.core.rigfile import RigFileError, load_rig
from smartflash.pipeline.formats import maps as map_files
from smartflash.pipeline.formats import mesh as mesh_files
from smartflash.pipeline.formats import rti as rti_files
from smartflash.pipeline.formats import source
from smartflash.pipeline.formats.output import Product, write_products
from smartflash.pipeline.formats.source import FormatsError, Maps

log = logging.getLogger(__name__)

# name -> (files, the tools they are for)
FORMATS: dict[str, tuple[str, str]] = {
    "normal": ("normal.exr (float32) and normal_alpha.png (16-bit RGBA, mask as alpha)",
               "Blender, Substance, game engines (--green-down for DirectX), OpenCV"),
    "albedo": ("albedo_linear.png (16-bit linear, scale in formats.json) and albedo.exr",
               "image editors, Blender, Python"),
    "depth": ("depth.exr and depth.tif (float32, units in formats.json), depth.png to look at",
              "ImageJ/Fiji, QGIS, Blender, Python; depth.png: any image viewer"),
    "glb": ("mesh.glb (glTF 2.0, metres, +Y up, albedo texture)",
            "Blender, three.js, model-viewer, Windows 3D Viewer"),
    "obj": ("mesh.obj + mesh.mtl + texture (mm)", "Blender, MeshLab, CloudCompare"),
    "stl": ("mesh.stl (mm, closed solid with walls and a base)", "slicers: PrusaSlicer, Cura"),
    "rti": ("rti/led-NN.jpg, one per light, ambient subtracted, and rti/lights.lp",
            "RTIBuilder, Relight"),
    "ptm": ("rti/smartflash.ptm (PTM LRGB)", "RTIViewer"),
}
STICK = ("normal", "albedo", "depth", "glb", "rti", "ptm")
STICK_LONG_SIDE = 1536  # the stick's maps and RTI images (18 MP: a quarter of the sides)
STICK_PTM_LONG_SIDE = 1024
STICK_TRIANGLES = 50_000
STICK_MESH_LONG_SIDE = 384  # the stick's mesh: a 384 px grid decimated to 50 k triangles


@dataclass
class ConvertOptions:
    formats: tuple[str, ...] = tuple(FORMATS)
    green_down: bool = False
    triangles: int = 300_000
    pixel_mm: float | None = None
    calibration: Path | None = None
    session: Path | None = None
    long_side: int | None = None      # maps and meshes; None: the result's size
    rti_long_side: int | None = None  # the RTI images and the PTM; None: the result's size
    ptm_long_side: int | None = None
    light_frames: bool = False        # decode the JPEG of RAW+JPEG frames (quicker)
    light: bool = False               # the stick's subset of each format (maps.py)
    mesh_long_side: int | None = None  # the grid the mesh is decimated from


def format_help() -> str:
    return "\n".join(f"  {name:7s} {files}\n          for {tools}"
                     for name, (files, tools) in FORMATS.items())


def _calibration(meta: dict[str, Any], given: Path | None, results: Path | None = None
                 ) -> Path | None:
    """The rig file: the one given, else the one result.json names if it is still there,
    else on a stick's copy the exported calibration (smartflash/calibration/) whose sha256
    result.json records."""
    if given is not None:
        return Path(given)
    record = meta.get("calibration")
    if not isinstance(record, dict) or not record.get("file"):
        return None
    if Path(record["file"]).is_file():
        return Path(record["file"])
    if results is not None:
        from smartflash.core.atomic import sha256_file

        folder = results.resolve().parent.parent / "calibration"
        for candidate in sorted(folder.glob("*.json")) if folder.is_dir() else []:
            if candidate.is_file() and sha256_file(candidate) == record.get("sha256"):
                return candidate
    return None


def camera_for(meta: dict[str, Any], calibration: Path | None) -> Any:
    """The rig file's camera at the full resolution of the result's images, or None."""
    if calibration is None:
        return None
    from smartflash.pipeline.photometry.api import solve_camera

    try:
        rig = load_rig(calibration)
    except RigFileError:
        return None
    scale = int(meta.get("preview_scale") or 1)
    return solve_camera(rig, str(calibration), (int(meta["height"]) * scale,
                                                int(meta["width"]) * scale), 1)


def _session(results: Path, meta: dict[str, Any], given: Path | None) -> Path:
    if given is not None:
        return Path(given)
    parent = results.resolve().parent
    if (parent / "session.json").is_file() or (parent / "lights.txt").is_file():
        return parent
    recorded = Path(str(meta.get("input") or ""))
    if recorded.is_dir():
        return recorded
    raise FormatsError(f"{results}: the session's frames are not beside it; give --session "
                       "DIR for the RTI formats")


def products(maps: Maps, results: Path | None, options: ConvertOptions,
             cancel: Callable[[], None] | None = None) -> list[Product]:
    """The files of every asked format from `maps` (and, for the RTI ones, the frames)."""
    chosen = set(options.formats)
    unknown = chosen - set(FORMATS)
    if unknown:
        raise FormatsError(f"unknown format {sorted(unknown)[0]!r}; choose from "
                           f"{', '.join(FORMATS)}")
    meta = maps.meta
    calibration = _calibration(meta, options.calibration, results)
    small = source.reduce(maps, options.long_side)
    kinds = tuple(k for k in ("glb", "obj", "stl") if k in chosen)
    shape = source.reduce(small, options.mesh_long_side)
    if shape.depth is None and (kinds or "depth" in chosen):
        shape = _integrated(shape)  # a solve without --depth (the device's uncalibrated one)
    out: list[Product] = []
    if "normal" in chosen:
        out += map_files.normal_products(small, options.green_down, options.light)
    if "albedo" in chosen:
        out += map_files.albedo_products(small, options.light)
    if "depth" in chosen:
        out += map_files.depth_products(small if small.depth is not None else shape,
                                        options.light)
    if kinds and shape.depth is not None:
        out += mesh_files.mesh_products(shape, camera_for(meta, calibration),
                                        options.pixel_mm, options.triangles, kinds)
    elif kinds:
        log.warning("no depth in this result: no mesh (solve with --depth)")

    if chosen & {"rti", "ptm"}:
        out += _rti(maps, results, options, calibration, cancel)
    return out


def _rti(maps: Maps, results: Path | None, options: ConvertOptions,
         calibration: Path | None, cancel: Callable[[], None] | None) -> list[Product]:
    from smartflash.pipeline.photometry.api import decode_options

    meta = maps.meta
    session = _session(results, meta, options.session) if results is not None \
        else options.session
    if session is None:
        raise FormatsError("the RTI formats need the session's frames")
    small = source.reduce(maps, options.rti_long_side)
    h, w = small.shape
    frames = rti_files.session_frames(session, meta, (w, h), decode_options(calibration),
                                      options.light_frames, cancel)
    out: list[Product] = []
    if "rti" in options.formats:
        out += rti_files.folder_products(frames)
    if "ptm" in options.formats:
        ptm_maps = source.reduce(small, options.ptm_long_side)
        if ptm_maps is not small:
            frames = _resized(frames, ptm_maps.shape)
        out.append(rti_files.ptm_product(frames, ptm_maps))
    return out


def _resized(frames: rti_files.RtiFrames, shape: tuple[int, int]) -> rti_files.RtiFrames:
    import cv2

    images = np.stack([cv2.resize(im, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
                       for im in frames.images])
    return rti_files.RtiFrames(images, frames.lights, frames.white)


def convert(results: str | Path, out: str | Path, options: ConvertOptions | None = None
            ) -> dict[str, Path]:
    """Every asked format of the results folder `results`, written into `out`."""
    results = Path(results)
    options = options if options is not None else ConvertOptions()
    from smartflash.pipeline.formats.output import check_targets

    check_targets(Path(out), [])  # a bad --out fails before the work
    maps = source.read_results(results)
    made = products(maps, results, options)
    return write_products(out, made, {"results": str(results),
                                      "formats": list(options.formats)})


def _integrated(maps: Maps) -> Maps:
    """`maps` with depth where the solve made none (a solve without --depth, the device's
    uncalibrated one): its normals integrated at this size (integrate.py, as `solve
    --depth` does), in full-resolution pixel widths."""
    if not maps.solved.any():
        return maps
    from dataclasses import replace

    from smartflash.pipeline.photometry.integrate import integrate, normals_to_gradients

    p, q = normals_to_gradients(maps.normal, maps.solved)
    z = integrate(p, q, maps.solved, overwrite=True) * np.float32(maps.scale)
    return replace(maps, depth=z)


def stick_formats(results: Path, session: Path, meta: dict[str, Any], reduced: Any,
                  calibration: Path | None, long_side: int = STICK_LONG_SIDE,
                  cancel: Callable[[], None] | None = None) -> dict[str, Path]:
    """The light formats (STICK) into `results/formats/`, from the viewer's reduced maps
    (`reduced`; read from the files where the solve made none)."""
    t0 = time.process_time()
    try:
        maps = source.from_reduced(reduced, meta) if reduced is not None else None
    except (AttributeError, TypeError, ValueError):  # a viewer whose reduced maps changed
        log.warning("the viewer's reduced maps are not as expected; reading the results")
        maps = None
    if maps is None:
        maps = source.reduce(source.read_results(results), long_side)
    options = ConvertOptions(formats=STICK, triangles=STICK_TRIANGLES,
                             calibration=calibration, session=session,
                             long_side=long_side, rti_long_side=long_side,
                             ptm_long_side=STICK_PTM_LONG_SIDE, light_frames=True,
                             light=True, mesh_long_side=STICK_MESH_LONG_SIDE)
    made = products(maps, None, options, cancel)
    written = write_products(results / "formats", made, {
        "results": "..", "formats": list(STICK), "long_side": long_side})
    log.info("stick formats: %d files, %.1f MB, %.2f s CPU", len(written),
             sum(p.stat().st_size for p in written.values()) / 1e6, time.process_time() - t0)
    return written
