"""The camera's response curve, fitted from a bracket of a white card, and its inverse tables.

A DSLR's JPEG is not sRGB: its picture style adds a contrast curve that differs by camera,
style and firmware, and assuming sRGB bends every intensity (issue: 0.4 deg -> 3.4 deg on a
sphere). The inverse curve g(code) = exposure is recovered, up to scale, from frames of a
static scene (the gain step's white card) at several exposure times, per colour channel (the
loader inverts each channel by its own curve, load.py) and on the frames' luma Y' (for
auto-exposure's metering): response_fit.py fits ln g by Debevec & Malik's least squares with a
smoothness prior over every sampled pixel, which makes the curve unique where the frames' code
bands do not overlap (OpenCV's Robertson fit, used before, left a staircase periodic in log
exposure there, 12-14 % off on real cameras' curves, and a NaN when code 128 was never seen).
bracket_check.py refuses a bracket whose gaps the prior cannot bridge and reports the fit's
uncertainty, stored with the curve. The frames are subsampled (every k-th pixel, no averaging
across the board's ink edges) to about FIT_PIXELS pixels; each frame's time comes from the
camera's label by the APEX rule (core/shutter.py, `bracket_times`).

Samples from `top_code` = 0.98 x the bracket's clip code (250 of 255, the sRGB path's rule)
count as saturated and are left out of the fit, in every channel when one channel reaches it
(as the loader flags a pixel; on the twin's "standard" bracket the blue codes 246-250 came out
5-13 % high from samples whose green had clipped); code 0 (the black clip) too.

The tables map code -> linear uint16 with code 254's exposure at full scale (only a scale:
photometric stereo needs proportional values; the fit defines every code, the prior carrying
it over codes the bracket never showed), forced non-decreasing.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from smartflash.core.documents import Arr, Num, Obj, Opt, Str, load_json, validate
from smartflash.core.shutter import Shutter, grid_of
from smartflash.pipeline.calibration.bracket_check import check_coverage, uncertainty_of
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.response_fit import fit_channel
from smartflash.pipeline.image_read import read_image
from smartflash.pipeline.photometry.load import SENSOR_ROWS

METHOD = "debevec-malik-1997-all-pixels"
CLIP_SHARE = 0.98  # codes from 0.98 x the clip code count as saturated, as sRGB's from 250
FIT_PIXELS = 250_000
MIN_FRAMES = 5
MIN_STOPS = 4.0
DARK_CODE, BRIGHT_CODE = 40, 215  # the bracket must reach past both (median card code)
LOW_CODE = 1       # code 0 is the black clip: a sample there says only "this dark or darker"
_REF_CODE = 254
_CHANNELS = ("blue", "green", "red")


@dataclass(frozen=True)
class ResponseCurve:
    """Inverse response (256,) per BGR channel and for luma, linear relative exposure."""

    channels: np.ndarray   # (256, 3) float64, BGR
    luma: np.ndarray       # (256,) float64
    frames: int = 0
    stops: float = 0.0
    top_code: int = 250
    uncertainty: dict | None = None   # bracket_check.uncertainty_of, per channel

    # Samples from `top_code` up count as saturated (the solver skips them): 0.98 of the code
    # the bracket's clipped pixels reach, the rule the sRGB path applies (250 of 255). Curves
    # stored before it was measured say 240.
    @property
    def luma_lut(self) -> np.ndarray:
        """(256,) uint16: luma code -> linear, full scale at code 254."""
        return _table(self.luma)

    @property
    def colour_lut(self) -> np.ndarray:
        """(1, 256, 3) uint16 for cv2.LUT on BGR images."""
        return np.stack([_table(self.channels[:, c]) for c in range(3)], axis=1)[None]

    def to_json(self) -> dict:
        return {"method": METHOD, "frames": self.frames, "stops": round(self.stops, 3),
                "top_code": self.top_code,
                **({"uncertainty": self.uncertainty} if self.uncertainty else {}),
                "luma": _rounded(self.luma),
                **{name: _rounded(self.channels[:, c]) for c, name in enumerate(_CHANNELS)}}

    @classmethod
    def from_json(cls, data: object, source: str) -> ResponseCurve:
        """Parse a calibration file's "response"; CalibrationError names `source`."""
        try:
            luma = _curve(data["luma"])              # type: ignore[index]
            channels = np.stack([_curve(data[n]) for n in _CHANNELS], axis=1)  # type: ignore[index]
            return cls(channels, luma, int(data.get("frames", 0)),    # type: ignore[union-attr]
                       float(data.get("stops", 0.0)),                  # type: ignore[union-attr]
                       int(data.get("top_code", 240)),                 # type: ignore[union-attr]
                       data.get("uncertainty"))                        # type: ignore[union-attr]
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise CalibrationError(f"{source}: 'response' must hold 256 non-decreasing "
                                   f"numbers for luma, blue, green and red ({err})") from None


def _curve(values: object) -> np.ndarray:
    curve = np.asarray(values, dtype=np.float64)
    if curve.shape != (256,) or not np.all(np.isfinite(curve)) or np.any(np.diff(curve) < 0):
        raise ValueError("not 256 finite non-decreasing values")
    return curve


def _rounded(curve: np.ndarray) -> list[float]:
    return [float(f"{v:.6g}") for v in curve]


def _table(curve: np.ndarray) -> np.ndarray:
    scaled = curve / curve[_REF_CODE] * 65535.0
    return np.round(np.clip(scaled, 0.0, 65535.0)).astype(np.uint16)


def _normalised(x: np.ndarray) -> np.ndarray:
    """The fitted log exposure per code as exposure, non-decreasing, code 254 at 1 (the
    fit defines every code, so no code need have been sampled)."""
    x = np.maximum.accumulate(np.asarray(x, dtype=np.float64))
    g = np.exp(x - x[_REF_CODE])
    if not np.all(np.isfinite(g)):
        raise CalibrationError("response bracket: the fit did not converge")
    return g


def fit_response(frames: Sequence[np.ndarray], times_s: Sequence[float],
                 names: Sequence[str] | None = None) -> ResponseCurve:
    """The inverse response from 8-bit BGR `frames` of a static white card exposed for
    `times_s`; CalibrationError (naming the frames) when the bracket has no usable range."""
    names = list(names or [f"frame {k}" for k in range(len(frames))])
    if len(frames) != len(times_s) or len(frames) < MIN_FRAMES:
        raise CalibrationError(f"response bracket: need at least {MIN_FRAMES} frames with "
                               f"their exposure times, got {len(frames)}")
    times = np.asarray(times_s, dtype=np.float32)
    if not np.all(times > 0) or len(set(times.tolist())) != len(times):
        raise CalibrationError("response bracket: exposure times must be distinct and positive")
    stops = math.log2(float(times.max() / times.min()))
    if stops < MIN_STOPS:
        raise CalibrationError(f"response bracket spans {stops:.1f} stops; it needs at least "
                               f"{MIN_STOPS:g} (8 recommended): widen the shutter range")
    images = []
    for name, frame in zip(names, frames, strict=True):
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise CalibrationError(f"{name}: the response needs 8-bit colour frames "
                                   "(JPEG), not RAW or 16-bit")
        if frame.shape != frames[0].shape:
            raise CalibrationError(f"{name}: size differs from {names[0]}'s")
        images.append(np.ascontiguousarray(frame))
    medians = [float(np.median(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))) for f in images]
    if min(medians) > DARK_CODE or max(medians) < BRIGHT_CODE:
        raise CalibrationError(
            f"response bracket has no usable range: the card's median code runs from "
            f"{min(medians):.0f} to {max(medians):.0f} ({names[int(np.argmin(medians))]} to "
            f"{names[int(np.argmax(medians))]}); it must reach below {DARK_CODE} and above "
            f"{BRIGHT_CODE}: fill the frame with the white card and shift or widen the "
            "shutter range")
    step = max(1, int(math.ceil(math.sqrt(images[0].shape[0] * images[0].shape[1]
                                          / FIT_PIXELS))))
    images = [np.ascontiguousarray(f[::step, ::step]) for f in images]
    clip = int(images[int(np.argmax(times))].max())
    top = int(math.ceil(CLIP_SHARE * clip))
    seconds = times.astype(np.float64)
    # A sample where any channel reaches the top code is saturated in all of them, as the
    # loader flags it: past one raw channel's clip the others' codes are not the curve's.
    clipped = np.stack([f.max(axis=2).ravel() >= top for f in images])
    samples = [np.where(clipped, 255, np.stack([f[..., c].ravel() for f in images]))
               for c in range(3)]
    luma = np.where(clipped, 255,
                    np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY).ravel() for f in images]))
    fits = [fit_channel(s, seconds, LOW_CODE, top) for s in samples]
    luma_fit = fit_channel(luma, seconds, LOW_CODE, top)
    for name, fit in zip(_CHANNELS, fits, strict=True):
        check_coverage(fit, LOW_CODE, top, name)
    return ResponseCurve(np.stack([_normalised(f.x) for f in fits], axis=1),
                         _normalised(luma_fit.x), len(images), stops, top,
                         uncertainty_of([*fits, luma_fit], LOW_CODE, top))


def bracket_times(records: Sequence[dict], grid: int | None = None) -> list[float]:
    """Each frame's true exposure time: from the camera's label (`shutter_speed`) by the APEX
    rule on the camera's dial (`grid` steps per stop, bracket.json's `shutter_grid`; without
    it, the grid the bracket's own labels lie on), else a bare `shutter_s` taken as exact."""
    if grid is None:
        grid = grid_of(str(r["shutter_speed"]) for r in records if r.get("shutter_speed"))
    times = []
    for r in records:
        speed = Shutter.from_label(str(r["shutter_speed"]), grid) \
            if r.get("shutter_speed") else None
        times.append(speed.seconds if speed is not None else float(r["shutter_s"]))
    return times


def read_bracket(folder: str | os.PathLike[str]) -> tuple[list[np.ndarray], list[float],
                                                           list[str]]:
    """The JPEG frames of a bracket folder and their exposure times, from its
    `bracket.json` ({"shutter_grid": 3, "frames": [{"file": ..., "shutter_speed": "1/30",
    "shutter_s": ...}]}; the label wins over the seconds, bracket_times)."""
    folder = Path(folder)
    index = folder / "bracket.json"
    if not os.path.lexists(index):
        raise CalibrationError(f"{index}: no bracket index; write one listing each frame "
                               'and its exposure time: {"frames": [{"file": ..., '
                               '"shutter_s": ...}, ...]}')
    data = load_json(index, CalibrationError, BRACKET_SCHEMA, "bracket index",
                     max_bytes=1 << 20)
    records, grid = data["frames"], data.get("shutter_grid")
    try:
        times = bracket_times(records, int(grid) if grid else None)
    except ValueError as err:  # a label that is no shutter speed
        raise CalibrationError(f"{index}: not a bracket index ({err})") from None
    pairs = list(zip([folder / r["file"] for r in records], times, strict=True))
    frames = [read_image(path, cv2.IMREAD_COLOR | SENSOR_ROWS, CalibrationError,
                         "bracket frame") for path, _ in pairs]
    return frames, [t for _, t in pairs], [p.name for p, _ in pairs]


# bracket.json: each frame a file name in the folder and its exposure time (s).
BRACKET_SCHEMA = Obj({"frames": Arr(Obj({"file": Str(max_len=255, empty=False,
                                                     pattern=r"[^/\\]+"),
                                         "shutter_s": Num(1e-6, 3600),
                                         "shutter_speed": Opt(Str(max_len=32))},
                                        required=("file", "shutter_s")), 1, 1000),
                      "shutter_grid": Opt(Num(1, 3, integer=True))},
                     required=("frames",))


def fit_bracket_folder(folder: str | os.PathLike[str]) -> ResponseCurve:
    """`fit_response` of a bracket folder written by the gain step or the twin."""
    return fit_response(*read_bracket(folder))


_CURVE = Arr(Num(), 256, 256)
CALIBRATION_SCHEMA = Obj({"response": Opt(Obj(
    {"luma": _CURVE, **{name: _CURVE for name in _CHANNELS}, "frames": Num(0, 1e6),
     "stops": Num(0, 100), "top_code": Num(1, 255, integer=True)},
    required=("luma", *_CHANNELS))), "K": Arr(Arr(Num(), 3, 3), 3, 3),
    "dist": Arr(Num(), 0, 14)})


def read_calibration(path: str | os.PathLike[str]) -> dict:
    """A calibration file's JSON object; CalibrationError naming the file otherwise."""
    path = Path(path)
    data = load_json(path, CalibrationError, what="calibration file")
    if not isinstance(data, dict):
        raise CalibrationError(f"{path}: not a calibration file (a JSON object)")
    return validate(data, CALIBRATION_SCHEMA, path, CalibrationError)


def load_response(calibration: str | os.PathLike[str] | None) -> ResponseCurve | None:
    """The response curve of a calibration file, None when it has none (or no file)."""
    if calibration is None:
        return None
    data = read_calibration(calibration)
    if data.get("response") is None:
        return None
    return ResponseCurve.from_json(data["response"], str(calibration))
