"""The camera's response curve, fitted from a bracket of a white card, and its inverse tables.

A DSLR's JPEG is not sRGB: its picture style adds a contrast curve that differs by camera,
style and firmware, and assuming sRGB bends every intensity (issue: 0.4 deg -> 3.4 deg on a
sphere). Robertson, Borman & Stevenson ("Estimation-theoretic approach to dynamic range
enhancement using multiple exposures", J. Electronic Imaging 12(2), 2003) recover the inverse
curve g(code) = exposure, up to scale, from frames of a static scene taken at several exposure
times, by alternating maximum-likelihood estimates of the pixels' irradiances and of g over
every pixel: OpenCV's `CalibrateRobertson` (photo module) does the fit, per colour channel (the
loader inverts each channel by its own curve, load.py); a luma curve, fitted the same way on
the frames' luma Y', serves auto-exposure's metering. Debevec & Malik 1997
(`CalibrateDebevec`) fits a few sampled pixels with a smoothness prior; on the twin's
white-card bracket it bent the dark codes 12-25 % (code 8-15) where Robertson stays within 3 %
(code 3-240), so Robertson is used. A uniform card covers a code range only as wide as its
illumination varies, so the bracket must span the range itself: 8 stops in half stops. The
frames are subsampled (every k-th pixel, no averaging across the board's ink edges) to about
FIT_PIXELS pixels.

Near the clip Robertson's estimate is biased: a code's value is the mean exposure of the
samples that read it, and there noise brings down samples whose exposure lies past the clip
while their partners pushed up vanish into the clipped code (`_uncensored` takes them out:
on the twin's "standard" bracket code 250 +6.5 % -> +1.9 %, 252 +26 % -> +3 %). Samples
from `top_code` = 0.98 x the bracket's clip code (250 of 255, the sRGB path's rule) count
as saturated. Measured on the twin's sphere (324x216, near-light solve, the fitted curve):
the fixed top code of 240 the first version used dropped a valid sample in 19 % of the
pixels (0.99 -> 0.89 deg with the same curve; the exact inverse 0.96 -> 0.81 deg, as pure
sRGB JPEGs' 0.80 deg); the rest of the error is the sensor's noise and the 8-bit codes.

The tables map code -> linear uint16 with code 254's exposure at full scale (only a scale:
photometric stereo needs proportional values), codes the bracket never showed interpolated,
forced non-decreasing.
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
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.image_read import read_image
from smartflash.pipeline.photometry.load import SENSOR_ROWS

METHOD = "robertson-2003"
CLIP_SHARE = 0.98  # codes from 0.98 x the clip code count as saturated, as sRGB's from 250
FIT_PIXELS = 250_000
MIN_FRAMES = 5
MIN_STOPS = 4.0
DARK_CODE, BRIGHT_CODE = 40, 215  # the bracket must reach past both (median card code)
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
                       int(data.get("top_code", 240)))                 # type: ignore[union-attr]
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


def _normalised(g: np.ndarray) -> np.ndarray:
    """The fitted exposure per code, unseen codes interpolated, non-decreasing, code 254 at
    1."""
    g = np.asarray(g, dtype=np.float64).copy()
    seen = np.isfinite(g) & (g > 0)
    if seen.sum() < 2:
        raise ValueError("flat response")
    codes = np.arange(256)
    g[~seen] = np.interp(codes[~seen], codes[seen], g[seen])
    g = np.maximum.accumulate(g)
    if not g[_REF_CODE] > 0:
        raise ValueError("flat response")
    return g / g[_REF_CODE]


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
    fit = cv2.createCalibrateRobertson(30, 0.01)
    channels = fit.process(images, times.copy())[:, 0, :]
    luma_frames = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in images]
    luma = fit.process([cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in luma_frames],
                       times.copy())[:, 0, 1]
    seconds = times.astype(np.float64)
    channels = np.stack([_uncensored(channels[:, c], [f[..., c] for f in images], seconds, clip)
                         for c in range(3)], axis=1)
    luma = _uncensored(luma, luma_frames, seconds, clip)
    try:
        return ResponseCurve(np.stack([_normalised(channels[:, c]) for c in range(3)], axis=1),
                             _normalised(luma), len(images), stops,
                             int(math.ceil(CLIP_SHARE * clip)))
    except ValueError:
        raise CalibrationError("response bracket: the frames do not change with the exposure "
                               "time (is the camera in an automatic mode?)") from None


def _robertson_weights() -> np.ndarray:
    """OpenCV's Robertson weights (photo/src/calibrate.cpp): a Gaussian over the codes,
    shifted to 0 at codes 0 and 255."""
    e4 = math.exp(4.0)
    v = np.arange(256) / (255 / 4.0) - 2.0
    return e4 / (e4 - 1.0) * np.exp(-v * v) + 1.0 / (1.0 - e4)


_WEIGHTS = _robertson_weights()


def _clip_exposure(exposure: np.ndarray, clipped: np.ndarray) -> float:
    """The exposure past which a sample is as likely clipped as not: where the clipped
    samples below it number as many as the unclipped ones above it. Only the samples between
    the least clipped and the most unclipped exposure can move that point: those are sorted."""
    lo, hi = exposure[clipped].min(), exposure[~clipped].max()
    if lo > hi:
        return float(lo)
    near = (exposure >= lo) & (exposure <= hi)
    exposure, clipped = exposure[near], clipped[near]
    order = np.argsort(exposure, kind="stable")
    below = np.cumsum(clipped[order])
    above = np.cumsum(~clipped[order][::-1])[::-1]
    return float(exposure[order][int(np.argmax(below >= above))])


def _uncensored(g: np.ndarray, frames: Sequence[np.ndarray], times: np.ndarray,
                clip: int) -> np.ndarray:
    """Robertson's curve `g` with each code's value taken without the clip's censored tail.

    Robertson's g(z) is the mean modelled exposure of the samples that read z. Near the clip
    that mean takes in samples whose exposure lies past the clip and which read below it only
    by noise, while their partners that noise pushed up are lost in the clipped code: the top
    codes come out too high (on the twin's bracket 6 % at code 250, 25-45 % at 252-254). Here
    each code's mean is recomputed from the same samples less those whose modelled exposure
    (Robertson's pixel irradiance x time, OpenCV's weights) lies past the clip exposure, and
    g scaled by the ratio of the two means: codes the clip's noise does not reach keep their
    value exactly."""
    codes = np.stack([f.ravel() for f in frames]).astype(np.intp)
    t = times[:, None]
    weight = _WEIGHTS[codes]
    radiance = (weight * g[codes] * t).sum(axis=0) / np.maximum((weight * t * t).sum(axis=0),
                                                                 1e-30)
    exposure = radiance[None, :] * t
    clipped = codes >= clip
    known = np.broadcast_to(radiance > 0, codes.shape)   # pixels clipped or black throughout
    if not (clipped & known).any() or (known & ~clipped).sum() == 0:
        return g
    keep = exposure < _clip_exposure(exposure[known], clipped[known])
    n_all = np.bincount(codes.ravel(), minlength=256)
    n_kept = np.bincount(codes[keep], minlength=256)
    sum_all = np.bincount(codes.ravel(), exposure.ravel(), minlength=256)
    sum_kept = np.bincount(codes[keep], exposure[keep], minlength=256)
    ratio = np.ones(256)
    seen = (n_kept > 0) & (sum_all > 0)
    ratio[seen] = (sum_kept[seen] / n_kept[seen]) / (sum_all[seen] / n_all[seen])
    return np.asarray(g, dtype=np.float64) * ratio


def read_bracket(folder: str | os.PathLike[str]) -> tuple[list[np.ndarray], list[float],
                                                           list[str]]:
    """The JPEG frames of a bracket folder and their exposure times, from its
    `bracket.json` ({"frames": [{"file": ..., "shutter_s": ...}, ...]})."""
    folder = Path(folder)
    index = folder / "bracket.json"
    if not os.path.lexists(index):
        raise CalibrationError(f"{index}: no bracket index; write one listing each frame "
                               'and its exposure time: {"frames": [{"file": ..., '
                               '"shutter_s": ...}, ...]}')
    records = load_json(index, CalibrationError, BRACKET_SCHEMA, "bracket index",
                        max_bytes=1 << 20)["frames"]
    pairs = [(folder / r["file"], float(r["shutter_s"])) for r in records]
    frames = [read_image(path, cv2.IMREAD_COLOR | SENSOR_ROWS, CalibrationError,
                         "bracket frame") for path, _ in pairs]
    return frames, [t for _, t in pairs], [p.name for p, _ in pairs]


# bracket.json: each frame a file name in the folder and its exposure time (s).
BRACKET_SCHEMA = Obj({"frames": Arr(Obj({"file": Str(max_len=255, empty=False,
                                                     pattern=r"[^/\\]+"),
                                         "shutter_s": Num(1e-6, 3600)},
                                        required=("file", "shutter_s")), 1, 1000)},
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


BRACKET_STOPS = 8.0
BRACKET_STEP_STOPS = 0.5
BRACKET_TOP = 1.4   # the longest frame's card level, x full scale: its highlights clip


def bracket_speeds(choices: Sequence[str], full_scale_s: float, longest_s: float | None = None,
                   stops: float = BRACKET_STOPS, step: float = BRACKET_STEP_STOPS
                   ) -> list[tuple[str, float]]:
    """The camera's speeds for a bracket (choice, seconds), longest first: from the time that
    puts the card at BRACKET_TOP of full scale (`full_scale_s` x BRACKET_TOP, capped at
    `longest_s`, what the LEDs cover) down `stops` stops in steps of about `step`."""
    from smartflash.core.exposure import parse_seconds

    timed = sorted({(t, c) for c in choices if (t := parse_seconds(c)) is not None})
    if not timed:
        raise CalibrationError("response bracket: the camera lists no shutter speeds")
    top = full_scale_s * BRACKET_TOP
    if longest_s is not None:
        top = min(top, longest_s)
    picked: list[tuple[str, float]] = []
    for k in range(int(round(stops / step)) + 1):
        wanted = top / 2 ** (k * step)
        seconds, choice = min(timed, key=lambda tc: abs(math.log2(tc[0] / wanted)))
        if not picked or picked[-1][0] != choice:
            picked.append((choice, seconds))
    return picked
