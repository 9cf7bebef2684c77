"""Joint refinement of board poses and LED positions (bundle adjustment of the mirror poses).

Minimises, over every board pose and every LED, the corner reprojection errors together with
the spot errors: the LED's distance from the ray reflected through its spot, turned into pixels
by the focal length over the optical path camera -> mirror -> LED (to first order the spot's
reprojection error). Each group is weighted by its own measured noise (re-estimated once).
Optionally the LEDs are held in one plane (a ring on a flat board). The 1-sigma of each LED
position comes from the covariance (J^T J)^-1 of the weighted fit (Hartley & Zisserman,
"Multiple View Geometry", 2nd ed., ch. 5). The intrinsics are held fixed in the fit; their own
covariance S (when known) is added through the fit's sensitivity to them, dx/dtheta =
-(J^T J)^-1 J^T J_theta (implicit function theorem at the optimum; J_theta by central
differences with the spot rays recomputed), i.e. cov += (dx/dtheta) S (dx/dtheta)^T.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from smartflash.pipeline.calibration.geometry import PlanePose, pixel_rays, reflect_rays
from smartflash.pipeline.calibration.intrinsics import Intrinsics


@dataclass
class RefineInput:
    """What the refinement sees: per pose its corners and first pose; per spot observation its
    pose, LED (0..N-1) and pixel; the first LED positions; the mirror's slab."""

    object_points: list[np.ndarray]
    image_points: list[np.ndarray]
    poses: list[PlanePose]
    obs_pose: np.ndarray
    obs_led: np.ndarray
    pixels: np.ndarray
    leds: np.ndarray
    thickness_mm: float
    index: float


class _FreeLeds:
    """Each LED free in 3D: three parameters per LED."""

    def __init__(self, leds: np.ndarray) -> None:
        self.n = len(leds)
        self.size = 3 * self.n
        self.x0 = leds.ravel().copy()

    def positions(self, x: np.ndarray) -> np.ndarray:
        return x.reshape(self.n, 3)

    def columns(self, led: int) -> list[int]:
        return [3 * led, 3 * led + 1, 3 * led + 2]


class _PlanarLeds:
    """LEDs in one plane z' = d along the unit normal m ~ (a, b, 1): three plane parameters,
    then two in-plane coordinates per LED."""

    def __init__(self, leds: np.ndarray) -> None:
        self.n = len(leds)
        self.size = 3 + 2 * self.n
        centre = leds.mean(axis=0)
        normal = np.linalg.svd(leds - centre)[2][2]
        normal = normal if normal[2] > 0 else -normal
        a, b = normal[0] / normal[2], normal[1] / normal[2]
        u, v, m = self._basis(a, b)
        local = np.stack([leds @ u, leds @ v], axis=1)
        self.x0 = np.concatenate([[a, b, float(centre @ m)], local.ravel()])

    @staticmethod
    def _basis(a: float, b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = np.array([a, b, 1.0]) / np.sqrt(a * a + b * b + 1.0)
        u = np.cross([0.0, 1.0, 0.0], m)
        u /= np.linalg.norm(u)
        return u, np.cross(m, u), m

    def positions(self, x: np.ndarray) -> np.ndarray:
        u, v, m = self._basis(x[0], x[1])
        local = x[3:].reshape(self.n, 2)
        return x[2] * m + local[:, :1] * u + local[:, 1:] * v

    def columns(self, led: int) -> list[int]:
        return [0, 1, 2, 3 + 2 * led, 4 + 2 * led]


@dataclass
class RefineResult:
    """Refined poses and LEDs; `sigma_mm` includes the intrinsics' part when it was known
    (`intrinsics_included`), `fit_sigma_mm` is the fit's own (intrinsics exact)."""

    poses: list[PlanePose]
    positions_mm: np.ndarray
    sigma_mm: np.ndarray
    spot_residuals_px: np.ndarray
    fit_sigma_mm: np.ndarray
    intrinsics_included: bool


def refine(data: RefineInput, intrinsics: Intrinsics, coplanar: bool = False) -> RefineResult:
    """Refine poses and LEDs jointly; see the module docstring."""
    n_pose = len(data.poses)
    model = _PlanarLeds(data.leds) if coplanar else _FreeLeds(data.leds)
    K0, dist0 = np.asarray(intrinsics.K, float), np.asarray(intrinsics.dist, float)
    rays0 = pixel_rays(data.pixels, K0, dist0)
    x0 = np.concatenate([np.concatenate([p.rvec, p.tvec]) for p in data.poses] + [model.x0])

    def split(x: np.ndarray) -> tuple[list[PlanePose], np.ndarray]:
        pp = [PlanePose(x[6 * k:6 * k + 3], x[6 * k + 3:6 * k + 6]) for k in range(n_pose)]
        return pp, model.positions(x[6 * n_pose:])

    def spot_residuals(x: np.ndarray, K: np.ndarray = K0, rays: np.ndarray = rays0
                       ) -> np.ndarray:
        pp, pos = split(x)
        focal = float(np.sqrt(K[0, 0] * K[1, 1]))
        res = np.zeros((len(rays), 2))
        for k in range(n_pose):
            sel = data.obs_pose == k
            if not sel.any():
                continue
            front, exits, dirs = reflect_rays(rays[sel], pp[k].normal, pp[k].tvec,
                                              data.thickness_mm, data.index)
            v = pos[data.obs_led[sel]] - exits
            perp = v - np.sum(v * dirs, axis=1, keepdims=True) * dirs
            e1 = np.cross(dirs, [1.0, 0.0, 0.0])
            e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
            e2 = np.cross(dirs, e1)
            scale = focal / (np.linalg.norm(front, axis=1) + np.linalg.norm(v, axis=1))
            res[sel] = np.stack([np.sum(perp * e1, 1), np.sum(perp * e2, 1)], 1) * scale[:, None]
        return res

    def corner_residuals(x: np.ndarray, K: np.ndarray = K0, dist: np.ndarray = dist0
                         ) -> np.ndarray:
        pp, _ = split(x)
        out = []
        for k in range(n_pose):
            proj, _ = cv2.projectPoints(data.object_points[k], pp[k].rvec, pp[k].tvec, K, dist)
            out.append((proj.reshape(-1, 2) - data.image_points[k]).ravel())
        return np.concatenate(out)

    sparsity = _sparsity([len(o) for o in data.object_points], data.obs_pose, data.obs_led,
                         model, n_pose)
    sigma_c, sigma_s = 0.1, 0.1
    x = x0
    for _ in range(2):
        def fun(x: np.ndarray, sc: float = sigma_c, ss: float = sigma_s) -> np.ndarray:
            return np.concatenate([corner_residuals(x) / sc, spot_residuals(x).ravel() / ss])
        weights = (sigma_c, sigma_s)        # those of the final fit's Jacobian
        result = least_squares(fun, x, method="trf", x_scale="jac", jac_sparsity=sparsity)
        x = result.x
        rc, rs = corner_residuals(x), spot_residuals(x)
        sigma_c = max(float(np.sqrt(np.sum(rc ** 2) / max(len(rc) - 6 * n_pose, 1))), 1e-3)
        sigma_s = max(float(np.sqrt(np.sum(rs ** 2) / max(rs.size - model.size, 1))), 1e-3)
    J = result.jac.toarray() if hasattr(result.jac, "toarray") else np.asarray(result.jac)
    inverse = np.linalg.pinv(J.T @ J)
    cov = inverse * (2 * result.cost / max(len(result.fun) - len(x), 1))
    G = _position_jacobian(model, x[6 * n_pose:])
    led = slice(6 * n_pose, None)
    pos_cov = G @ cov[led, led] @ G.T
    fit_sigma = np.sqrt(np.clip(np.diag(pos_cov), 0.0, None)).reshape(model.n, 3)
    included = intrinsics.covariance is not None and len(intrinsics.params) > 0
    if included:
        def weighted(K: np.ndarray, dist: np.ndarray) -> np.ndarray:
            rays = pixel_rays(data.pixels, K, dist)
            return np.concatenate([corner_residuals(x, K, dist) / weights[0],
                                   spot_residuals(x, K, rays).ravel() / weights[1]])

        J_theta = _intrinsics_jacobian(intrinsics, weighted)
        A = G @ (-inverse @ J.T @ J_theta)[led]
        pos_cov = pos_cov + A @ intrinsics.covariance @ A.T
    sigma = np.sqrt(np.clip(np.diag(pos_cov), 0.0, None)).reshape(model.n, 3)
    pp, pos = split(x)
    return RefineResult(pp, pos, sigma, spot_residuals(x), fit_sigma, included)


def _intrinsics_jacobian(intrinsics: Intrinsics, residuals: Any) -> np.ndarray:
    """d(residuals)/d(free intrinsics) by central differences, steps of a tenth of a sigma."""
    sigma = intrinsics.sigma
    columns = []
    for j, s in enumerate(sigma):
        step = np.zeros(len(sigma))
        step[j] = max(0.1 * float(s), 1e-9)
        plus, minus = residuals(*intrinsics.shifted(step)), residuals(*intrinsics.shifted(-step))
        columns.append((plus - minus) / (2 * step[j]))
    return np.stack(columns, axis=1)


def _position_jacobian(model: _FreeLeds | _PlanarLeds, x: np.ndarray) -> np.ndarray:
    """d(positions)/d(LED parameters), (3N, size), by central differences."""
    G = np.empty((3 * model.n, model.size))
    for j in range(model.size):
        step = np.zeros(model.size)
        step[j] = 1e-6 * max(1.0, abs(x[j]))
        G[:, j] = (model.positions(x + step) - model.positions(x - step)).ravel() / (2 * step[j])
    return G


def _sparsity(corners: list[int], obs_pose: np.ndarray, obs_led: np.ndarray,
              model: _FreeLeds | _PlanarLeds, n_pose: int) -> lil_matrix:
    """Which parameters each residual depends on: the corners of pose k on pose k's six, a
    spot on its pose's six and its LED's (lets least_squares difference in groups)."""
    rows = 2 * sum(corners) + 2 * len(obs_pose)
    pattern = lil_matrix((rows, 6 * n_pose + model.size), dtype=int)
    row = 0
    for k, count in enumerate(corners):
        pattern[row:row + 2 * count, 6 * k:6 * k + 6] = 1
        row += 2 * count
    for k, led in zip(obs_pose, obs_led, strict=True):
        pattern[row:row + 2, 6 * k:6 * k + 6] = 1
        for c in model.columns(int(led)):
            pattern[row:row + 2, 6 * n_pose + c] = 1
        row += 2
    return pattern
