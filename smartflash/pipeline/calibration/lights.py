"""LED positions from K >= 2 mirror poses (or directions only from one), and the result file.

Each pose folder holds `ambient.*` and one frame per LED named by index. Per pose: the board
pose (IPPE + LM) from the ambient frame; per LED the spot in (LED - ambient) inside the mirror
window, validated (compact, of the expected size, absent from the other LEDs' frames; where
two blobs qualify, the one that agrees with the LED's other poses); the camera ray through the
spot is reflected by the mirror (second-surface traced exactly). A spot whose ray disagrees
with the LED's other rays is replaced by the blob where they predict it, or dropped. An LED
hidden in a pose (under the print, a thumb) or cut by the window edge is triangulated from the
poses that show it; only an LED usable in fewer than two poses is an error, naming the pose to
retake. Every LED is the least-squares intersection of its reflected rays, then all LEDs and
board poses are refined together (refine.py). The per-LED uncertainty is the 1-sigma of that
fit plus, where the intrinsics file carries its covariance, the intrinsics' error propagated
through the same fit.
"""

from __future__ import annotations

import datetime as dt
import itertools
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from smartflash.core.atomic import atomic_write_bytes, atomic_write_json
from smartflash.core.errors import CancelFlag, check_cancel
from smartflash.core.frames import cv_to_photometric
from smartflash.core.rigfile import Led, Rig
from smartflash.pipeline.calibration.board import BoardSpec
from smartflash.pipeline.calibration.detect import BoardDetection, BoardDetector
from smartflash.pipeline.calibration.errors import CalibrationError, LedNotSeenError
from smartflash.pipeline.calibration.geometry import (
    PlanePose,
    board_pose,
    intersect_rays,
    mirror_point,
    pixel_rays,
    ray_spread_deg,
    reflect_rays,
)
from smartflash.pipeline.calibration.images import (
    IMAGE_SUFFIXES,
    find_frame,
    read_grey8,
    read_linear,
)
from smartflash.pipeline.calibration.intrinsics import Intrinsics, camera_metadata
from smartflash.pipeline.calibration.refine import RefineInput, refine
from smartflash.pipeline.calibration.spots import SpotCandidate, find_candidates, window_mask

CALIBRATION_VERSION = 1
SATURATED = 0.98
MIN_RAY_SPREAD_DEG = 2.0
CONSISTENT_PX = 1.0        # rms miss of an LED's reflected rays that still counts as agreement
MIN_POSES_PER_LED = 2
NO_SPOT = ("no spot (nothing compact, of the expected size and only in this LED's frame inside "
           "the mirror window: covered, or outside the window?)")
CUT_SPOT = "spot cut by the window edge"
STRAY_SPOT = "spot far from where the other poses put it"
Progress = Callable[[float, str], None]
Gaps = dict[tuple[int, int], str]       # (pose, LED) -> why that pose has no usable spot


@dataclass
class Observation:
    """The spot of LED `led` in pose `pose`: pixel centroid and the frame it came from."""

    pose: int
    led: int
    xy: np.ndarray
    path: str
    peak: float


@dataclass
class _Pose:
    folder: Path
    detection: BoardDetection
    pose: PlanePose
    led_paths: list[Path]
    candidates: list[list[SpotCandidate]]
    expected_radius_px: float


@dataclass
class LightCalibration:
    """Calibrated LEDs (positions in mm, OpenCV camera frame) or, from one pose, directions."""

    K: np.ndarray
    dist: np.ndarray
    positions_mm: np.ndarray | None
    uncertainty_mm: np.ndarray | None
    residual_px: np.ndarray
    directions: np.ndarray | None = None
    gains: np.ndarray | None = None
    poses: list[dict[str, Any]] = field(default_factory=list)
    board: BoardSpec | None = None
    camera: dict[str, Any] = field(default_factory=dict)
    image_size: tuple[int, int] = (0, 0)
    date: str = ""
    fit_uncertainty_mm: np.ndarray | None = None
    intrinsics_in_uncertainty: bool = False

    @property
    def count(self) -> int:
        return len(self.residual_px)

    def light_directions(self, target_mm: Sequence[float]) -> np.ndarray:
        """Unit directions (N, 3) from `target_mm` toward each LED, photometric frame; the
        single-pose directions when no positions are known."""
        if self.positions_mm is None:
            assert self.directions is not None
            return cv_to_photometric(self.directions)
        v = self.positions_mm - np.asarray(target_mm, float)
        return cv_to_photometric(v / np.linalg.norm(v, axis=1, keepdims=True))

    def to_rig(self) -> Rig:
        if self.positions_mm is None:
            raise CalibrationError("a single-pose calibration has directions only, no positions")
        gains = np.ones(self.count) if self.gains is None else self.gains
        leds = [Led(position_mm=p, gain=float(g),
                    extra={"uncertainty_mm": u.tolist(), "residual_px": float(r)})
                for p, g, u, r in zip(self.positions_mm, gains, self.uncertainty_mm,
                                      self.residual_px, strict=True)]
        return Rig(K=self.K, dist=self.dist, leds=leds, extra=self._extra())

    def _extra(self) -> dict[str, Any]:
        return {"kind": "light-calibration", "calibration_version": CALIBRATION_VERSION,
                "date": self.date, "camera": self.camera, "image_size": list(self.image_size),
                "board": None if self.board is None else self.board.to_dict(),
                "gains_measured": self.gains is not None, "poses": self.poses,
                "uncertainty": {
                    "includes_intrinsics": self.intrinsics_in_uncertainty,
                    "fit_only_mm": (None if self.fit_uncertainty_mm is None
                                    else np.asarray(self.fit_uncertainty_mm).tolist())}}

    def to_json(self) -> dict[str, Any]:
        if self.positions_mm is not None:
            return self.to_rig().to_json()
        assert self.directions is not None
        return {"version": CALIBRATION_VERSION, "mode": "directions",
                "K": np.asarray(self.K).tolist(), "dist": np.asarray(self.dist).tolist(),
                "directions_photometric": cv_to_photometric(self.directions).tolist(),
                **self._extra()}

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the result: the rig-file schema (K, dist, leds[].position_mm, gain, plus
        uncertainty and residuals), or the directions of a single-pose calibration."""
        return atomic_write_json(path, self.to_json())

    def save_lights_txt(self, path: str | os.PathLike[str],
                        target_mm: Sequence[float] = (0.0, 0.0, 300.0)) -> Path:
        """The prototype's lights.txt: one direction per line, photometric frame."""
        lines = [" ".join(f"{v:.6f}" for v in d) for d in self.light_directions(target_mm)]
        return atomic_write_bytes(path, ("\n".join(lines) + "\n").encode("ascii"))


def _led_frames(folder: Path) -> list[Path]:
    indexed = {}
    for p in folder.iterdir():
        # ASCII digits only: str.isdigit also takes "\u00b2", which int() refuses
        if p.suffix.lower() in IMAGE_SUFFIXES and p.stem.isascii() and p.stem.isdigit():
            if int(p.stem) in indexed:
                raise CalibrationError(f"{folder}: two images for LED {int(p.stem)}")
            indexed[int(p.stem)] = p
    if not indexed:
        raise CalibrationError(f"{folder}: no LED images (0.jpg, 1.jpg, ...)")
    missing = sorted(set(range(max(indexed) + 1)) - set(indexed))
    if missing:
        raise CalibrationError(f"{folder}: no image for LED {missing[0]}")
    return [indexed[i] for i in range(len(indexed))]


def _window_polygon(board: BoardSpec, pose: PlanePose, K: np.ndarray, dist: np.ndarray,
                    inset_mm: float) -> np.ndarray:
    x0, y0, x1, y1 = board.window_mm
    x0, y0, x1, y1 = x0 + inset_mm, y0 + inset_mm, x1 - inset_mm, y1 - inset_mm
    s = np.linspace(0.0, 1.0, 12, endpoint=False)
    edge = np.concatenate([np.stack([x0 + (x1 - x0) * s, np.full_like(s, y0)], 1),
                           np.stack([np.full_like(s, x1), y0 + (y1 - y0) * s], 1),
                           np.stack([x1 - (x1 - x0) * s, np.full_like(s, y1)], 1),
                           np.stack([np.full_like(s, x0), y1 - (y1 - y0) * s], 1)])
    pts = np.concatenate([edge, np.zeros((len(edge), 1))], axis=1)
    proj, _ = cv2.projectPoints(pts, pose.rvec, pose.tvec, K, dist)
    return proj.reshape(-1, 2)


def _check_saturation(image: np.ndarray, mask: np.ndarray, path: Path) -> None:
    if np.mean(image[mask] >= SATURATED) > 0.5:
        raise CalibrationError(f"{path}: saturated over the mirror window; lower the exposure "
                               "or the room light")


def _exclusive(diffs: list[np.ndarray], led: int, cand: SpotCandidate) -> bool:
    """True when the blob is (nearly) absent from the other LEDs' frames."""
    own = float(diffs[led][cand.pixels].mean())
    others = [float(d[cand.pixels].mean()) for j, d in enumerate(diffs) if j != led]
    return not others or np.median(others) < 0.3 * own


def _analyse_pose(folder: Path, board: BoardSpec, detector: BoardDetector, K: np.ndarray,
                  dist: np.ndarray, led_radius_mm: float) -> _Pose:
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: pose folder not found")
    ambient_path = find_frame(folder, "ambient")
    led_paths = _led_frames(folder)
    grey = read_grey8(ambient_path)
    det = detector.detect(grey)
    pose = board_pose(det, K, dist, str(ambient_path))
    if pose.normal @ pose.tvec <= 0:
        raise CalibrationError(f"{ambient_path}: board seen from behind")
    mask = window_mask(grey.shape, _window_polygon(board, pose, K, dist, inset_mm=1.0))
    if mask.sum() < 50:
        raise CalibrationError(f"{ambient_path}: mirror window not in the image")
    ys, xs = np.nonzero(mask)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    crop = (slice(y0, y1), slice(x0, x1))     # only the window matters from here on
    mask = mask[crop]
    ambient = read_linear(ambient_path)
    _check_saturation(ambient[crop], mask, ambient_path)
    diffs = []
    for path in led_paths:
        frame = read_linear(path)
        if frame.shape != ambient.shape:
            raise CalibrationError(f"{path}: size {frame.shape[::-1]} differs from ambient's")
        _check_saturation(frame[crop], mask, path)
        diffs.append(frame[crop] - ambient[crop])
    centre = pose.R @ board.window_centre_mm + pose.tvec
    radius = K[0, 0] * led_radius_mm / (2.0 * np.linalg.norm(centre))
    radius = float(np.hypot(radius, 0.7))
    candidates = []
    for led in range(len(led_paths)):
        found = [c for c in find_candidates(diffs[led], mask, radius)
                 if c.compact and c.size_ok(radius) and c.snr > 10 and
                 _exclusive(diffs, led, c)]
        for c in found:
            c.xy = c.xy + (x0, y0)
        candidates.append(found)
    return _Pose(folder, det, pose, led_paths, candidates, radius)


def _predicted_px(led_mm: np.ndarray, pose: PlanePose, K: np.ndarray,
                  dist: np.ndarray) -> np.ndarray:
    virtual = mirror_point(led_mm, pose.normal, pose.tvec)
    proj, _ = cv2.projectPoints(virtual.reshape(1, 3), np.zeros(3), np.zeros(3), K, dist)
    return proj.reshape(2)


def _select_spots(poses: list[_Pose], K: np.ndarray, dist: np.ndarray,
                  board: BoardSpec, gaps: Gaps) -> list[Observation]:
    """One spot per (pose, LED): the clear winner where there is one; otherwise the candidate
    that agrees best with the LED's other poses (nearest its predicted spot once two clear
    poses give a first estimate, else the most consistent combination of candidates). A
    (pose, LED) with no spot, or only one cut by the window edge, goes into `gaps`."""
    chosen: dict[tuple[int, int], SpotCandidate] = {}
    deferred: dict[int, list[int]] = {}
    for k, p in enumerate(poses):
        for led, cands in enumerate(p.candidates):
            if not cands:
                gaps[(k, led)] = NO_SPOT
                continue
            usable = sorted(cands, key=lambda c: -c.peak)
            if len(usable) == 1 or usable[1].peak < 0.5 * usable[0].peak:
                chosen[(k, led)] = usable[0]
            else:
                deferred.setdefault(led, []).append(k)
    for led, pose_ids in deferred.items():
        fixed = {k: c for (k, i), c in chosen.items() if i == led}
        if len(poses) == 1:
            raise CalibrationError(f"LED {led}: ambiguous spot in {poses[0].led_paths[led]} "
                                   f"({len(poses[0].candidates[led])} similar blobs) and no "
                                   "other pose to decide")
        picks = (_pick_by_prediction(poses, fixed, pose_ids, led, K, dist, board)
                 if len(fixed) >= 2 else
                 _pick_by_consistency(poses, fixed, pose_ids, led, K, dist, board))
        chosen.update({(k, led): c for k, c in picks.items()})
        gaps.update({(k, led): STRAY_SPOT for k in pose_ids if k not in picks})
    obs = []
    for (k, led), c in sorted(chosen.items()):
        if c.clipped:
            gaps[(k, led)] = CUT_SPOT
            continue
        obs.append(Observation(k, led, c.xy, str(poses[k].led_paths[led]), c.peak))
    return obs


def _fit_led(poses: list[_Pose], picks: dict[int, Any], led: int, K: np.ndarray,
             dist: np.ndarray, board: BoardSpec) -> tuple[np.ndarray, float]:
    """LED position from one spot (anything with .xy and .peak) per pose, and the rms miss of
    its rays (px)."""
    obs = [Observation(k, led, c.xy, "", c.peak) for k, c in sorted(picks.items())]
    front, exits, dirs = _rays_for(poses, obs, K, dist, board)
    point, _ = intersect_rays(exits, dirs)
    v = point - exits
    miss = np.linalg.norm(v - np.sum(v * dirs, 1, keepdims=True) * dirs, axis=1)
    scale = K[0, 0] / (np.linalg.norm(front, axis=1) + np.linalg.norm(v, axis=1))
    return point, float(np.sqrt(np.mean((miss * scale) ** 2)))


def _pick_by_prediction(poses: list[_Pose], fixed: dict[int, SpotCandidate], pose_ids: list[int],
                        led: int, K: np.ndarray, dist: np.ndarray, board: BoardSpec
                        ) -> dict[int, SpotCandidate]:
    estimate, _ = _fit_led(poses, fixed, led, K, dist, board)
    picks = {}
    for k in pose_ids:
        p = poses[k]
        guess = _predicted_px(estimate, p.pose, K, dist)
        tol = max(4.0 * p.expected_radius_px, 8.0)
        near = [c for c in p.candidates[led] if np.linalg.norm(c.xy - guess) < tol]
        if not near:
            continue                # only blobs elsewhere: the real spot is hidden
        if len(near) > 1:
            raise CalibrationError(f"LED {led}: ambiguous spot in {p.led_paths[led]} "
                                   f"({len(near)} blobs near the predicted position "
                                   f"{guess.round(1).tolist()})")
        picks[k] = near[0]
    return picks


def _pick_by_consistency(poses: list[_Pose], fixed: dict[int, SpotCandidate],
                         pose_ids: list[int], led: int, K: np.ndarray, dist: np.ndarray,
                         board: BoardSpec) -> dict[int, SpotCandidate]:
    options = [poses[k].candidates[led] for k in pose_ids]
    if np.prod([len(o) for o in options]) > 256:
        raise CalibrationError(f"LED {led}: too many similar blobs in "
                               f"{poses[pose_ids[0]].led_paths[led]} to decide")
    scored = []
    for combo in itertools.product(*options):
        picks = dict(fixed) | dict(zip(pose_ids, combo, strict=True))
        scored.append((_fit_led(poses, picks, led, K, dist, board)[1], picks))
    scored.sort(key=lambda item: item[0])
    if len(scored) > 1 and scored[1][0] < 3.0 * scored[0][0] + 0.5:
        raise CalibrationError(f"LED {led}: ambiguous spot in "
                               f"{poses[pose_ids[0]].led_paths[led]}: two choices of blobs fit "
                               "the other poses equally well")
    return {k: scored[0][1][k] for k in pose_ids}


def _recheck_spots(poses: list[_Pose], obs: list[Observation], K: np.ndarray,
                   dist: np.ndarray, board: BoardSpec, gaps: Gaps) -> list[Observation]:
    """For an LED with three or more spots whose reflected rays do not meet (rms miss above
    CONSISTENT_PX): the spot without which the others meet best is replaced by the candidate
    found where the others predict it, or dropped (into `gaps`); repeated while that helps."""
    kept = []
    for led in sorted({o.led for o in obs}):
        mine = [o for o in obs if o.led == led]
        replaced: set[int] = set()
        while len(mine) >= 3:
            full = _fit_led(poses, {o.pose: o for o in mine}, led, K, dist, board)[1]
            if full <= CONSISTENT_PX:
                break
            fits = [_fit_led(poses, {o.pose: o for i, o in enumerate(mine) if i != j}, led, K,
                             dist, board) for j in range(len(mine))]
            worst = int(np.argmin([rms for _, rms in fits]))
            if fits[worst][1] > 0.5 * full:
                break
            bad = mine.pop(worst)
            p = poses[bad.pose]
            guess = _predicted_px(fits[worst][0], p.pose, K, dist)
            near = [c for c in p.candidates[led] if not c.clipped
                    and np.linalg.norm(c.xy - guess) < max(2.0 * p.expected_radius_px, 4.0)]
            if len(near) == 1 and bad.pose not in replaced:
                replaced.add(bad.pose)
                mine.append(Observation(bad.pose, led, near[0].xy, bad.path, near[0].peak))
            else:
                gaps[(bad.pose, led)] = STRAY_SPOT
        kept.extend(mine)
    return sorted(kept, key=lambda o: (o.pose, o.led))


def _rays_for(poses: list[_Pose], obs: list[Observation], K: np.ndarray, dist: np.ndarray,
              board: BoardSpec, pose_params: list[PlanePose] | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(front hit points, exit points, reflected directions) of every observation."""
    rays = pixel_rays(np.array([o.xy for o in obs]), K, dist)
    front = np.empty_like(rays)
    exits = np.empty_like(rays)
    dirs = np.empty_like(rays)
    for k in sorted({o.pose for o in obs}):
        sel = np.array([o.pose == k for o in obs])
        pp = (pose_params or [p.pose for p in poses])[k]
        front[sel], exits[sel], dirs[sel] = reflect_rays(
            rays[sel], pp.normal, pp.tvec, board.mirror_thickness_mm, board.mirror_index)
    return front, exits, dirs


def _require_poses(poses: list[_Pose], obs: list[Observation], gaps: Gaps, n_led: int,
                   need: int) -> None:
    """Every LED must have a usable spot in at least `need` poses; otherwise a LedNotSeenError
    naming the LED, why each other pose failed and the poses to retake."""
    for led in range(n_led):
        seen = sorted({o.pose for o in obs if o.led == led})
        if len(seen) >= need:
            continue
        lost = [k for k in range(len(poses)) if k not in seen]
        retake = lost[:need - len(seen)]
        why = "; ".join(f"{poses[k].led_paths[led]}: {gaps.get((k, led), NO_SPOT)}"
                        for k in lost)
        raise LedNotSeenError(
            f"LED {led}: usable in {len(seen)} of {len(poses)} pose(s), need {need} ({why}); "
            "retake " + " and ".join(f"pose {k + 1}" for k in retake), led, retake, len(seen))


def _intersect_all(poses: list[_Pose], obs: list[Observation], K: np.ndarray, dist: np.ndarray,
                   board: BoardSpec) -> dict[int, np.ndarray]:
    _, exits, dirs = _rays_for(poses, obs, K, dist, board)
    leds = sorted({o.led for o in obs})
    out = {}
    for led in leds:
        sel = np.array([o.led == led for o in obs])
        spread = ray_spread_deg(dirs[sel])
        if spread < MIN_RAY_SPREAD_DEG:
            raise CalibrationError(
                f"LED {led}: poses too similar, its reflected rays are within {spread:.2f} deg "
                f"of each other (need {MIN_RAY_SPREAD_DEG:g}); tilt the mirror 5-15 degrees in "
                "different directions and move it across the view")
        out[led] = intersect_rays(exits[sel], dirs[sel])[0]
    return out


def calibrate_lights(pose_dirs: Sequence[str | os.PathLike[str]], intrinsics: Intrinsics,
                     board: BoardSpec, progress: Progress | None = None, *,
                     led_radius_mm: float = 2.5, coplanar: bool = False,
                     cancel: CancelFlag | None = None) -> LightCalibration:
    """Calibrate the LEDs from mirror pose folders (each: ambient.* and one image per LED).

    Two or more poses give positions (mm, camera frame) with uncertainties; one pose gives the
    prototype's directions only. `coplanar` holds the LEDs in one plane in the joint
    refinement. `progress(fraction, message)` is called as the work goes on; at each of
    those steps a set `cancel` raises Cancelled. Raises CalibrationError naming the pose, file
    or LED at fault.
    """
    if not pose_dirs:
        raise CalibrationError("lights: no pose folders given")

    def report(fraction: float, message: str) -> None:
        check_cancel(cancel, "calibration")
        if progress is not None:
            progress(fraction, message)
    K, dist = np.asarray(intrinsics.K, float), np.asarray(intrinsics.dist, float)
    detector = BoardDetector(board)
    poses: list[_Pose] = []
    for k, raw in enumerate(pose_dirs):
        report(0.8 * k / len(pose_dirs), f"pose {k + 1}/{len(pose_dirs)}: finding spots")
        poses.append(_analyse_pose(Path(raw), board, detector, K, dist, led_radius_mm))
    counts = {len(p.led_paths) for p in poses}
    if len(counts) != 1:
        raise CalibrationError("lights: the pose folders hold different numbers of LED images: "
                               + ", ".join(f"{p.folder}: {len(p.led_paths)}" for p in poses))
    n_led = counts.pop()
    _check_same_lens(intrinsics, find_frame(poses[0].folder, "ambient"))
    size = poses[0].detection.image_size
    if intrinsics.image_size not in ((0, 0), size):
        raise CalibrationError(f"{poses[0].folder}: images are {size[0]}x{size[1]} but the "
                               f"intrinsics were calibrated at {intrinsics.image_size[0]}x"
                               f"{intrinsics.image_size[1]}")
    gaps: Gaps = {}
    obs = _select_spots(poses, K, dist, board, gaps)
    date = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    common: dict[str, Any] = {"board": board, "camera": dict(intrinsics.camera),
                              "image_size": poses[0].detection.image_size, "date": date}
    if len(poses) == 1:
        report(0.9, "one pose: directions only")
        _require_poses(poses, obs, gaps, n_led, 1)
        _, _, dirs = _rays_for(poses, obs, K, dist, board)
        by_led = {o.led: d for o, d in zip(obs, dirs, strict=True)}
        return LightCalibration(K, dist, None, None, np.zeros(n_led),
                                directions=np.array([by_led[i] for i in range(n_led)]),
                                poses=[_pose_record(poses[0], poses[0].pose, obs, None, gaps,
                                                    0)],
                                **common)
    report(0.8, "intersecting reflected rays")
    obs = _recheck_spots(poses, obs, K, dist, board, gaps)
    _require_poses(poses, obs, gaps, n_led, MIN_POSES_PER_LED)
    first = _intersect_all(poses, obs, K, dist, board)
    report(0.85, "joint refinement")
    fit = refine(RefineInput(
        object_points=[p.detection.object_points for p in poses],
        image_points=[p.detection.image_points for p in poses],
        poses=[p.pose for p in poses], obs_pose=np.array([o.pose for o in obs]),
        obs_led=np.array([o.led for o in obs]), pixels=np.array([o.xy for o in obs]),
        leds=np.array([first[i] for i in range(n_led)]), thickness_mm=board.mirror_thickness_mm,
        index=board.mirror_index), intrinsics, coplanar=coplanar)
    refined, positions, sigma, spot_res = (fit.poses, fit.positions_mm, fit.sigma_mm,
                                           fit.spot_residuals_px)
    common.update(fit_uncertainty_mm=fit.fit_sigma_mm,
                  intrinsics_in_uncertainty=fit.intrinsics_included)
    residual = np.array([np.sqrt(np.mean(np.sum(spot_res[[o.led == i for o in obs]] ** 2, 1)))
                         for i in range(n_led)])
    records = [_pose_record(p, refined[k], [o for o in obs if o.pose == k],
                            spot_res[[o.pose == k for o in obs]], gaps, k)
               for k, p in enumerate(poses)]
    report(1.0, "done")
    return LightCalibration(K, dist, positions, sigma, residual, poses=records, **common)


def _check_same_lens(intrinsics: Intrinsics, image: Path) -> None:
    """Refuse pose images taken at another focal length than the intrinsics (EXIF)."""
    then = intrinsics.camera.get("focal_length_mm")
    now = camera_metadata(image).get("focal_length_mm")
    if then is not None and now is not None and abs(float(then) - float(now)) > 0.5:
        raise CalibrationError(f"{image}: taken at {now:g} mm but the intrinsics are for "
                               f"{float(then):g} mm; recalibrate the intrinsics after zooming")


def _pose_record(p: _Pose, pose: PlanePose, obs: list[Observation],
                 residuals: np.ndarray | None, gaps: Gaps, k: int) -> dict[str, Any]:
    spots = {str(o.led): [float(v) for v in o.xy] for o in obs}
    out: dict[str, Any] = {"folder": str(p.folder), "rvec": [float(v) for v in pose.rvec],
                           "tvec_mm": [float(v) for v in pose.tvec],
                           "corners": len(p.detection), "corner_rms_px": p.pose.rms_px,
                           "spots_px": spots,
                           "unused": {str(led): why for (pose_k, led), why in sorted(gaps.items())
                                      if pose_k == k and str(led) not in spots}}
    if residuals is not None:
        out["spot_residual_px"] = {str(o.led): float(np.hypot(*r))
                                   for o, r in zip(obs, residuals, strict=True)}
    return out
