"""Named scenes of the twin, placed at the rig's working distance and sized for its view."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from smartflash.sim.scenes import Scene, Specular, SphereScene
from smartflash.sim.simrig import DEFAULT_WORKING_DISTANCE_MM


def sphere(distance_mm: float = DEFAULT_WORKING_DISTANCE_MM, radius_mm: float = 40.0,
           albedo: float = 0.8) -> Scene:
    """A matte sphere on the optical axis, its front at `distance_mm` minus its radius."""
    return SphereScene(np.array([0.0, 0.0, distance_mm]), radius_mm, albedo)


def glossy_sphere(distance_mm: float = DEFAULT_WORKING_DISTANCE_MM,
                  radius_mm: float = 40.0) -> Scene:
    """The sphere with a Blinn-Phong highlight."""
    return SphereScene(np.array([0.0, 0.0, distance_mm]), radius_mm, 0.6,
                       specular=Specular(0.5, 80.0), name="glossy-sphere")


SCENES: dict[str, tuple[Callable[..., Scene], str]] = {
    "sphere": (sphere, "matte sphere, r = 40 mm"),
    "glossy-sphere": (glossy_sphere, "sphere with a Blinn-Phong highlight"),
}


def scene_names() -> list[str]:
    return list(SCENES)


def make_scene(name: str, **kwargs: Any) -> Scene:
    """Build the scene called `name` (see `SCENES`), e.g. make_scene("sphere", distance_mm=250)."""
    try:
        factory = SCENES[name][0]
    except KeyError:
        raise ValueError(f"unknown scene {name!r}; choose from {', '.join(SCENES)}") from None
    return factory(**kwargs)
