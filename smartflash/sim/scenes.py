"""Scene geometry with exact ground truth: what each camera ray hits, and what blocks a light.

All positions are in the OpenCV camera frame (mm, camera at the origin). A scene answers two
questions for the renderer: `intersect(rays)` (first hit of rays leaving the optical centre:
point, unit normal, albedo) and `occluded(points, target)` (does the segment from each surface
point to a light position hit the scene: a cast shadow). Closed-form ray/quadric intersection
(Glassner, "An Introduction to Ray Tracing", ch. 2) for the analytic shapes here; height fields
live in `smartflash.sim.heightfield`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

SHADOW_EPS_MM = 1e-3


@dataclass
class Hit:
    """First hits of n rays: mask (n,), points (n, 3), unit normals (n, 3), albedo (n,) or
    (n, 3). Entries where mask is False are zero."""

    mask: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray


@dataclass(frozen=True)
class Specular:
    """Blinn-Phong lobe (Blinn 1977): ks * (n.h)^shininess, added to the Lambertian term."""

    ks: float = 0.3
    shininess: float = 60.0


class Scene(Protocol):
    name: str
    channels: int                 # 1 (grey albedo) or 3 (RGB albedo)
    specular: Specular | None

    @property
    def centre_mm(self) -> np.ndarray:
        """A point at the middle of the object (camera frame), for lights.txt."""
        ...

    def intersect(self, rays: np.ndarray) -> Hit: ...

    def occluded(self, points: np.ndarray, target: np.ndarray) -> np.ndarray: ...


def empty_hit(n: int, channels: int) -> Hit:
    albedo = np.zeros((n, 3) if channels == 3 else n, dtype=float)
    return Hit(np.zeros(n, bool), np.zeros((n, 3)), np.zeros((n, 3)), albedo)


def ray_sphere(origins: np.ndarray, dirs: np.ndarray, centre: np.ndarray,
               radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest roots t of |o + t d - c| = r for unnormalised d (nan: no hit)."""
    oc = origins - centre
    a = np.einsum("...i,...i->...", dirs, dirs)
    b = np.einsum("...i,...i->...", dirs, oc)
    c = np.einsum("...i,...i->...", oc, oc) - radius * radius
    disc = b * b - a * c
    with np.errstate(invalid="ignore"):
        root = np.sqrt(np.where(disc >= 0, disc, np.nan))
    return (-b - root) / a, (-b + root) / a


@dataclass
class SphereScene:
    """A matte (optionally glossy) sphere of uniform albedo."""

    centre: np.ndarray
    radius_mm: float
    albedo: float = 0.8
    specular: Specular | None = None
    name: str = "sphere"
    channels: int = 1

    @property
    def centre_mm(self) -> np.ndarray:
        return np.asarray(self.centre, dtype=float)

    def intersect(self, rays: np.ndarray) -> Hit:
        t0, _ = ray_sphere(np.zeros(3), rays, self.centre_mm, self.radius_mm)
        mask = np.isfinite(t0) & (t0 > 0)
        hit = empty_hit(len(rays), self.channels)
        hit.mask = mask
        hit.points[mask] = rays[mask] * t0[mask, None]
        hit.normals[mask] = (hit.points[mask] - self.centre_mm) / self.radius_mm
        hit.albedo[mask] = self.albedo
        return hit

    def occluded(self, points: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Blocked where the segment's chord through the sphere lies inside (eps, 1): for a
        point on the sphere that is the self-shadowed side (the convex body casts no other)."""
        t0, t1 = ray_sphere(points, target - points, self.centre_mm, self.radius_mm)
        seg = np.linalg.norm(target - points, axis=-1)
        eps = SHADOW_EPS_MM / np.maximum(seg, 1e-12)
        with np.errstate(invalid="ignore"):
            return np.isfinite(t0) & (t1 > eps) & (t0 < 1.0) & (t1 - t0 > eps)
