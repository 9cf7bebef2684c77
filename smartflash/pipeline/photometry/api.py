"""One call for the command line and the appliance: solve a folder and write the results.

`solve_folder` runs three steps, so a new method plugs in at one place (FAMILIES):

1. `prepare`: read the folder (dataset.py), check the method family's inputs before any
   decoding, decode the images into a bounded stack (stack.py) while the inputs' sha256 are
   recorded (provenance.py), and pick the mask (given, the folder's mask.png, or automatic);
2. the method family's solve: `distant` (ls, robust: solve.py tile by tile, the maps
   streaming into their files while later rows are still being solved, stream.py, so the
   timings' solve_s includes those writes) or `near` (near.py, LED positions from a
   calibration);
3. `write_results`: the maps not yet written, depth and mesh if asked (integrate.py), and
   result.json with the provenance record (inputs' sha256, method, options, calibration
   hash), each file atomically (export.py).

`progress(fraction, message)` is called as work advances; `cancel` (anything with
`is_set()`, e.g. threading.Event) is checked between images and tiles and raises
Cancelled, leaving no partial result files.
"""

from __future__ import annotations

import dataclasses
import gc
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from smartflash.core.atomic import atomic_write_json, fsync_folder
from smartflash.core.errors import CancelFlag, Cancelled
from smartflash.core.frames import cv_to_photometric
from smartflash.core.imagefiles import PREVIEW_PREFERENCE, SOLVE_PREFERENCE
from smartflash.core.rigfile import Rig, RigFileError, load_rig
from smartflash.pipeline.calibration.response import load_response, read_calibration
from smartflash.pipeline.photometry import export, sanity, staging
from smartflash.pipeline.photometry.dataset import SolveInput, read_folder
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.integrate import integrate, normals_to_gradients
from smartflash.pipeline.photometry.lights import condition_number, read_lights, validate_lights
from smartflash.pipeline.photometry.load import DecodeOptions
from smartflash.pipeline.photometry.mask import auto_mask, decode_mask, fit_mask
from smartflash.pipeline.photometry.material_family import METHOD as MATERIALS_METHOD
from smartflash.pipeline.photometry.material_family import (
    materials_solve,
    materials_white,
    near_outputs,
)
from smartflash.pipeline.photometry.near import (
    Camera,
    LedModel,
    near_depth,
    perspective_gradients,
    solve_near,
)
from smartflash.pipeline.photometry.noise import measured
from smartflash.pipeline.photometry.provenance import provenance
from smartflash.pipeline.photometry.solve import (
    METHODS,
    RobustOptions,
    Solution,
    empty_solution,
    grid_albedo,
    measured_for,
    solve_stack,
)
from smartflash.pipeline.photometry.stack import (
    FLAG_BITS,
    Stack,
    Thresholds,
    flagged_shares,
    load_stack,
)
from smartflash.pipeline.photometry.stream import RowWatermark
from smartflash.pipeline.viewer.maps import FRAME_LONG_SIDE
from smartflash.pipeline.viewer.reduced import Reduced, from_solution

MESH_MAX_VERTICES = 1_000_000
THUMB_WIDTH = 128
DEFAULT_DISTANCE_MM = 300.0
NEAR_TOL_MM = 0.02
DEFAULT_THRESHOLDS = Thresholds()
DEFAULT_ROBUST = RobustOptions()


@dataclass
class SolveResult:
    """What was written and how: output paths by kind, image size, timings and metadata."""

    out_dir: Path
    files: dict[str, Path]
    shape: tuple[int, int]
    method: str
    timings: dict[str, float]
    meta: dict[str, Any] = field(default_factory=dict)
    thumbnail: np.ndarray | None = None  # normals strided to about THUMB_WIDTH columns
    viewer: Reduced | None = None  # the maps reduced for the viewer page (viewer_side)


Progress = Callable[[float, str], None]


def _stage(progress: Progress | None, lo: float, hi: float) -> Progress | None:
    if progress is None:
        return None
    return lambda fraction, message: progress(lo + (hi - lo) * fraction, message)


@dataclass(frozen=True)
class SolveRequest:
    """Everything solve_folder was asked for, handed to each step."""

    method: str = "ls"
    lights: str | Path | np.ndarray | None = None
    mask: str | Path | None = None
    auto_mask_mode: str = "threshold"
    scale: int = 1
    depth: bool = False
    mesh: bool = False
    thresholds: Thresholds = DEFAULT_THRESHOLDS
    robust: RobustOptions = DEFAULT_ROBUST
    calibration: str | Path | None = None
    distance: float | None = None
    fit_distance: bool = True
    full_maps: bool = True
    near_method: str = "robust"
    viewer_side: int | None = None
    cross_polarised: bool | None = None  # None: as session.json says


def crossed(inputs: SolveInput, request: SolveRequest) -> bool:
    """Whether the images were taken through crossed polarisers: the request's say, else the
    session's record (capture.cross_polarised, README's build guide)."""
    if request.cross_polarised is not None:
        return request.cross_polarised
    return bool(inputs.manifest and inputs.manifest.get("cross_polarised") is True)


def robust_for(inputs: SolveInput, request: SolveRequest, stack: Stack,
               lights: np.ndarray | None = None) -> RobustOptions:
    """The robust fit's options for these images: their noise measured (noise.py), with
    distant `lights` their model tolerance and lobe exponent too (solve.measured_for) and,
    where the calibration is a rig file, its camera for the view directions; behind crossed
    polarisers no highlights are expected (robust.py)."""
    robust = request.robust
    if crossed(inputs, request):
        robust = dataclasses.replace(robust, highlights=False)
    if lights is None:
        return measured(stack, robust)
    if request.calibration is not None and robust.view is None:
        try:  # a rig file's camera gives the pixels' view directions (the lobe fit's)
            rig = load_rig(request.calibration)
        except RigFileError:  # a response-only calibration: an orthographic view
            rig = None
        if rig is not None:
            K = solve_camera(rig, str(request.calibration), stack.shape, request.scale).K
            robust = dataclasses.replace(robust, view=(float(K[0, 0]), float(K[1, 1]),
                                                       float(K[0, 2]), float(K[1, 2])))
    return measured_for(stack, lights, robust)


@dataclass
class Lights:
    """Unit light directions (N, 3, photometric frame) and where they came from."""

    unit: np.ndarray
    source: str


@dataclass
class Prepared:
    """The decoded input a method family solves: the folder, output folder, stack, mask, the
    distant lights when the family knows them before decoding, and what `alongside_mask`
    returned (for `distant`: albedo.png's white level)."""

    inputs: SolveInput
    out: Path
    stack: Stack | None
    mask: np.ndarray
    mask_label: str
    lights: Lights | None
    extra: Any
    timings: dict[str, float]
    started: float
    provenance: dict[str, Any] = field(default_factory=dict)
    flagged: list[float] = field(default_factory=list)  # per image, stack.flagged_shares
    pictures: dict[str, np.ndarray] = field(default_factory=dict)  # Stack.pictures
    linearisation: str = ""  # Stack.linearisation
    warnings: list[sanity.SanityWarning] = field(default_factory=list)  # for result.json


@dataclass
class DepthMaker:
    """Depth from the normals of the solved pixels, and the mesh writer for it; `always`:
    the family writes depth.npy even when not asked."""

    make: Callable[[np.ndarray, np.ndarray], np.ndarray]
    mesh: Callable[[Path, np.ndarray, np.ndarray, np.ndarray], Path]
    units: str
    always: bool = False


@dataclass
class Solved:
    """What a method family hands to the writing step: the maps (`files` holds those already
    written), the lights written to lights.lp and result.json, the stack's mean colour (for
    albedo.png), how depth is made from the normals, and its own result.json entries."""

    solution: Solution
    lights: Lights
    colour: np.ndarray
    files: dict[str, Path]
    depth: DepthMaker
    meta: dict[str, Any] = field(default_factory=dict)
    white: float | None = None  # albedo.png's white level where the family chose it


@dataclass(frozen=True)
class Family:
    """One family of methods: `check(inputs, request)` runs before any decoding (bad lights
    or calibration fail at once) and returns the lights if known then; `alongside_mask(inputs,
    stack, lights, request)`, if given, runs while the mask is made; `solve(prepared, request,
    progress, cancel)` returns the maps."""

    check: Callable[[SolveInput, SolveRequest], Lights | None]
    solve: Callable[[Prepared, SolveRequest, Progress | None, CancelFlag | None], Solved]
    alongside_mask: Callable[[SolveInput, Stack, Lights, SolveRequest], Any] | None = None


def decode_options(calibration: str | Path | None) -> DecodeOptions:
    """How the calibration file wants frames linearised: its measured response curve for
    8-bit files (else the inverse sRGB curve) and its white balance for RAW (else the first
    frame's as-shot value)."""
    if calibration is None:
        return DecodeOptions()
    wb = read_calibration(calibration).get("white_balance")
    white_balance = tuple(float(v) for v in wb) if isinstance(wb, list) and len(wb) == 3 \
        else None
    return DecodeOptions(response=load_response(calibration), white_balance=white_balance)


def prepare(input_dir: str | Path, out_dir: str | Path | None, family: Family,
            request: SolveRequest, progress: Progress | None = None,
            cancel: CancelFlag | None = None) -> Prepared:
    """Inputs, lights, stack and mask: everything before the solve (0 - 0.45 of progress)."""
    t0 = time.perf_counter()
    # A quick preview solves the JPEG of a RAW+JPEG frame, the full solve the RAW (DESIGN.md).
    inputs = read_folder(input_dir, PREVIEW_PREFERENCE if request.scale > 1
                         else SOLVE_PREFERENCE, lights=request.lights)
    out = Path(out_dir) if out_dir is not None else inputs.folder / "results"
    staging.check_output(out, inputs.folder)  # the output rule, before minutes of work
    lights = family.check(inputs, request)
    warnings = sanity.check_lights(lights.unit, lights.source) if lights is not None else []
    sanity.check_session_leds(inputs.manifest, inputs.leds, str(inputs.folder))
    mask_file = Path(request.mask) if request.mask is not None else inputs.mask_file
    with ThreadPoolExecutor(max_workers=1) as pool:
        # result.json's record of the inputs (provenance.py) and a given mask's pixels while
        # the images decode.
        digests = pool.submit(provenance, inputs, request)
        given = pool.submit(decode_mask, mask_file) if mask_file is not None else None
        stack = load_stack(inputs.frames, inputs.ambient_frames, request.scale,
                           request.thresholds, _stage(progress, 0.0, 0.45), cancel,
                           keep_peak=mask_file is None and request.auto_mask_mode != "none",
                           options=dataclasses.replace(decode_options(request.calibration),
                                                       scan_check=inputs.manifest is None),
                           picture_side=FRAME_LONG_SIDE if request.viewer_side else None)
        record = digests.result()
        given_mask = given.result() if given is not None else None
    sanity.check_size(stack.shape, str(inputs.folder))
    timings = {"decode_s": time.perf_counter() - t0}
    with ThreadPoolExecutor(max_workers=1) as pool:
        side = (pool.submit(family.alongside_mask, inputs, stack, lights, request)
                if family.alongside_mask is not None else None)
        solve_mask = (fit_mask(given_mask, mask_file, stack.shape) if given_mask is not None
                      else auto_mask(stack, request.auto_mask_mode))
        stack.peak = None  # only the mask needed it
        extra = side.result() if side is not None else None
    label = str(mask_file) if mask_file is not None else f"auto:{request.auto_mask_mode}"
    flagged = flagged_shares(stack.flags, solve_mask, stack.count)
    warnings += sanity.check_exposure(flagged, [p.name for p in inputs.images],
                                      str(inputs.folder))
    warnings += [sanity.SanityWarning("jpeg_may_be_damaged", note)
                 for note in stack.notes.values()]
    return Prepared(inputs, out, stack, solve_mask, label, lights, extra, timings, t0, record,
                    flagged, stack.pictures, stack.linearisation, warnings)


def _take_stack(prep: Prepared) -> Stack:
    """The stack, dropped from `prep` so that it is freed once the family is done with it."""
    stack, prep.stack = prep.stack, None
    if stack is None:
        raise RuntimeError("the stack was already handed to a solver")
    return stack


# -- distant lights: ls, robust ------------------------------------------------------------

def _distant_check(inputs: SolveInput, request: SolveRequest) -> Lights:
    lights = request.lights
    if lights is None:
        if inputs.lights_file is None:
            raise SolveInputError(f"{inputs.folder}: no lights file (lights.txt) and no "
                                  "--lights given")
        lights = inputs.lights_file
    if isinstance(lights, str | Path):
        raw, source = read_lights(lights), str(lights)
    else:
        raw, source = np.asarray(lights, dtype=float), "lights"
    return Lights(validate_lights(raw, source, count=len(inputs.images)), source)


def _distant_white(inputs: SolveInput, stack: Stack, lights: Lights, request: SolveRequest
                   ) -> tuple[np.ndarray, RobustOptions]:
    """albedo.png's white level (streamed solves) is fitted on a grid while the mask is made;
    the mask picks its pixels afterwards. `robust` measures the images' noise first (the
    grid and the full solve use the same)."""
    robust = robust_for(inputs, request, stack, lights.unit) if request.method == "robust" \
        else request.robust
    return grid_albedo(stack, lights.unit, request.method, robust), robust


def _distant_solve(prep: Prepared, request: SolveRequest, progress: Progress | None,
                   cancel: CancelFlag | None) -> Solved:
    stack = _take_stack(prep)
    lights = prep.lights
    assert lights is not None
    grid, robust = prep.extra
    white = export.albedo_scale(grid[prep.mask[::4, ::4]])
    solution, files = _solve_streamed(prep.out, stack, lights.unit, prep.mask, white,
                                      request.method, robust, progress, cancel,
                                      prep.inputs.images, request.full_maps)
    scale = request.scale

    def make(normal: np.ndarray, solved: np.ndarray) -> np.ndarray:
        p, q = normals_to_gradients(normal, solved)
        z = integrate(p, q, solved, overwrite=True)
        del p, q
        z *= np.float32(scale)
        return z

    def mesh(path: Path, normal: np.ndarray, z: np.ndarray, solved: np.ndarray) -> Path:
        return _write_mesh(path, normal, -z, solved, scale)

    depth = DepthMaker(make, mesh, "pixel (full-resolution pixel widths), z forward, "
                       "mean zero")
    return Solved(solution, lights, stack.colour, files, depth, noise_record(robust),
                  white=white)


def noise_record(robust: RobustOptions) -> dict[str, Any]:
    """result.json's record of the noise the robust fit measured (noise.py), if it did, with
    the lobe's exponent and the focal length (pixels) of the camera it was seen from (the
    rig file's or, without one, the one that fitted best; None: orthographic)."""
    if robust.noise is None:
        return {}
    read, shot = robust.noise
    return {"noise": {"read_sd": round(float(np.sqrt(read)), 7),
                      "shot_var": float(f"{shot:.4g}"), "model_tol": round(robust.rel_tol, 5),
                      "lobe_exponent": round(robust.lobe or 0.0, 1),
                      "view_focal_px": None if robust.view is None
                      else round(float(robust.view[0]), 1)}}


DISTANT = Family(check=_distant_check, solve=_distant_solve, alongside_mask=_distant_white)


# -- near lights: calibrated LED positions ----------------------------------------------------

def _near_check(inputs: SolveInput, request: SolveRequest) -> None:
    if len(inputs.images) > FLAG_BITS:
        raise SolveInputError(f"{inputs.folder}: --method near takes at most {FLAG_BITS} "
                              f"images, got {len(inputs.images)}; use ls or robust")
    if request.calibration is None:
        raise SolveInputError(f"{inputs.folder}: --method near needs --calibration FILE "
                              "(a rig or calibration file with LED positions)")


def solve_camera(rig: Rig, source: str, shape: tuple[int, int], scale: int) -> Camera:
    """The rig file's camera at the solve size `shape` (H, W) of images reduced `scale`
    times (SolveInputError where it was calibrated for other images)."""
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
    return camera


def _near_setup(inputs: SolveInput, request: SolveRequest, shape: tuple[int, int]
                ) -> tuple[LedModel, Camera, float, Lights]:
    """LEDs, camera (at the solve size), start distance and unit directions for `near`."""
    calibration, scale = request.calibration, request.scale
    assert calibration is not None
    rig = load_rig(calibration)
    source = str(calibration)
    leds = LedModel.from_rig(rig, inputs.leds, source)
    camera = solve_camera(rig, source, shape, scale)
    distance = request.distance
    if distance is None:
        distance = float(rig.extra.get("working_distance_mm", DEFAULT_DISTANCE_MM))
    if not distance > 0:
        raise SolveInputError(f"{source}: working distance must be positive, got {distance}")
    centre = np.array([0.0, 0.0, distance])
    towards = leds.positions - centre
    unit = cv_to_photometric(towards / np.linalg.norm(towards, axis=1, keepdims=True))
    return leds, camera, float(distance), Lights(validate_lights(unit, source), source)


def _near_solve(prep: Prepared, request: SolveRequest, progress: Progress | None,
                cancel: CancelFlag | None) -> Solved:
    stack = _take_stack(prep)
    leds, camera, start, lights = _near_setup(prep.inputs, request, stack.shape)
    robust = robust_for(prep.inputs, request, stack) \
        if request.near_method in ("robust", MATERIALS_METHOD) else request.robust
    result = solve_near(stack, camera, leds, prep.mask, start, request.near_method,
                        robust, progress=progress, cancel=cancel,
                        fit_scale=request.fit_distance)
    colour = stack.colour
    del stack
    history = result.history
    distance = round(result.distance_mm, 4)
    info = {"distance_start_mm": start, "fit_distance": request.fit_distance,
            "distance_mm": distance, "reduced_by": result.scale_factor,
            "iterations": len(history),
            "converged": bool(history) and min(h["change_mm"] for h in history
                                               if h["distance_mm"] == distance) < NEAR_TOL_MM,
            "final_rms_residual": min(h["rms_residual"] for h in history),
            "history": history}
    log_depth = [result.log_depth]
    solution = result.solution
    if request.near_method in ("robust", MATERIALS_METHOD):
        robust = result.robust
    materials = (result.materials, result.material_map)
    del result  # it holds the maps: let them go once written

    def make(normal: np.ndarray, solved: np.ndarray) -> np.ndarray:
        p, q = perspective_gradients(normal, solved, camera)
        return near_depth(p, q, solved, log_depth.pop())

    def mesh(path: Path, normal: np.ndarray, z: np.ndarray, solved: np.ndarray) -> Path:
        return _write_perspective_mesh(path, normal, z, solved, camera)

    depth = DepthMaker(make, mesh, "mm, camera z (perspective)", always=True)
    solved = Solved(solution, lights, colour, {}, depth, {"near": info, **noise_record(robust)})
    near_outputs(prep, request, solved, *materials)  # --near-method materials' map
    return solved


NEAR = Family(check=_near_check, solve=_near_solve)

MATERIALS = Family(check=_distant_check, solve=materials_solve,
                   alongside_mask=materials_white)  # shared lobes: material_family.py

FAMILIES: dict[str, Family] = {**dict.fromkeys(METHODS, DISTANT), "near": NEAR,
                               MATERIALS_METHOD: MATERIALS}
ALL_METHODS = tuple(FAMILIES)


# -- one writing step -------------------------------------------------------------------------

def write_results(prep: Prepared, solved: Solved, request: SolveRequest,
                  progress: Progress | None = None) -> SolveResult:
    """The maps the family has not written yet, depth and mesh if asked (or always, for a
    family that says so) and result.json (0.8 - 1.0 of progress)."""
    t2 = time.perf_counter()
    out = prep.out
    report = _stage(progress, 0.8, 1.0)
    if report:
        report(0.0, "writing maps and images")
    files = dict(solved.files)
    if not files:
        files = _write_maps(out, solved.solution, solved.colour, prep.mask, prep.inputs.images,
                            solved.lights.unit, request.full_maps)
    viewer = _viewer_maps(prep, solved, request.viewer_side)
    solved.colour = np.empty((0, 0, 3), np.uint16)  # albedo.png is written: free the colour
    if report:
        report(0.6, "wrote maps and images")
    solution = solved.solution
    h, w = solution.albedo.shape
    ok = prep.mask & (solution.inliers >= 3)
    step = max(1, w // THUMB_WIDTH)
    thumbnail = np.array(solution.normal[::step, ::step])
    sample = solution.residual[::4, ::4][ok[::4, ::4]]
    sample = sample[sample > 0]
    extra: dict[str, Any] = {
        "full_maps": request.full_maps,
        "residual_median": round(float(np.median(sample)), 6) if sample.size else None,
        # albedo.png's white level: its code 255 is this linear albedo (formats/source.py)
        "albedo_png_white": float(f"{solved.white:.6g}") if solved.white is not None
        else float(f"{export.albedo_scale(solution.albedo[::4, ::4][prep.mask[::4, ::4]]):.6g}")}
    maker = solved.depth
    if (request.depth or request.mesh or maker.always) and (ok.any() or maker.always):
        normal = solution.normal
        solved.solution = solution = None  # residual and inliers are written: free them
        z = maker.make(normal, ok)
        if viewer is not None:
            viewer.add_depth(z, ok)
        if request.full_maps:
            files["depth"] = export.write_npy(out / "depth.npy", z)
        else:
            files["depth_png"], extra["depth_png"] = export.write_depth_png(
                out / "depth.png", z, ok)
        if request.mesh:
            files["mesh"] = maker.mesh(out / "mesh.ply", normal, z, ok)
        del normal, z
    elif request.depth or request.mesh:
        raise SolveInputError(f"{prep.inputs.folder}: no pixel could be solved; no depth")
    timings = prep.timings
    timings["write_s"] = time.perf_counter() - t2
    timings["total_s"] = time.perf_counter() - prep.started
    inputs, unit = prep.inputs, solved.lights.unit
    meta = {"method": request.method, "input": str(inputs.folder),
            "images": [p.name for p in inputs.images], "leds": inputs.leds,
            "ambient": inputs.ambient.name if inputs.ambient else None,
            "linearisation": prep.linearisation,
            "lights": unit.round(6).tolist(), "lights_source": solved.lights.source,
            "light_condition_number": round(condition_number(unit), 4),
            "mask": prep.mask_label, "mask_pixels": int(prep.mask.sum()),
            "solved_pixels": int(ok.sum()), "width": w, "height": h,
            "preview_scale": request.scale, "depth_units": maker.units,
            "flagged_share": round(float(np.mean(prep.flagged)), 6) if prep.flagged else None,
            "flagged_share_per_image": prep.flagged,
            "cross_polarised": crossed(inputs, request),
            "timings": {k: round(v, 4) for k, v in timings.items()}, **extra,
            **prep.provenance,
            **solved.meta,
            "warnings": [w.to_json() for w in
                         prep.warnings + sanity.solved_warning(int(ok.sum()),
                                                               int(prep.mask.sum()))]}
    files["result"] = atomic_write_json(out / "result.json", meta)
    if progress is not None:
        progress(1.0, "done")
    return SolveResult(out_dir=out, files=files, shape=(h, w), method=request.method,
                       timings=timings, meta=meta, thumbnail=thumbnail, viewer=viewer)


def _viewer_maps(prep: Prepared, solved: Solved, long_side: int | None) -> Reduced | None:
    """The maps reduced for the viewer page while they are in memory (viewer/reduced.py),
    None unless asked; the white level is albedo.png's."""
    if long_side is None:
        return None
    s = solved.solution
    white = solved.white if solved.white is not None else export.albedo_scale(
        s.albedo[::4, ::4][prep.mask[::4, ::4]])
    return from_solution(s.normal, s.albedo, solved.colour, s.residual, s.inliers, white,
                         long_side, prep.pictures)


# Our threads are the parallelism: BLAS threads woken by any product on the way would spin
# against them (2 % of the CPU of an 18 MP solve, measured with perf).
@threadpool_limits.wrap(limits=1, user_api="blas")
def solve_folder(input_dir: str | Path, out_dir: str | Path | None = None, method: str = "ls",
                 lights: str | Path | np.ndarray | None = None, mask: str | Path | None = None,
                 auto_mask_mode: str = "threshold", preview_scale: int | None = None,
                 depth: bool = False, mesh: bool = False,
                 progress: Progress | None = None,
                 cancel: CancelFlag | None = None, thresholds: Thresholds = DEFAULT_THRESHOLDS,
                 robust: RobustOptions = DEFAULT_ROBUST, calibration: str | Path | None = None,
                 distance: float | None = None, fit_distance: bool = True,
                 full_maps: bool = True, near_method: str = "robust",
                 viewer_side: int | None = None,
                 cross_polarised: bool | None = None) -> SolveResult:
    """Solve `input_dir` with `method` ("ls", "robust" or "near") and write into `out_dir`
    (default input_dir/results); `preview_scale` 2, 4 or 8 decodes at reduced size. `near`
    needs `calibration` (a rig file) and starts at `distance` mm (default: the rig file's
    working_distance_mm, else 300), fits each pixel by `near_method` ("ls" or "robust") and
    always writes depth. `full_maps` False writes the compact results (export.py) instead of
    the float maps. `viewer_side` (a long side in pixels) also hands back the maps reduced
    for the viewer page (SolveResult.viewer, for page.write_viewer).
    `cross_polarised` (None: as session.json records it) tells the robust fit that no
    highlights are expected (robust.py)."""
    family = FAMILIES.get(method)
    if family is None:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(ALL_METHODS)}")
    if near_method not in (*METHODS, MATERIALS_METHOD):
        raise ValueError(f"unknown near-light estimator {near_method!r}; choose from "
                         f"{', '.join(METHODS)}")
    request = SolveRequest(method, lights, mask, auto_mask_mode, preview_scale or 1, depth,
                           mesh, thresholds, robust, calibration, distance, fit_distance,
                           full_maps, near_method, viewer_side,
                           cross_polarised)
    prep = prepare(input_dir, out_dir, family, request, progress, cancel)
    # Everything is written aside and replaces the previous results only once complete.
    final, prep.out = prep.out, staging.open_staging(prep.out, prep.inputs.folder)
    try:
        t1 = time.perf_counter()
        solved = family.solve(prep, request, _stage(progress, 0.45, 0.8), cancel)
        prep.timings["solve_s"] = time.perf_counter() - t1
        gc.collect()  # the stack is gone: give its memory back before the writes
        if cancel is not None and cancel.is_set():
            raise Cancelled("solve cancelled")
        result = write_results(prep, solved, request, progress)
    except OSError as err:
        staging.discard(final)
        raise staging.output_error(err, final) from err
    except BaseException:
        staging.discard(final)
        raise
    try:
        result.files = staging.publish(final, result.files)
    except OSError as err:
        raise staging.output_error(err, final) from err
    result.out_dir = final
    return result


def expected_provenance(input_dir: str | Path, method: str = "ls", preview_scale: int | None = None,
                        **options: Any) -> dict[str, Any]:
    """What `solve_folder(input_dir, method=method, preview_scale=..., **options)` would
    record in result.json (provenance.py), without solving: reads the folder and hashes its
    inputs (SolveInputError where one no longer matches session.json)."""
    request = SolveRequest(method=method, scale=preview_scale or 1, **options)
    return provenance(read_folder(input_dir, lights=request.lights), request)


def _solve_streamed(out: Path, stack: Stack, unit: np.ndarray, mask: np.ndarray, white: float,
                    method: str, robust: RobustOptions, progress: Progress | None,
                    cancel: CancelFlag | None, images, full_maps: bool
                    ) -> tuple[Solution, dict[str, Path]]:
    """solve_stack with the maps streamed into their files as their rows are solved
    (stream.py), so the writes overlap the solve; albedo.png streams too, its white level
    `white` taken beforehand from a 1/16 sample fitted the same way (grid_albedo). Each file
    is written and synced under a temporary name; all are renamed into place together once
    the whole solve stands and every file is synced (a rename waits for the journal while
    other files' fsyncs run: up to 0.12 s each at 18 MP). A failure or a cancel leaves none of
    them behind."""
    mapped: dict[str, export.MappedNpy] = {}

    def in_file(name: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
        mapped[name] = export.MappedNpy(out / f"{name}.npy", shape, dtype)
        return mapped[name].array

    solution = empty_solution(stack.shape, stack.count, in_file if full_maps else None)
    rows = RowWatermark(stack.band_rows, stack.shape[0])
    jobs = _map_jobs(out, solution, stack.colour, mask, images, unit, full_maps, rows.wait,
                     white, mapped)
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


def _map_jobs(out: Path, solution: Solution, colour: np.ndarray, mask: np.ndarray, images,
              unit: np.ndarray, full_maps: bool, ready=None, white: float | None = None,
              mapped: dict[str, export.MappedNpy] | None = None
              ) -> dict[str, Callable[[], Any]]:
    """One writer per result file. Full results: the float maps as .npy and stored PNGs;
    compact ones (the device's default, about a fifth of the bytes): deflated normal.png,
    albedo.png, residual.png and inliers.png. With `ready` the writers stream rows as they
    are solved and leave staged files for the caller to commit; the float maps then already
    lie in their files (`mapped`), and their writers only sync them as their rows come."""
    stage = ready is not None
    compress = not full_maps
    jobs: dict[str, Callable[[], Any]] = {
        "normal_png": lambda: export.write_normal_png(out / "normal.png", solution.normal,
                                                      solution.inliers, ready, stage,
                                                      compress),
        "albedo_png": lambda: export.write_albedo_png(out / "albedo.png", solution.albedo,
                                                      colour, mask, ready, white, stage,
                                                      compress),
        "lp": lambda: export.write_lp(out / "lights.lp", images, unit, stage=stage,
                                      folder=staging.final_folder(out))}
    if not full_maps:
        jobs["residual_png"] = lambda: export.write_residual_png(
            out / "residual.png", solution.residual, solution.inliers, ready, stage)
        jobs["inliers_png"] = lambda: export.write_inliers_png(
            out / "inliers.png", solution.inliers, ready, stage)
        return jobs
    if stage and not mapped:
        raise ValueError("a streamed solve stores its float maps in their files (MappedNpy)")
    for name in ("normal", "albedo", "residual", "inliers"):
        if mapped:
            jobs[name] = lambda name=name: mapped[name].finish(ready)
        else:
            jobs[name] = lambda name=name: export.write_npy(out / f"{name}.npy",
                                                            getattr(solution, name))
    return jobs


def _write_maps(out: Path, solution: Solution, colour: np.ndarray, mask: np.ndarray, images,
                unit: np.ndarray, full_maps: bool) -> dict[str, Path]:
    """The maps, their PNGs and the .lp file on two threads (file I/O and zlib release the
    GIL), the normal map's files on one, the rest on the other."""
    jobs = _map_jobs(out, solution, colour, mask, images, unit, full_maps)
    first = {k: jobs.pop(k) for k in ("normal", "normal_png") if k in jobs}
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda group: {k: job() for k, job in group.items()},
                                [first, jobs]))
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
