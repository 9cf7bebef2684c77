"""How far to trust a result: good / fair / poor, with the reasons, in result.json.

A result can look clean (every pixel solved, a small fit residual) and still be wrong by many
degrees: with the nominal LED ring instead of a calibration the twin's sphere came out 17.7 deg
mean error with a 0.41 % fit residual, against 0.54 deg and 0.33 % with the calibration
(bench/bench_trust.py). So the grade is the worst of two kinds of evidence:

- what the result measures (result.json): the share of the mask solved (`coverage`), the
  median fit residual relative to the albedo, the spread of the light directions (the
  condition number of the lights matrix: a ring that is too narrow cannot tell tilt from
  brightness), the share of samples clipped, and the solve's `warnings` ({"code",
  "message"} each, where the solve adds them);
- what its calibration says: none (nominal LED positions: "uncalibrated", always poor), older
  than `calibration.max_age_days` (one grade down: the ring may have been knocked), taken at
  another focal length or focus distance (poor: the LED positions relative to the camera
  moved with the lens) or at another resolution (poor: its K does not apply).

The reasons are short (at most 13 characters each: the OLED's result page shows them beside
the thumbnail), in words a person holding the camera can act on.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from smartflash.core import outpath
from smartflash.core.atomic import atomic_write_bytes, json_bytes
from smartflash.core.documents import load_json

GRADES = ("good", "fair", "poor")
RESULT = "result.json"
SESSION = "session.json"

# Thresholds: (fair above, poor above), from the twin at 324x216 (bench/bench_trust.py):
# calibrated, the sphere, glossy sphere, relief plate and blocks solve 100 % with a 0.33-0.38 %
# median residual (0.5-5.9 deg mean error); with the nominal ring the residual is 0.41-0.44 %
# on the spheres but 3.0-3.1 % on the relief and the blocks (17.7-30.7 deg). A real camera's
# noise and a real surface's gloss add to the twin's residual, so the bands sit above it.
COVERAGE = (0.95, 0.80)             # solved share below these
RESIDUAL = (0.02, 0.05)             # median RMS residual / albedo above these
CONDITION = (15.0, 40.0)            # lights-matrix condition number (the ring: 7.97)
CLIPPED = (0.02, 0.10)              # share of samples flagged saturated
FOCAL_TOLERANCE = 0.02              # relative focal-length change that moves the LEDs
FOCUS_TOLERANCE = 0.10              # relative focus-distance change
DEFAULT_MAX_AGE_DAYS = 90.0


@dataclass
class Trust:
    """The grade, its reasons (short, plain) and whether a calibration was used."""

    grade: str
    reasons: list[str] = field(default_factory=list)
    calibrated: bool = False

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    def rows(self) -> list[str]:
        """The OLED's result rows: the grade, then the reasons."""
        return [f"trust: {self.grade}", *self.reasons]


def _worse(grade: str, other: str) -> str:
    return GRADES[max(GRADES.index(grade), GRADES.index(other))]


def _level(value: float | None, limits: tuple[float, float], below: bool = False) -> str:
    if value is None or not math.isfinite(value):
        return "good"
    fair, poor = limits
    if below:
        return "poor" if value < poor else "fair" if value < fair else "good"
    return "poor" if value > poor else "fair" if value > fair else "good"


def _optics(camera: dict[str, Any] | None) -> tuple[float | None, float | None]:
    camera = camera or {}
    focal, focus = camera.get("focal_length_mm"), camera.get("focus_distance_m")
    return (float(focal) if focal else None, float(focus) if focus else None)


def _differs(a: float | None, b: float | None, tolerance: float) -> bool:
    return a is not None and b is not None and abs(a - b) > tolerance * max(abs(b), 1e-9)


def _age_days(stamp: str | None, now: float) -> float | None:
    if not stamp:
        return None
    try:
        return (now - datetime.fromisoformat(stamp).timestamp()) / 86400.0
    except ValueError:
        return None


def grade_result(meta: dict[str, Any], coverage: float | None, residual: float | None, *,
                 calibration: dict[str, Any] | None, nominal: bool,
                 capture_camera: dict[str, Any] | None = None,
                 max_age_days: float = DEFAULT_MAX_AGE_DAYS,
                 now: float | None = None) -> Trust:
    """The trust of a result from its result.json (`meta`), its quality figures and the
    calibration it used (the rig JSON, or None with `nominal`: the nominal ring)."""
    now = time.time() if now is None else now
    grade, reasons = "good", []

    def note(level: str, reason: str) -> None:
        nonlocal grade
        if level != "good":
            grade = _worse(grade, level)
            reasons.append(reason)

    if nominal:
        note("poor", "uncalibrated")
    elif calibration is not None:
        age = _age_days(calibration.get("date"), now)
        if age is not None and age > max_age_days:
            note("fair" if grade == "good" else "poor", f"{age:.0f}-day calib")
        size = calibration.get("image_size")
        shape = (meta.get("width"), meta.get("height"))
        scale = meta.get("preview_scale") or 1
        if size and shape[0] and list(size) != [shape[0] * scale, shape[1] * scale] and \
                list(size) != list(shape):
            note("poor", "other size")
        cal_focal, cal_focus = _optics(calibration.get("optics"))
        focal, focus = _optics(capture_camera)
        if _differs(focal, cal_focal, FOCAL_TOLERANCE):
            note("poor", "other zoom")
        if _differs(focus, cal_focus, FOCUS_TOLERANCE):
            note("poor", "other focus")
    note(_level(coverage, COVERAGE, below=True), f"{100 * (coverage or 0):.0f}% solved")
    note(_level(residual, RESIDUAL), f"fit err {100 * (residual or 0):.1f}%")
    note(_level(meta.get("light_condition_number"), CONDITION), "lights narrow")
    note(_level(meta.get("flagged_share"), CLIPPED), f"{100 * meta.get('flagged_share', 0):.0f}%"
         " clipped")
    for warning in meta.get("warnings") or []:
        code = warning.get("code", "warning") if isinstance(warning, dict) else str(warning)
        note("fair", str(code).replace("_", " ")[:13])
    return Trust(grade, reasons, calibrated=not nominal)


EXIF_IFD, FOCAL_LENGTH, SUBJECT_DISTANCE = 0x8769, 0x920A, 0x9206


def exif_optics(image: Path) -> dict[str, float]:
    """Focal length (mm) and subject distance (m) from a JPEG's EXIF, where it has them."""
    from PIL import Image

    out: dict[str, float] = {}
    try:
        with Image.open(image) as picture:
            ifd = picture.getexif().get_ifd(EXIF_IFD)
    except (OSError, ValueError):
        return out
    for tag, key in ((FOCAL_LENGTH, "focal_length_mm"), (SUBJECT_DISTANCE, "focus_distance_m")):
        try:
            value = float(ifd[tag])
        except (KeyError, TypeError, ValueError, ZeroDivisionError):
            continue
        if math.isfinite(value) and value > 0:
            out[key] = value
    return out


def capture_optics(session_dir: Path) -> dict[str, Any]:
    """The lens state of a capture: its first JPEG's EXIF, else what the camera reported
    (session.json's camera: gphoto2's widgets, the twin's model); {} where neither says."""
    manifest = _read_json(session_dir / SESSION) or {}
    for record in manifest.get("images") or []:
        name = str(record.get("file", "")) if isinstance(record, dict) else ""
        if name.lower().endswith((".jpg", ".jpeg")) and "/" not in name and ".." not in name:
            found = exif_optics(session_dir / name)
            if found:
                return {**found, "source": "exif"}
            break
    camera = manifest.get("camera") or {}
    found = {key: camera[key] for key in ("focal_length_mm", "focus_distance_m")
             if isinstance(camera.get(key), int | float)}
    return {**found, "source": "camera"} if found else {}


def _read_json(path: Path) -> dict[str, Any] | None:
    """The object in `path`, read bounded (core/documents.py); None where missing or bad."""
    try:
        data = load_json(path, ValueError)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def attach_trust(result_dir: str | Path, session_dir: str | Path | None,
                 calibration: str | Path | None, *, nominal: bool,
                 max_age_days: float | None = None) -> Trust:
    """Grade the result in `result_dir` and store the grade in its result.json as `trust`
    ({"grade", "reasons", "calibrated"}); `session_dir`'s session.json gives the capture's
    camera (focal length, focus distance)."""
    from smartflash.pipeline.photometry.quality import quality_figures

    if max_age_days is None:
        from smartflash.core.config import load_config

        max_age_days = load_config().calibration.max_age_days
    result_dir = Path(result_dir)
    meta = _read_json(result_dir / RESULT) or {}
    figures = quality_figures(result_dir, meta)
    rig = _read_json(Path(calibration)) if calibration is not None else None
    trust = grade_result(meta, figures["coverage"], figures["residual"], calibration=rig,
                         nominal=nominal or (rig is None and calibration is not None),
                         capture_camera=capture_optics(Path(session_dir))
                         if session_dir is not None else None,
                         max_age_days=max_age_days)
    if meta:
        meta["trust"] = trust.to_json()
        data = json_bytes(meta)
        outpath.add_written(result_dir, RESULT, len(data))  # still the solve's own file
        atomic_write_bytes(result_dir / RESULT, data)
    return trust
