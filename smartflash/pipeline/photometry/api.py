"""One call for the command line and the appliance: solve a folder and write the results.

`solve_folder` reads the folder (dataset.py), decodes the images into a bounded stack
(stack.py), picks the mask (given, the folder's mask.png, or automatic), solves tile by tile
(solve.py), integrates depth if asked (integrate.py) and writes everything atomically
(export.py); for `ls` and `robust` the maps stream into their files while later rows are still
being solved (stream.py), so the timings' solve_s includes those writes. `progress(fraction,
message)` is called as work advances; `cancel` (anything with
`is_set()`, e.g. threading.Event) is checked between images and tiles and raises
Cancelled, leaving no partial result files.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from threadpoolctl import threadpool_limits

from smartflash.core.atomic import atomic_write_json, fsync_folder
from smartflash.core.errors import Cancelled
from smartflash.core.frames import cv_to_photometric
from smartflash.core.rigfile import load_rig
from smartflash.pipeline.photometry import export
from smartflash.pipeline.photometry.dataset import read_folder
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.integrate import integrate, normals_to_gradients
from smartflash.pipeline.photometry.lights import condition_number, read_lights, validate_lights
from smartflash.pipeline.photometry.mask import auto_mask, read_mask
from smartflash.pipeline.photometry.near import (
    Camera,
    LedModel,
    near_depth,
    perspective_gradients,
    solve_near,
)
from smartflash.pipeline.photometry.solve import (
    METHODS,
    RobustOptions,
    Solution,
    empty_solution,
    grid_albedo,
    solve_stack,
)
from smartflash.pipeline.photometry.stack import Thresholds, load_stack
from smartflash.pipeline.photometry.stream import RowWatermark

MESH_MAX_VERTICES = 1_000_000
ALL_METHODS = (*METHODS, "near")
DEFAULT_DISTANCE_MM = 300.0
NEAR_TOL_MM = 0.02
DEFAULT_THRESHOLDS = Thresholds()
DEFAULT_ROBUST = RobustOptions()


class CancelFlag(Protocol):
    def is_set(self) -> bool: ...


@dataclass
class SolveResult:
    """What was written and how: output paths by kind, image size, timings and metadata."""

    out_dir: Path
    files: dict[str, Path]
    shape: tuple[int, int]
    method: str
    timings: dict[str, float]
    meta: dict[str, Any] = field(default_factory=dict)


def _stage(progress: Callable[[float, str], None] | None, lo: float, hi: float):
    if progress is None:
        return None
    return lambda fraction, message: progress(lo + (hi - lo) * fraction, message)


def _lights_for(inputs, lights: str | Path | np.ndarray | None) -> tuple[np.ndarray, str]:
    if lights is None:
        if inputs.lights_file is None:
            raise SolveInputError(f"{inputs.folder}: no lights file (lights.txt) and no "
                                  "--lights given")
        lights = inputs.lights_file
    if isinstance(lights, str | Path):
        return read_lights(lights), str(lights)
    return np.asarray(lights, dtype=float), "lights"


def _near_setup(inputs, calibration, distance, scale, shape):
    """LEDs, camera (at the solve size), start distance and unit directions for `near`."""
    if calibration is None:
        raise SolveInputError(f"{inputs.folder}: --method near needs --calibration FILE "
                              "(a rig or calibration file with LED positions)")
    rig = load_rig(calibration)
    source = str(calibration)
    leds = LedModel.from_rig(rig, inputs.leds, source)
    camera = Camera(np.asarray(rig.K, float), np.asarray(rig.dist, float))
    size = rig.extra.get("image_size")
    full = (shape[1] * scale, shape[0] * scale)
    if isinstance(size, list) and len(size) == 2 and tuple(size) != full:
        ratio = size[0] / full[0]
        if abs(size[1] / full[1] - ratio) > 1e-3:
            raise SolveInputError(f"{source}: calibrated for {size[0]}x{size[1]} images, "
                                  f"these are {full[0]}x{full[1]}")
        camera = camera.scaled(ratio)
    if scale > 1:
        camera = camera.scaled(scale)
    if distance is None:
        distance = float(rig.extra.get("working_distance_mm", DEFAULT_DISTANCE_MM))
    if not distance > 0:
        raise SolveInputError(f"{source}: working distance must be positive, got {distance}")
    centre = np.array([0.0, 0.0, distance])
    towards = leds.positions - centre
    unit = cv_to_photometric(towards / np.linalg.norm(towards, axis=1, keepdims=True))
    return leds, camera, float(distance), validate_lights(unit, source), source


# Our threads are the parallelism: BLAS threads woken by any product on the way would spin
# against them (2 % of the CPU of an 18 MP solve, measured with perf).
@threadpool_limits.wrap(limits=1, user_api="blas")
def solve_folder(input_dir: str | Path, out_dir: str | Path | None = None, method: str = "ls",
                 lights: str | Path | np.ndarray | None = None, mask: str | Path | None = None,
                 auto_mask_mode: str = "threshold", preview_scale: int | None = None,
                 depth: bool = False, mesh: bool = False,
                 progress: Callable[[float, str], None] | None = None,
                 cancel: CancelFlag | None = None, thresholds: Thresholds = DEFAULT_THRESHOLDS,
                 robust: RobustOptions = DEFAULT_ROBUST, calibration: str | Path | None = None,
                 distance: float | None = None, fit_distance: bool = True) -> SolveResult:
    """Solve `input_dir` with `method` ("ls", "robust" or "near") and write into `out_dir`
    (default input_dir/results); `preview_scale` 2, 4 or 8 decodes at reduced size. `near`
    needs `calibration` (a rig file) and starts at `distance` mm (default: the rig file's
    working_distance_mm, else 300); it always writes depth.npy."""
    if method not in ALL_METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(ALL_METHODS)}")
    t0 = time.perf_counter()
    inputs = read_folder(input_dir)
    out = Path(out_dir) if out_dir is not None else inputs.folder / "results"
    if method != "near":
        raw_lights, source = _lights_for(inputs, lights)
        unit = validate_lights(raw_lights, source, count=len(inputs.images))
    elif calibration is None:
        _near_setup(inputs, calibration, distance, 1, (1, 1))  # raises the missing-file error
    scale = preview_scale or 1
    timings: dict[str, float] = {}
    mask_file = Path(mask) if mask is not None else inputs.mask_file
    stack = load_stack(inputs.images, inputs.ambient, scale, thresholds,
                       _stage(progress, 0.0, 0.45), cancel,
                       keep_peak=mask_file is None and auto_mask_mode != "none")
    timings["decode_s"] = time.perf_counter() - t0
    with ThreadPoolExecutor(max_workers=1) as pool:
        # albedo.png's white level (streamed solves) is fitted while the mask is made.
        grid = pool.submit(grid_albedo, stack, unit, method, robust) if method != "near" \
            else None
        solve_mask = (read_mask(mask_file, stack.shape) if mask_file is not None
                      else auto_mask(stack, auto_mask_mode))
        stack.peak = None  # only the mask needed it
        white = export.albedo_scale(grid.result()[solve_mask[::4, ::4]]) if grid else None
    t1 = time.perf_counter()
    near_info: dict[str, Any] | None = None
    log_depth = None
    camera = None
    if method == "near":
        leds, camera, start, unit, source = _near_setup(inputs, calibration, distance, scale,
                                                         stack.shape)
        result = solve_near(stack, camera, leds, solve_mask, start, "robust", robust,
                            progress=_stage(progress, 0.45, 0.8), cancel=cancel,
                            fit_scale=fit_distance)
        solution, log_depth = result.solution, result.log_depth
        near_info = {"distance_start_mm": start, "fit_distance": fit_distance,
                     "distance_mm": round(result.distance_mm, 4),
                     "reduced_by": result.scale_factor, "iterations": len(result.history),
                     "converged": bool(result.history)
                     and min(h["change_mm"] for h in result.history
                             if h["distance_mm"] == round(result.distance_mm, 4)) < NEAR_TOL_MM,
                     "final_rms_residual": min(h["rms_residual"] for h in result.history),
                     "history": result.history}
        del result  # it holds the maps: let them go once written
    else:
        solution, files = _solve_streamed(out, stack, unit, solve_mask, white, method, robust,
                                          _stage(progress, 0.45, 0.8), cancel, inputs.images)
    timings["solve_s"] = time.perf_counter() - t1
    colour = stack.colour
    del stack
    gc.collect()
    if cancel is not None and cancel.is_set():
        raise Cancelled("solve cancelled")
    t2 = time.perf_counter()
    report = _stage(progress, 0.8, 1.0)
    if report:
        report(0.0, "writing maps and images")
    if method == "near":
        files = _write_maps(out, solution, colour, solve_mask, inputs.images, unit)
    del colour
    if report:
        report(0.6, "wrote maps and images")
    h, w = solution.albedo.shape
    solved = solve_mask & (solution.inliers >= 3)
    if log_depth is not None:
        normal = solution.normal
        del solution  # residual and inliers are written: free them for the integration
        p, q = perspective_gradients(normal, solved, camera)
        if not mesh:
            del normal
        near_z = near_depth(p, q, solved, log_depth)
        del p, q, log_depth
        files["depth"] = export.write_npy(out / "depth.npy", near_z)
        if mesh:
            files["mesh"] = _write_perspective_mesh(out / "mesh.ply", normal, near_z, solved,
                                                    camera)
    elif (depth or mesh) and solved.any():
        normal = solution.normal
        del solution  # residual and inliers are written: free them for the integration
        p, q = normals_to_gradients(normal, solved)
        if not mesh:
            del normal
        z = integrate(p, q, solved)
        del p, q
        z *= np.float32(scale)
        files["depth"] = export.write_npy(out / "depth.npy", z)
        if mesh:
            files["mesh"] = _write_mesh(out / "mesh.ply", normal, -z, solved, scale)
    elif depth or mesh:
        raise SolveInputError(f"{inputs.folder}: no pixel could be solved; no depth")
    timings["write_s"] = time.perf_counter() - t2
    timings["total_s"] = time.perf_counter() - t0
    meta = {"method": method, "input": str(inputs.folder),
            "images": [p.name for p in inputs.images], "leds": inputs.leds,
            "ambient": inputs.ambient.name if inputs.ambient else None,
            "lights": unit.round(6).tolist(), "lights_source": source,
            "light_condition_number": round(condition_number(unit), 4),
            "mask": str(mask_file) if mask_file is not None else f"auto:{auto_mask_mode}",
            "mask_pixels": int(solve_mask.sum()), "solved_pixels": int(solved.sum()),
            "width": w, "height": h, "preview_scale": scale,
            "depth_units": ("mm, camera z (perspective)" if method == "near" else
                            "pixel (full-resolution pixel widths), z forward, mean zero"),
            "timings": {k: round(v, 4) for k, v in timings.items()}}
    if near_info is not None:
        meta["near"] = near_info
    files["result"] = atomic_write_json(out / "result.json", meta)
    if progress is not None:
        progress(1.0, "done")
    return SolveResult(out_dir=out, files=files, shape=(h, w), method=method,
                       timings=timings, meta=meta)


def _solve_streamed(out: Path, stack, unit: np.ndarray, mask: np.ndarray, white: float,
                    method: str, robust: RobustOptions, progress, cancel: CancelFlag | None,
                    images) -> tuple[Solution, dict[str, Path]]:
    """solve_stack with the maps streamed into their files as their rows are solved
    (stream.py), so the writes overlap the solve; albedo.png streams too, its white level
    `white` taken beforehand from a 1/16 sample fitted the same way (grid_albedo). Each file
    is written and synced under a temporary name; all are renamed into place together once
    the whole solve stands and every file is synced (a rename waits for the journal while
    other files' fsyncs run: up to 0.12 s each at 18 MP). A failure or a cancel leaves none of
    them behind."""
    solution = empty_solution(stack.shape)
    rows = RowWatermark(stack.band_rows, stack.shape[0])
    jobs = {"normal": lambda: export.write_npy(out / "normal.npy", solution.normal, rows.wait,
                                               stage=True),
            "normal_png": lambda: export.write_normal_png(out / "normal.png", solution.normal,
                                                          solution.inliers, rows.wait,
                                                          stage=True),
            "albedo": lambda: export.write_npy(out / "albedo.npy", solution.albedo, rows.wait,
                                               stage=True),
            "residual": lambda: export.write_npy(out / "residual.npy", solution.residual,
                                                 rows.wait, stage=True),
            "inliers": lambda: export.write_npy(out / "inliers.npy", solution.inliers,
                                                rows.wait, stage=True),
            "albedo_png": lambda: export.write_albedo_png(out / "albedo.png", solution.albedo,
                                                          stack.colour, mask, rows.wait,
                                                          white, stage=True),
            "lp": lambda: export.write_lp(out / "lights.lp", images, unit, stage=True)}
    with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
        futures = {name: pool.submit(job) for name, job in jobs.items()}
        try:
            solve_stack(stack, unit, mask, method, robust=robust, progress=progress,
                        cancel=cancel, release=True, out=solution, on_band=rows.done)
            if cancel is not None and cancel.is_set():
                raise Cancelled("solve cancelled")
            rows.seal()
            staged = {name: future.result() for name, future in futures.items()}
        except BaseException:
            rows.abort()
            wait(futures.values())
            for future in futures.values():
                if not future.cancelled() and future.exception() is None:
                    future.result().discard()
            raise
    files = {name: item.commit(sync_folder=False) for name, item in staged.items()}
    fsync_folder(out)
    return solution, files


def _write_maps(out: Path, solution, colour: np.ndarray, mask: np.ndarray, images, unit
                ) -> dict[str, Path]:
    """The maps, their PNGs and the .lp file, in two balanced groups on two threads (file I/O
    and zlib release the GIL)."""
    groups = [
        {"normal": lambda: export.write_npy(out / "normal.npy", solution.normal),
         "normal_png": lambda: export.write_normal_png(out / "normal.png", solution.normal,
                                                       solution.inliers)},
        {"albedo": lambda: export.write_npy(out / "albedo.npy", solution.albedo),
         "residual": lambda: export.write_npy(out / "residual.npy", solution.residual),
         "inliers": lambda: export.write_npy(out / "inliers.npy", solution.inliers),
         "albedo_png": lambda: export.write_albedo_png(out / "albedo.png", solution.albedo,
                                                       colour, mask),
         "lp": lambda: export.write_lp(out / "lights.lp", images, unit)}]
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda group: {k: job() for k, job in group.items()}, groups))
    return {k: v for part in results for k, v in part.items()}


def _write_perspective_mesh(path: Path, normal: np.ndarray, depth: np.ndarray,
                            mask: np.ndarray, camera: Camera) -> Path:
    """PLY of the perspective surface points (mm), photometric frame like the normals."""
    step = max(1, int(np.ceil(np.sqrt(mask.sum() / MESH_MAX_VERTICES))))
    h, w = mask.shape
    rows = np.arange(0, h, step)
    rays = np.concatenate([camera.rays(int(r), int(r) + 1, w)[:, ::step] for r in rows], axis=1)
    sub = (slice(None, None, step), slice(None, None, step))
    m = mask[sub]
    points = (rays * depth[sub].ravel()).T.reshape(*m.shape, 3)
    return export.write_ply(path, cv_to_photometric(points).astype(np.float32), normal[sub], m)


def _write_mesh(path: Path, normal: np.ndarray, height: np.ndarray, mask: np.ndarray,
                scale: int) -> Path:
    """Decimate to at most MESH_MAX_VERTICES and write a PLY in the photometric frame."""
    step = max(1, int(np.ceil(np.sqrt(mask.sum() / MESH_MAX_VERTICES))))
    sub = (slice(None, None, step), slice(None, None, step))
    m = mask[sub]
    hh, ww = m.shape
    v, u = np.mgrid[0:hh, 0:ww].astype(np.float32) * np.float32(step * scale)
    points = np.stack([u, -v, height[sub]], axis=-1)
    return export.write_ply(path, points, normal[sub], m)
