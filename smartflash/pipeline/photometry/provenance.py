"""What a result was computed from: recorded in result.json, so that re-processed results are
told apart and a batch (`smartflash batch --resume`) skips the ones that are up to date.

    "inputs":      {name: sha256} of every file the solve reads (lit frames, ambient frames,
                   lights file, mask file); names relative to the input folder
    "options":     the solve's settings that change its output
    "calibration": {"file", "sha256"} of the calibration file the solve read (every method
                   reads it: near its LED positions, robust its camera, all of them its
                   response curve and white balance), or null
    "response":    {"source", "sha256", "method"} of the measured response curve that
                   linearises 8-bit frames (the calibration's "response"), or null (sRGB)

The images of an appliance session are verified against the sha256 its manifest recorded at
capture (dataset.read_folder, before anything is decoded); those digests are reused here.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from smartflash.core.atomic import sha256_file
from smartflash.pipeline.calibration.response import read_calibration
from smartflash.pipeline.photometry.dataset import SolveInput
from smartflash.pipeline.photometry.errors import SolveInputError

KEYS = ("method", "inputs", "options", "calibration", "response")


def _name(folder: Path, path: Path) -> str:
    """`path` relative to the input folder where it lies inside it, else absolute."""
    path, folder = path.resolve(), folder.resolve()
    return path.relative_to(folder).as_posix() if path.is_relative_to(folder) else str(path)


def input_digests(inputs: SolveInput, lights_file: Path | None,
                  mask_file: Path | None) -> dict[str, str]:
    """sha256 of the files solved (every frame of each LED and the ambient frames, in the
    role the solve reads: the RAW where there is one) and of the lights and mask files; those
    read_folder verified against session.json are not read again."""
    files = [*(p for frames in inputs.frames for p in frames), *inputs.ambient_frames,
             *(p for p in (lights_file, mask_file) if p is not None)]
    digests: dict[str, str] = {}
    for path in files:
        name = _name(inputs.folder, path)
        try:
            digests[name] = inputs.digests.get(name) or sha256_file(path)
        except OSError as err:
            raise SolveInputError(f"{path}: not readable ({err.strerror or err})") from None
    return digests


def options_record(request: Any) -> dict[str, Any]:
    """The settings of a solve request (api.SolveRequest) that change its output, as JSON
    values (the near-light ones only for `near`; lights given as an array are recorded here,
    a lights file among the inputs)."""
    record: dict[str, Any] = {"auto_mask": request.auto_mask_mode,
                              "preview_scale": request.scale,
                              "depth": bool(request.depth or request.mesh
                                            or request.method == "near"),
                              "mesh": bool(request.mesh),
                              "thresholds": asdict(request.thresholds),
                              "robust": asdict(request.robust),
                              "full_maps": bool(request.full_maps),
                              "cross_polarised": request.cross_polarised}
    if request.method == "near":
        record.update(distance_mm=request.distance, fit_distance=request.fit_distance,
                      near_method=request.near_method)
    elif request.lights is not None and not isinstance(request.lights, str | Path):
        record["lights"] = np.asarray(request.lights, float).round(9).tolist()
    return record


def calibration_record(calibration: str | Path | None) -> dict[str, str] | None:
    """The calibration file a solve read and its sha256."""
    if calibration is None:
        return None
    path = Path(calibration)
    try:
        return {"file": str(path), "sha256": sha256_file(path)}
    except OSError as err:
        raise SolveInputError(f"{path}: not readable ({err.strerror or err})") from None


def response_record(calibration: str | Path | None) -> dict[str, str] | None:
    """The response curve a calibration file carries: its source, the sha256 of its JSON
    (canonical: sorted keys, no spaces) and the fit's method; None without one."""
    if calibration is None:
        return None
    data = read_calibration(calibration).get("response")
    if data is None:
        return None
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return {"source": str(calibration),
            "sha256": hashlib.sha256(text.encode("utf-8")).hexdigest(),
            "method": str(data.get("method", "")) if isinstance(data, dict) else ""}


def provenance(inputs: SolveInput, request: Any) -> dict[str, Any]:
    """The record result.json keeps (module docstring) for `request` (api.SolveRequest) on
    `inputs`: the lights file counts for the distant methods; the calibration and its
    response curve for every method that was given one."""
    lights_file = None
    if request.method != "near":
        lights_file = (Path(request.lights) if isinstance(request.lights, str | Path)
                       else inputs.lights_file if request.lights is None else None)
    mask_file = Path(request.mask) if request.mask is not None else inputs.mask_file
    return {"method": request.method, "inputs": input_digests(inputs, lights_file, mask_file),
            "options": options_record(request),
            "calibration": calibration_record(request.calibration),
            "response": response_record(request.calibration)}


def same_provenance(result: dict[str, Any], current: dict[str, Any]) -> bool:
    """True when a result.json records exactly `current`'s inputs, method, options,
    calibration hash and response hash (the files' names may differ)."""
    def digest(value: object) -> object:
        return value.get("sha256") if isinstance(value, dict) else value

    def key(record: dict[str, Any]) -> tuple:
        return (record.get("method"), record.get("inputs"), record.get("options"),
                digest(record.get("calibration")), digest(record.get("response")))
    return all(k in result for k in KEYS) and key(result) == key(current)
