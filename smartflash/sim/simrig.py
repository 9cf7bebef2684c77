"""The simulated LED ring: near point lights with per-LED gain and cos^mu emission.

Ring order and placement follow the shipped config ([leds] and [rig]): LED 0 at 12 o'clock,
clockwise as seen from the subject (so counter-clockwise in the camera's own view), on a ring of
`ring_radius_mm` around the optical axis, `ring_offset_mm` in front of the optical centre
(camera frame, +z). Each LED emits the luminous intensity I * gain * cos^mu(angle to its axis)
candela (the usual model of an LED's radiation pattern; mu = 1 is a Lambertian emitter), aimed
at the working distance on the optical axis. I is the on-axis intensity at the drive current,
from the LED's datasheet; the default is the shipped config's `leds.intensity_cd` (the LED
the hardware BOM lists; hardware/light-budget.md derives it from flux and beam angle).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smartflash.core.config import default_config_text
from smartflash.core.rigfile import Led, Rig, save_rig
from smartflash.sim.brdf import Polariser
from smartflash.sim.camera_model import CameraModel

DEFAULT_RADIUS_MM = 45.0
DEFAULT_OFFSET_MM = 45.0
DEFAULT_WORKING_DISTANCE_MM = 300.0
# On-axis luminous intensity of the BOM's LED at its drive current, cd (the shipped config).
DEFAULT_INTENSITY_CD = float(tomllib.loads(default_config_text())["leds"]["intensity_cd"])


@dataclass(frozen=True)
class SimRig:
    """LED positions (N, 3) mm and unit axes (N, 3) in the camera frame, gains, mu, and the
    on-axis luminous intensity (cd) of an LED of gain 1."""

    positions_mm: np.ndarray
    axes: np.ndarray
    gains: np.ndarray
    mu: float = 1.0
    intensity_cd: float = DEFAULT_INTENSITY_CD
    extra: dict[str, Any] = field(default_factory=dict)
    polariser: Polariser | None = None   # cross-polarised kit (film on LEDs and lens)

    def __post_init__(self) -> None:
        n = len(self.positions_mm)
        if np.shape(self.positions_mm) != (n, 3) or np.shape(self.axes) != (n, 3):
            raise ValueError("positions_mm and axes must both be (N, 3)")
        if np.shape(self.gains) != (n,):
            raise ValueError(f"gains must have one entry per LED ({n})")

    @property
    def count(self) -> int:
        return len(self.positions_mm)

    @classmethod
    def ring(cls, count: int = 8, radius_mm: float = DEFAULT_RADIUS_MM,
             offset_mm: float = DEFAULT_OFFSET_MM,
             working_distance_mm: float = DEFAULT_WORKING_DISTANCE_MM,
             gain_spread: float = 0.1, mu: float = 1.0,
             intensity_cd: float = DEFAULT_INTENSITY_CD,
             seed: int = 0, polariser: Polariser | None = None) -> SimRig:
        """A ring of `count` LEDs; gains drawn uniformly in 1 +- `gain_spread` from `seed`."""
        if count < 1 or radius_mm < 0:
            raise ValueError(f"need count >= 1 and radius >= 0, got {count}, {radius_mm}")
        phi = np.arange(count) * (2.0 * np.pi / count)
        pos = np.stack([-radius_mm * np.sin(phi), -radius_mm * np.cos(phi),
                        np.full(count, float(offset_mm))], axis=1)
        target = np.array([0.0, 0.0, float(working_distance_mm)])
        axes = target - pos
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        rng = np.random.default_rng(seed)
        gains = 1.0 + gain_spread * rng.uniform(-1.0, 1.0, count)
        return cls(pos, axes, gains, float(mu), float(intensity_cd),
                   polariser=polariser)

    @classmethod
    def off_axis(cls, angle_deg: float, count: int = 8,
                 working_distance_mm: float = DEFAULT_WORKING_DISTANCE_MM,
                 offset_mm: float = 0.0, **kwargs: Any) -> SimRig:
        """A ring whose LEDs are `angle_deg` off the optical axis seen from the working
        distance (the lens ring: about 10 deg; test geometries and desktop domes: 16, 30 deg
        are radii 86 and 173 mm in the camera's plane). Other arguments as `ring`."""
        if not 0.0 < angle_deg < 80.0:
            raise ValueError(f"off-axis angle must be within (0, 80) deg, got {angle_deg}")
        radius = (working_distance_mm - offset_mm) * np.tan(np.radians(angle_deg))
        return cls.ring(count=count, radius_mm=float(radius), offset_mm=offset_mm,
                        working_distance_mm=working_distance_mm, **kwargs)

    @classmethod
    def from_config(cls, rig_config: Any, count: int = 8, **kwargs: Any) -> SimRig:
        """A ring from the [rig] config section (an object or mapping with ring_radius_mm,
        ring_offset_mm, working_distance_mm); `count` is normally len(config.leds.pins)."""
        get = (rig_config.get if isinstance(rig_config, Mapping)
               else lambda key, default: getattr(rig_config, key, default))
        return cls.ring(count=count,
                        radius_mm=float(get("ring_radius_mm", DEFAULT_RADIUS_MM)),
                        offset_mm=float(get("ring_offset_mm", DEFAULT_OFFSET_MM)),
                        working_distance_mm=float(get("working_distance_mm",
                                                      DEFAULT_WORKING_DISTANCE_MM)),
                        **kwargs)

    def emission(self, led: int, directions: np.ndarray) -> np.ndarray:
        """cos^mu anisotropy of LED `led` toward unit directions (..., 3) leaving the LED."""
        c = np.clip(np.einsum("...i,i->...", directions, self.axes[led]), 0.0, None)
        return c if self.mu == 1.0 else np.power(c, self.mu)

    def to_rig(self, camera: CameraModel, **extra: Any) -> Rig:
        """The rig-file record (true intrinsics and LEDs) of DESIGN.md; `extra` adds top-level
        keys (e.g. a board or mirror pose)."""
        leds = [Led(position_mm=p.copy(), gain=float(g), axis=a.copy(), mu=self.mu)
                for p, a, g in zip(self.positions_mm, self.axes, self.gains, strict=True)]
        simulated = {"intensity_cd": self.intensity_cd, **self.extra}
        if self.polariser is not None:
            simulated["cross_polarised"] = self.polariser.to_json()
        meta = {"simulated": simulated, **extra}
        return Rig(K=camera.K, dist=camera.dist, leds=leds, extra=meta)

    def save(self, path: str | Path, camera: CameraModel, **extra: Any) -> Path:
        """Write rig.json (true values) atomically."""
        return save_rig(path, self.to_rig(camera, **extra))
