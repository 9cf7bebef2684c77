"""Camera intrinsics from ChArUco board views (Zhang 2000 via cv2.calibrateCamera).

Views with too few corners are skipped, views whose reprojection error stands out are rejected
and the calibration is redone; too few views or corners that leave parts of the frame empty are
refused with a message saying what to shoot next. The result carries the camera/lens/focal
metadata, because a change of focus or zoom invalidates it, and the covariance of its free
parameters, sigma^2 (J^T J)^-1 of the reprojection fit over the intrinsics and every view's
pose, marginalised to the intrinsics (Hartley & Zisserman, "Multiple View Geometry", 2nd ed.,
5.2), which the light calibration propagates into its LED uncertainties.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image

from smartflash.core.atomic import atomic_write_json
from smartflash.core.documents import Arr, Num, Obj, Opt, Str, load_json
from smartflash.pipeline.calibration.board import BoardSpec
from smartflash.pipeline.calibration.detect import BoardDetection, BoardDetector
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.images import read_grey8

INTRINSICS_VERSION = 1
MIN_CORNERS = 12
COVERAGE_GRID = (4, 3)
# k1, k2 only: the model of a DSLR prime; tangential terms trade off against the principal point.
DEFAULT_FLAGS = cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3
# The parameters in cv2.projectPoints' Jacobian order after rvec and tvec (columns 6..14), and
# the calibrateCamera flag that holds each fixed.
PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
_FIXED_BY = {"fx": cv2.CALIB_FIX_FOCAL_LENGTH, "fy": cv2.CALIB_FIX_FOCAL_LENGTH,
             "cx": cv2.CALIB_FIX_PRINCIPAL_POINT, "cy": cv2.CALIB_FIX_PRINCIPAL_POINT,
             "k1": cv2.CALIB_FIX_K1, "k2": cv2.CALIB_FIX_K2, "p1": cv2.CALIB_ZERO_TANGENT_DIST,
             "p2": cv2.CALIB_ZERO_TANGENT_DIST, "k3": cv2.CALIB_FIX_K3}


@dataclass
class ViewResult:
    """One board view used (or rejected) by the calibration."""

    path: str
    corners: int
    rms_px: float | None = None
    rvec: list[float] | None = None
    tvec: list[float] | None = None
    rejected: str | None = None


@dataclass
class Intrinsics:
    """K, distortion (OpenCV order), image size, fit quality and camera metadata."""

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    rms_px: float = 0.0
    views: list[ViewResult] = field(default_factory=list)
    camera: dict[str, Any] = field(default_factory=dict)
    date: str = ""
    params: tuple[str, ...] = ()
    covariance: np.ndarray | None = None

    def to_json(self) -> dict[str, Any]:
        out = {"version": INTRINSICS_VERSION, "kind": "intrinsics",
               "K": np.asarray(self.K, float).tolist(),
               "dist": np.asarray(self.dist, float).ravel().tolist(),
               "image_size": list(self.image_size), "rms_px": self.rms_px,
               "camera": self.camera, "date": self.date,
               "views": [vars(v) for v in self.views]}
        if self.covariance is not None:
            out["covariance"] = {"params": list(self.params),
                                 "matrix": np.asarray(self.covariance, float).tolist()}
            out["sigma"] = dict(zip(self.params, self.sigma.tolist(), strict=True))
        return out

    @property
    def sigma(self) -> np.ndarray:
        """1-sigma of each free parameter (in `params` order); empty without a covariance."""
        if self.covariance is None:
            return np.zeros(0)
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    def shifted(self, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K, dist) with the free parameters moved by `delta` (in `params` order)."""
        values = np.zeros(len(PARAMS))
        dist = np.zeros(max(5, len(np.ravel(self.dist))))
        dist[:len(np.ravel(self.dist))] = np.ravel(self.dist)
        values[:4] = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        values[4:] = dist[[0, 1, 2, 3, 4]]
        for name, d in zip(self.params, delta, strict=True):
            values[PARAMS.index(name)] += d
        K = np.array(self.K, float)
        K[0, 0], K[1, 1], K[0, 2], K[1, 2] = values[:4]
        dist[:5] = values[4:]
        return K, dist

    def save(self, path: str | os.PathLike[str]) -> Path:
        return atomic_write_json(path, self.to_json())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Intrinsics:
        """Read an intrinsics file, or any rig/calibration file with K and dist."""
        data = load_json(path, CalibrationError, INTRINSICS_SCHEMA, "intrinsics file",
                         unreadable="not an intrinsics file")
        try:
            K = np.asarray(data["K"], float)
            dist = np.asarray(data.get("dist", [0.0] * 5), float).ravel()
        except FileNotFoundError:
            raise CalibrationError(f"{path}: intrinsics file not found") from None
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise CalibrationError(f"{path}: not an intrinsics file ({err})") from None
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or not np.all(np.isfinite(dist)):
            raise CalibrationError(f"{path}: K must be 3x3 and K/dist finite")
        size = data.get("image_size") or [0, 0]
        params, cov = _covariance_from(path, data.get("covariance"))
        return cls(K=K, dist=dist, image_size=(int(size[0]), int(size[1])),
                   rms_px=float(data.get("rms_px", 0.0)), camera=dict(data.get("camera", {})),
                   date=str(data.get("date", "")), params=params, covariance=cov)


# What Intrinsics.load relies on (a rig or calibration file holds these keys too).
INTRINSICS_SCHEMA = Obj({"K": Arr(Arr(Num(), 3, 3), 3, 3), "dist": Arr(Num(), 0, 14),
                         "image_size": Opt(Arr(Num(0, 1e6, integer=True), 2, 2)),
                         "rms_px": Num(0), "camera": Obj(), "date": Str()},
                        required=("K",))


def _covariance_from(path: str | os.PathLike[str], record: Any
                     ) -> tuple[tuple[str, ...], np.ndarray | None]:
    """The (params, matrix) of a file's "covariance" entry; none when the file has none."""
    if record is None:
        return (), None
    try:
        params = tuple(str(p) for p in record["params"])
        matrix = np.asarray(record["matrix"], float)
    except (KeyError, TypeError, ValueError) as err:
        raise CalibrationError(f"{path}: covariance is not params + matrix ({err})") from None
    if (any(p not in PARAMS for p in params) or len(set(params)) != len(params)
            or matrix.shape != (len(params), len(params)) or not np.all(np.isfinite(matrix))):
        raise CalibrationError(f"{path}: covariance must be a finite square matrix over "
                               f"distinct parameters of {', '.join(PARAMS)}")
    return params, matrix


def free_params(flags: int) -> tuple[str, ...]:
    """The intrinsic parameters cv2.calibrateCamera estimates under `flags`."""
    if flags & cv2.CALIB_FIX_ASPECT_RATIO:
        raise ValueError("CALIB_FIX_ASPECT_RATIO couples fx and fy: no covariance model for it")
    return tuple(p for p in PARAMS if not flags & _FIXED_BY[p])


def intrinsics_covariance(detections: Sequence[BoardDetection], rvecs: Sequence[np.ndarray],
                          tvecs: Sequence[np.ndarray], K: np.ndarray, dist: np.ndarray,
                          params: tuple[str, ...]) -> np.ndarray:
    """Covariance of the free intrinsics (`params`): sigma^2 (J^T J)^-1 over the intrinsics
    and all view poses (cv2.projectPoints' analytic Jacobian), intrinsics block, sigma^2 the
    residual variance per coordinate."""
    cols = [6 + PARAMS.index(p) for p in params]
    n_int, n_view = len(params), len(detections)
    blocks, residuals = [], []
    for v, (det, rvec, tvec) in enumerate(zip(detections, rvecs, tvecs, strict=True)):
        proj, jac = cv2.projectPoints(det.object_points.astype(np.float64), rvec, tvec, K, dist)
        rows = np.zeros((len(jac), n_int + 6 * n_view))
        rows[:, :n_int] = jac[:, cols]
        rows[:, n_int + 6 * v:n_int + 6 * v + 6] = jac[:, :6]
        blocks.append(rows)
        residuals.append((proj.reshape(-1, 2) - det.image_points).ravel())
    J, r = np.concatenate(blocks), np.concatenate(residuals)
    dof = max(len(r) - J.shape[1], 1)
    cov = np.linalg.pinv(J.T @ J) * float(r @ r) / dof
    return cov[:n_int, :n_int]


def camera_metadata(path: Path) -> dict[str, Any]:
    """Camera model, lens and focal length from EXIF where the file has them."""
    try:
        exif = Image.open(path).getexif()
    except OSError:
        return {}
    sub = exif.get_ifd(0x8769)
    meta: dict[str, Any] = {}
    for key, tag, source in (("make", 0x010F, exif), ("model", 0x0110, exif),
                             ("lens", 0xA434, sub), ("focal_length_mm", 0x920A, sub)):
        if tag in source:
            value = source[tag]
            meta[key] = float(value) if key == "focal_length_mm" else str(value).strip("\0 ")
    return meta


def _coverage_gaps(detections: Sequence[BoardDetection], size: tuple[int, int]) -> list[str]:
    """Names of the coverage-grid cells of the frame that no corner falls in."""
    cols, rows = COVERAGE_GRID
    hit = np.zeros((rows, cols), bool)
    for det in detections:
        cx = np.clip((det.image_points[:, 0] / size[0] * cols).astype(int), 0, cols - 1)
        cy = np.clip((det.image_points[:, 1] / size[1] * rows).astype(int), 0, rows - 1)
        hit[cy, cx] = True
    names_y = ["top", "middle", "bottom"] if rows == 3 else [f"row {r}" for r in range(rows)]
    return [f"{names_y[r]} {'left' if c < cols / 2 else 'right'} (cell {c},{r})"
            for r in range(rows) for c in range(cols) if not hit[r, c]]


def _tilt_deg(rvec: np.ndarray) -> float:
    R, _ = cv2.Rodrigues(rvec)
    return float(np.degrees(np.arccos(np.clip(abs(R[2, 2]), 0.0, 1.0))))


def calibrate_intrinsics(image_paths: Sequence[str | os.PathLike[str]], board: BoardSpec, *,
                         min_views: int = 6, flags: int = DEFAULT_FLAGS,
                         outlier_factor: float = 3.0, camera: dict[str, Any] | None = None
                         ) -> Intrinsics:
    """Calibrate from board views; raises CalibrationError saying which views or shots are missing.

    A view is rejected when its rms exceeds `outlier_factor` x the median view rms (and 0.5 px);
    the calibration is then repeated without it.
    """
    detector = BoardDetector(board)
    views: list[ViewResult] = []
    used: list[tuple[Path, BoardDetection]] = []
    size: tuple[int, int] | None = None
    for raw in image_paths:
        path = Path(raw)
        det = detector.detect(read_grey8(path))
        if size is None:
            size = det.image_size
        elif det.image_size != size:
            raise CalibrationError(f"{path}: image size {det.image_size} differs from the "
                                   f"first view's {size}")
        if len(det) < MIN_CORNERS:
            views.append(ViewResult(str(path), len(det), rejected=f"only {len(det)} corners"))
            continue
        used.append((path, det))
    if size is None:
        raise CalibrationError("intrinsics: no images given")
    if len(used) < min_views:
        missing = [v.path for v in views]
        raise CalibrationError(
            f"intrinsics: {len(used)} usable board views, need {min_views}; "
            + (f"no board found in: {', '.join(missing)}; " if missing else "")
            + "shoot more views of the whole board, tilted 20-45 degrees in different directions")
    gaps = _coverage_gaps([d for _, d in used], size)
    if len(gaps) > 2:
        raise CalibrationError("intrinsics: poor coverage, no corners in the " + "; ".join(gaps)
                               + "; shoot views with the board in those parts of the frame")
    rejected: dict[Path, str] = {}
    while True:
        active = [(p, d) for p, d in used if p not in rejected]
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
            [d.object_points.astype(np.float32) for _, d in active],
            [d.image_points.astype(np.float32) for _, d in active], size, None, None, flags=flags)
        per_view = []
        for (_, d), rvec, tvec in zip(active, rvecs, tvecs, strict=True):
            proj, _ = cv2.projectPoints(d.object_points, rvec, tvec, K, dist)
            per_view.append(float(np.sqrt(np.mean(np.sum(
                (proj.reshape(-1, 2) - d.image_points) ** 2, axis=1)))))
        limit = max(outlier_factor * float(np.median(per_view)), 0.5)
        worst = int(np.argmax(per_view))
        if per_view[worst] <= limit or len(active) <= min_views:
            break
        rejected[active[worst][0]] = f"rms {per_view[worst]:.3f} px > {limit:.3f} px"
    tilts = [_tilt_deg(r) for r in rvecs]
    if max(tilts) < 10.0:
        raise CalibrationError(f"intrinsics: all views are nearly frontal (max tilt "
                               f"{max(tilts):.1f} deg); shoot views tilted 20-45 degrees")
    for path, det in used:
        if path in rejected:
            views.append(ViewResult(str(path), len(det), rejected=rejected[path]))
    for (path, det), rvec, tvec, err in zip(active, rvecs, tvecs, per_view, strict=True):
        views.append(ViewResult(str(path), len(det), rms_px=err,
                                rvec=[float(v) for v in rvec.ravel()],
                                tvec=[float(v) for v in tvec.ravel()]))
    meta = camera_metadata(used[0][0])
    meta.update(camera or {})
    params = free_params(flags)
    cov = intrinsics_covariance([d for _, d in active], rvecs, tvecs, K, dist, params)
    return Intrinsics(K=K, dist=dist.ravel(), image_size=size, rms_px=float(rms), views=views,
                      camera=meta, date=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
                      params=params, covariance=cov)
