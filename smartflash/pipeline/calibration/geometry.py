"""Mirror geometry: board pose, pixel rays, reflected rays, least-squares ray intersection.

Board pose by IPPE (Collins & Bartoli 2014, "Infinitesimal plane-based pose estimation") then
Levenberg-Marquardt refinement of the reprojection error. A second-surface mirror is traced
exactly: refraction at the front surface (Snell), reflection at the back, refraction out; the
reflected ray leaves parallel to the first-surface reflection, displaced sideways (for small
angles this is the front plane moved back by thickness / index).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from smartflash.pipeline.calibration.detect import BoardDetection
from smartflash.pipeline.calibration.errors import CalibrationError


@dataclass
class PlanePose:
    """Board-to-camera motion (rvec, tvec as OpenCV gives them), corner rms."""

    rvec: np.ndarray
    tvec: np.ndarray
    rms_px: float = 0.0

    @property
    def R(self) -> np.ndarray:
        return cv2.Rodrigues(np.asarray(self.rvec, float))[0]

    @property
    def normal(self) -> np.ndarray:
        """Board z axis (into the board, away from the camera), camera frame."""
        return self.R[:, 2]


def board_pose(det: BoardDetection, K: np.ndarray, dist: np.ndarray, where: str) -> PlanePose:
    """Pose of the board from one detection (IPPE + LM); `where` names the image for errors."""
    if len(det) < 6:
        raise CalibrationError(f"{where}: board not found ({len(det)} usable corners, need 6)")
    obj = det.object_points.astype(np.float64)
    img = det.image_points.astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError(f"{where}: board pose could not be solved")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    return PlanePose(rvec.ravel(), tvec.ravel(), rms)


def pixel_rays(pixels: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Unit camera-frame rays (N, 3) through distorted pixel positions (N, 2)."""
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    norm = cv2.undistortPoints(np.asarray(pixels, np.float64).reshape(-1, 1, 2), K, dist,
                               criteria=criteria)
    rays = np.concatenate([norm.reshape(-1, 2), np.ones((len(norm), 1))], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def reflect_rays(rays: np.ndarray, normal: np.ndarray, point: np.ndarray, thickness_mm: float,
                 index: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trace camera rays (N, 3) through the mirror whose front surface passes through `point`
    with unit `normal` (away from the camera).

    Returns (front-surface hit points, exit points, reflected unit directions).
    """
    cos_i = rays @ normal
    if np.any(cos_i <= 1e-6):
        raise CalibrationError("mirror faces away from the camera (rays parallel to its plane)")
    front = rays * ((point @ normal) / cos_i)[:, None]
    reflected = rays - 2.0 * cos_i[:, None] * normal
    if thickness_mm == 0:
        return front, front, reflected
    eta = 1.0 / index
    cos_t = np.sqrt(1.0 - eta ** 2 * (1.0 - cos_i ** 2))
    inside = eta * rays + (cos_t - eta * cos_i)[:, None] * normal
    lateral = inside - (inside @ normal)[:, None] * normal
    exit_points = front + 2.0 * (thickness_mm / (inside @ normal))[:, None] * lateral
    return front, exit_points, reflected


def intersect_rays(origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, float]:
    """Point nearest (least squares) to rays (N, 3) and the smallest eigenvalue of the normal
    matrix sum(I - d d^T) / N (0 for parallel rays: the depth along them is undetermined)."""
    eye = np.eye(3)
    projectors = eye[None] - dirs[:, :, None] * dirs[:, None, :]
    A = projectors.sum(axis=0)
    b = np.einsum("nij,nj->i", projectors, origins)
    point = np.linalg.lstsq(A, b, rcond=None)[0]
    return point, float(np.linalg.eigvalsh(A / len(dirs))[0])


def ray_spread_deg(dirs: np.ndarray) -> float:
    """Largest angle between any two of the rays, degrees."""
    cos = np.clip(dirs @ dirs.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos.min())))


def mirror_point(point: np.ndarray, normal: np.ndarray, plane_point: np.ndarray) -> np.ndarray:
    """Reflection of points (..., 3) in the plane through `plane_point` with unit `normal`."""
    return point - 2.0 * ((point - plane_point) @ normal)[..., None] * normal
