"""Reading a solve's result.json back: bounded (core/documents.py) and checked against what
its readers rely on, so `report`, `batch --resume`, the viewer and the stick's collection
page never do arithmetic on a string a damaged or foreign result.json holds (issue 27).

The keys are those api.py writes (the solve command contract, DESIGN.md); keys not listed are
allowed, so a newer result stays readable.
"""

from __future__ import annotations

import os
from typing import Any

from smartflash.core.documents import (
    Arr,
    Bool,
    Num,
    Obj,
    Opt,
    Str,
    load_json,
    validate,
)

RESULT = "result.json"
_INT = Num(0, 10**12, integer=True)
_TEXT = Str(max_len=100_000)
WARNING = Obj({"code": Str(max_len=64, empty=False), "message": _TEXT},
              required=("code", "message"))
RESULT_SCHEMA = Obj({
    "method": Str(max_len=64), "input": _TEXT, "images": Arr(_TEXT), "leds": Arr(_INT),
    "ambient": Opt(_TEXT), "linearisation": Opt(_TEXT),
    "lights": Arr(Arr(Num(), 3, 3)), "lights_source": Opt(_TEXT),
    "light_condition_number": Opt(Num(0)), "mask": Opt(_TEXT),
    "mask_pixels": _INT, "solved_pixels": _INT,
    "width": Num(1, 10**6, integer=True), "height": Num(1, 10**6, integer=True),
    "preview_scale": Num(1, 8, integer=True), "depth_units": Opt(_TEXT),
    "flagged_share": Opt(Num(0, 1)), "flagged_share_per_image": Opt(Arr(Num(0, 1))),
    "cross_polarised": Opt(Bool()), "timings": Obj(values=Opt(Num())),
    "full_maps": Opt(Bool()), "residual_median": Opt(Num()),
    "inputs": Obj(values=Str(max_len=128)), "options": Obj(),
    "near": Opt(Obj({"distance_mm": Opt(Num()), "converged": Opt(Bool())})),
    # depth.png: z = offset + (code - 1) * step; a negative step draws near bright
    "depth_png": Obj({"offset": Num(), "step": Num()}, required=("offset", "step")),
    "warnings": Arr(WARNING, max_len=10_000),
}, required=("method", "width", "height"))


def read_result(path: str | os.PathLike[str], error: type[Exception]) -> dict[str, Any]:
    """A result.json that matches RESULT_SCHEMA; `error` naming the file and the key."""
    data = load_json(path, error, what="result file")
    return validate(data, RESULT_SCHEMA, path, error)


def try_read_result(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """read_result, or None where the file is missing, unreadable or does not match (a reader
    that then treats the session as unsolved: batch --resume solves it again)."""
    try:
        return read_result(path, ValueError)
    except ValueError:
        return None
