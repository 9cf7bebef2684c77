"""A matte backdrop (a wall or table behind the object) that receives the object's shadows.

The object stays the scene: its name, pose, truth and gloss; the ground-truth mask covers the
object only, so the backdrop is what a solver's mask must keep out. Only closed analytic
objects take a backdrop: their shadow tests hold for any point, a height field's (which
starts rays on its own surface) would not, and a height field has its own plate anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smartflash.sim.heightfield import HeightFieldScene
from smartflash.sim.scenes import (
    SHADOW_EPS_MM,
    Hit,
    LocalHit,
    Pose,
    PosedScene,
    ShadowTester,
    Specular,
)

DEFAULT_GAP_MM = 60.0


@dataclass
class PlaneScene(PosedScene):
    """The infinite plane Z = 0 of its frame, facing +Z, of uniform albedo."""

    albedo: float = 0.5

    def _intersect_local(self, origin: np.ndarray, dirs: np.ndarray) -> LocalHit:
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(dirs[:, 2] < 0, -origin[2] / dirs[:, 2], np.nan)
        if origin[2] <= 0:
            s[:] = np.nan                  # seen from behind: the plane faces away
        normals = np.zeros((len(dirs), 3))
        normals[:, 2] = 1.0
        return LocalHit(s, normals, np.full(len(dirs), self.albedo))

    def _occluded_local(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """The segment crosses the plane strictly between its ends."""
        a, b = points[:, 2], targets[:, 2]
        return ((a > SHADOW_EPS_MM) & (b < -SHADOW_EPS_MM)) | \
            ((a < -SHADOW_EPS_MM) & (b > SHADOW_EPS_MM))


class WithBackdrop:
    """`scene` in front of a plane `gap_mm` behind its centre, facing the camera."""

    def __init__(self, scene: PosedScene, albedo: float = 0.5,
                 gap_mm: float = DEFAULT_GAP_MM) -> None:
        if isinstance(scene, HeightFieldScene):
            raise ValueError(f"scene {scene.name!r} is a height field on its own plate; a "
                             f"backdrop goes behind the sphere or the can")
        if not 0.0 <= albedo <= 1.0:
            raise ValueError(f"backdrop albedo must be within [0, 1], got {albedo}")
        self.object = scene
        centre = scene.centre_mm
        self.plane = PlaneScene(Pose.facing(float(np.linalg.norm(centre)) + gap_mm),
                                "backdrop", albedo=albedo)
        self.gap_mm = gap_mm
        self.name, self.channels = scene.name, scene.channels

    @property
    def specular(self) -> Specular | None:
        return self.object.specular

    @specular.setter
    def specular(self, value: Specular | None) -> None:
        self.object.specular = value

    @property
    def pose(self) -> Pose:
        return self.object.pose

    @property
    def truth(self) -> dict:
        return {**self.object.truth, "backdrop": {"albedo": self.plane.albedo,
                                                  "plane_to_camera": self.plane.pose.to_json()}}

    @property
    def centre_mm(self) -> np.ndarray:
        return self.object.centre_mm

    def intersect(self, rays: np.ndarray) -> Hit:
        front, back = self.object.intersect(rays), self.plane.intersect(rays)
        dist_front = np.linalg.norm(front.points, axis=1)
        dist_back = np.linalg.norm(back.points, axis=1)
        use_front = front.mask & (~back.mask | (dist_front <= dist_back))
        albedo = back.albedo
        if front.albedo.ndim == 2:
            albedo = np.repeat(albedo[:, None], 3, axis=1)
        pick = use_front[:, None]
        return Hit(front.mask | back.mask, np.where(pick, front.points, back.points),
                   np.where(pick, front.normals, back.normals),
                   np.where(pick if albedo.ndim == 2 else use_front, front.albedo, albedo),
                   foreground=use_front)

    def occluded(self, points: np.ndarray, target: np.ndarray) -> np.ndarray:
        return self.shadow_tester(points)(target, np.arange(len(points)))

    def shadow_tester(self, points: np.ndarray) -> ShadowTester:
        by_object, by_plane = self.object.shadow_tester(points), self.plane.shadow_tester(points)

        def blocked(target: np.ndarray, which: np.ndarray) -> np.ndarray:
            return by_object(target, which) | by_plane(target, which)

        return blocked
