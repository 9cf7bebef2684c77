"""One call for the command line and the appliance: solve a folder and write the results.

`solve_folder` reads the folder (dataset.py), decodes the images into a bounded stack
(stack.py), picks the mask (given, the folder's mask.png, or automatic), solves tile by tile
(solve.py), integrates depth if asked (integrate.py) and writes everything atomically
(export.py). `progress(fraction, message)` is called as work advances; `cancel` (anything with
`is_set()`, e.g. threading.Event) is checked between images and tiles and raises
SolveCancelled, leaving no partial result files.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from smartflash.core.atomic import atomic_write_json
from smartflash.pipeline.photometry import export
from smartflash.pipeline.photometry.dataset import read_folder
from smartflash.pipeline.photometry.errors import SolveCancelled, SolveInputError
from smartflash.pipeline.photometry.integrate import integrate, normals_to_gradients
from smartflash.pipeline.photometry.lights import condition_number, read_lights, validate_lights
from smartflash.pipeline.photometry.mask import auto_mask, read_mask
from smartflash.pipeline.photometry.solve import METHODS, RobustOptions, solve_stack
from smartflash.pipeline.photometry.stack import Thresholds, load_stack

MESH_MAX_VERTICES = 1_000_000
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


def solve_folder(input_dir: str | Path, out_dir: str | Path | None = None, method: str = "ls",
                 lights: str | Path | np.ndarray | None = None, mask: str | Path | None = None,
                 auto_mask_mode: str = "threshold", preview_scale: int | None = None,
                 depth: bool = False, mesh: bool = False,
                 progress: Callable[[float, str], None] | None = None,
                 cancel: CancelFlag | None = None, thresholds: Thresholds = DEFAULT_THRESHOLDS,
                 robust: RobustOptions = DEFAULT_ROBUST) -> SolveResult:
    """Solve `input_dir` with `method` ("ls" or "robust") and write into `out_dir`
    (default input_dir/results); `preview_scale` 2, 4 or 8 decodes at reduced size."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    t0 = time.perf_counter()
    inputs = read_folder(input_dir)
    out = Path(out_dir) if out_dir is not None else inputs.folder / "results"
    raw_lights, source = _lights_for(inputs, lights)
    unit = validate_lights(raw_lights, source, count=len(inputs.images))
    scale = preview_scale or 1
    timings: dict[str, float] = {}
    stack = load_stack(inputs.images, inputs.ambient, scale, thresholds,
                       _stage(progress, 0.0, 0.45), cancel)
    timings["decode_s"] = time.perf_counter() - t0
    mask_file = Path(mask) if mask is not None else inputs.mask_file
    solve_mask = (read_mask(mask_file, stack.shape) if mask_file is not None
                  else auto_mask(stack, auto_mask_mode))
    t1 = time.perf_counter()
    solution = solve_stack(stack, unit, solve_mask, method, robust=robust,
                           progress=_stage(progress, 0.45, 0.8), cancel=cancel, release=True)
    timings["solve_s"] = time.perf_counter() - t1
    colour = stack.colour
    del stack
    gc.collect()
    if cancel is not None and cancel.is_set():
        raise SolveCancelled("solve cancelled")
    t2 = time.perf_counter()
    report = _stage(progress, 0.8, 1.0)
    if report:
        report(0.0, "writing maps and images")
    files = _write_maps(out, solution, colour, solve_mask, inputs.images, unit)
    del colour
    if report:
        report(0.6, "wrote maps and images")
    albedo = solution.albedo
    solved = solve_mask & (solution.inliers >= 3)
    if (depth or mesh) and solved.any():
        normal = solution.normal
        del solution
        p, q = normals_to_gradients(normal, solved)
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
    h, w = albedo.shape
    meta = {"method": method, "input": str(inputs.folder),
            "images": [p.name for p in inputs.images], "leds": inputs.leds,
            "ambient": inputs.ambient.name if inputs.ambient else None,
            "lights": unit.round(6).tolist(), "lights_source": source,
            "light_condition_number": round(condition_number(unit), 4),
            "mask": str(mask_file) if mask_file is not None else f"auto:{auto_mask_mode}",
            "mask_pixels": int(solve_mask.sum()), "solved_pixels": int(solved.sum()),
            "width": w, "height": h, "preview_scale": scale,
            "depth_units": "pixel (full-resolution pixel widths), z forward, mean zero",
            "timings": {k: round(v, 4) for k, v in timings.items()}}
    files["result"] = atomic_write_json(out / "result.json", meta)
    if progress is not None:
        progress(1.0, "done")
    return SolveResult(out_dir=out, files=files, shape=(h, w), method=method,
                       timings=timings, meta=meta)


def _write_maps(out: Path, solution, colour: np.ndarray, mask: np.ndarray, images, unit
                ) -> dict[str, Path]:
    """The maps, their PNGs and the .lp file, in two balanced groups on two threads (file I/O
    and zlib release the GIL)."""
    solved = solution.inliers >= 3
    groups = [
        {"normal": lambda: export.write_npy(out / "normal.npy", solution.normal),
         "normal_png": lambda: export.write_normal_png(out / "normal.png", solution.normal,
                                                       solved)},
        {"albedo": lambda: export.write_npy(out / "albedo.npy", solution.albedo),
         "residual": lambda: export.write_npy(out / "residual.npy", solution.residual),
         "inliers": lambda: export.write_npy(out / "inliers.npy", solution.inliers),
         "albedo_png": lambda: export.write_albedo_png(out / "albedo.png", solution.albedo,
                                                       colour, mask),
         "lp": lambda: export.write_lp(out / "lights.lp", images, unit)}]
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda group: {k: job() for k, job in group.items()}, groups))
    return {k: v for part in results for k, v in part.items()}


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
