"""The simulated LED ring: near point lights with per-LED gain and cos^mu emission.

Ring order and placement follow the shipped config ([leds] and [rig]): LED 0 at 12 o'clock,
clockwise as seen from the subject (so counter-clockwise in the camera's own view), on a ring of
`ring_radius_mm` around the optical axis, `ring_offset_mm` in front of the optical centre
(camera frame, +z). Each LED emits the luminous intensity I * gain * cos^mu(angle to its axis)
candela (the usual model of an LED's radiation pattern; mu = 1 is a Lambertian emitter). I is
the on-axis intensity at the drive current, from the LED's datasheet; the default is the
shipped config's `leds.intensity_cd` (the LED the hardware BOM lists; hardware/light-budget.md
derives it from flux and beam angle).

Real beams (issue 14): mu comes from the fitted LED's viewing angle (datasheet, full angle at
half intensity; config `leds.viewing_angle_deg`), each LED's own angle drawn within
+- `viewing_angle_spread_deg` of it (parts of one bin); and hand-soldered LEDs in printed seats
point off their nominal aim (the working distance on the optical axis) by `axis_error_deg` in
a direction drawn from the seed.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smartflash.core.config import default_config_text
from smartflash.core.rigfile import Led, Rig, mu_from_viewing_angle, save_rig
from smartflash.sim.brdf import Polariser
from smartflash.sim.camera_model import CameraModel

DEFAULT_RADIUS_MM = 45.0
DEFAULT_OFFSET_MM = 45.0
DEFAULT_WORKING_DISTANCE_MM = 300.0
# On-axis luminous intensity of the BOM's LED at its drive current, cd (the shipped config).
DEFAULT_INTENSITY_CD = float(tomllib.loads(default_config_text())["leds"]["intensity_cd"])
# The fitted LED's datasheet viewing angle (the shipped config), the spread between LEDs of
# one bin, and how far hand-soldered LEDs in printed seats point off their aim.
DEFAULT_VIEWING_ANGLE_DEG = float(tomllib.loads(default_config_text())["leds"][
    "viewing_angle_deg"])
DEFAULT_VIEWING_ANGLE_SPREAD_DEG = 3.0
DEFAULT_AXIS_ERROR_DEG = 4.0


@dataclass(frozen=True)
class SimRig:
    """LED positions (N, 3) mm and unit axes (N, 3) in the camera frame, gains, cos^mu
    exponents (one for all or one per LED; stored as (N,)), and the on-axis luminous
    intensity (cd) of an LED of gain 1."""

    positions_mm: np.ndarray
    axes: np.ndarray
    gains: np.ndarray
    mu: np.ndarray | float = 1.0
    intensity_cd: float = DEFAULT_INTENSITY_CD
    extra: dict[str, Any] = field(default_factory=dict)
    polariser: Polariser | None = None   # cross-polarised kit (film on LEDs and lens)

    def __post_init__(self) -> None:
        n = len(self.positions_mm)
        if np.shape(self.positions_mm) != (n, 3) or np.shape(self.axes) != (n, 3):
            raise ValueError("positions_mm and axes must both be (N, 3)")
        if np.shape(self.gains) != (n,):
            raise ValueError(f"gains must have one entry per LED ({n})")
        mu = np.broadcast_to(np.asarray(self.mu, dtype=float), (n,)).copy()
        if np.any(mu < 0):
            raise ValueError(f"mu must be >= 0, got {mu}")
        object.__setattr__(self, "mu", mu)

    @property
    def count(self) -> int:
        return len(self.positions_mm)

    @classmethod
    def ring(cls, count: int = 8, radius_mm: float = DEFAULT_RADIUS_MM,
             offset_mm: float = DEFAULT_OFFSET_MM,
             working_distance_mm: float = DEFAULT_WORKING_DISTANCE_MM,
             gain_spread: float = 0.1, mu: float | None = None,
             viewing_angle_deg: float = DEFAULT_VIEWING_ANGLE_DEG,
             viewing_angle_spread_deg: float = DEFAULT_VIEWING_ANGLE_SPREAD_DEG,
             axis_error_deg: float = DEFAULT_AXIS_ERROR_DEG,
             intensity_cd: float = DEFAULT_INTENSITY_CD,
             seed: int = 0, polariser: Polariser | None = None) -> SimRig:
        """A ring of `count` LEDs; from `seed`: gains uniformly in 1 +- `gain_spread`, each
        LED's viewing angle uniformly within +- `viewing_angle_spread_deg` of
        `viewing_angle_deg` (or exactly `mu` for every LED when given), and each axis tilted
        `axis_error_deg` off its nominal aim in a uniformly drawn direction."""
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
        angles = viewing_angle_deg + viewing_angle_spread_deg * rng.uniform(-1.0, 1.0, count)
        mus = (np.full(count, float(mu)) if mu is not None
               else np.array([mu_from_viewing_angle(a) for a in angles]))
        axes = tilt_axes(axes, np.radians(axis_error_deg), rng.uniform(0.0, 2 * np.pi, count))
        beams = {"viewing_angle_deg": float(viewing_angle_deg),
                 "viewing_angle_spread_deg": float(viewing_angle_spread_deg) if mu is None
                 else 0.0, "axis_error_deg": float(axis_error_deg), "seed": int(seed)}
        return cls(pos, axes, gains, mus, float(intensity_cd), beams, polariser=polariser)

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

    @classmethod
    def for_config(cls, config: Any, **kwargs: Any) -> SimRig:
        """The ring a loaded config describes: [rig] geometry, one LED per `leds.pins`, the
        fitted LED's `leds.intensity_cd` and `leds.viewing_angle_deg`; `kwargs` go to `ring`
        (seed, axis errors...)."""
        kwargs.setdefault("intensity_cd", float(config.leds.intensity_cd))
        kwargs.setdefault("viewing_angle_deg", float(config.leds.viewing_angle_deg))
        return cls.from_config(config.rig, count=len(config.leds.pins), **kwargs)

    def emission(self, led: int, directions: np.ndarray) -> np.ndarray:
        """cos^mu anisotropy of LED `led` toward unit directions (..., 3) leaving the LED."""
        c = np.clip(np.einsum("...i,i->...", directions, self.axes[led]), 0.0, None)
        mu = float(self.mu[led])
        return c if mu == 1.0 else np.power(c, mu)

    def to_rig(self, camera: CameraModel, **extra: Any) -> Rig:
        """The rig-file record (true intrinsics and LEDs) of DESIGN.md; `extra` adds top-level
        keys (e.g. a board or mirror pose)."""
        leds = [Led(position_mm=p.copy(), gain=float(g), axis=a.copy(), mu=float(m))
                for p, a, g, m in zip(self.positions_mm, self.axes, self.gains, self.mu,
                                      strict=True)]
        simulated = {"intensity_cd": self.intensity_cd, **self.extra,
                     "vignetting": camera.vignetting_record()}
        if self.polariser is not None:
            simulated["cross_polarised"] = self.polariser.to_json()
        meta = {"simulated": simulated, **extra}
        return Rig(K=camera.K, dist=camera.dist, leds=leds, extra=meta)

    def save(self, path: str | Path, camera: CameraModel, **extra: Any) -> Path:
        """Write rig.json (true values) atomically."""
        return save_rig(path, self.to_rig(camera, **extra))


def tilt_axes(axes: np.ndarray, tilt_rad: float, azimuth_rad: np.ndarray) -> np.ndarray:
    """Unit axes (N, 3) each turned by `tilt_rad` away from itself toward the direction at
    `azimuth_rad` about it (measured from the component of the camera's x axis across it)."""
    out = np.array(axes, dtype=float)
    if tilt_rad == 0.0:
        return out
    for i, (axis, phi) in enumerate(zip(out, azimuth_rad, strict=True)):
        e1 = np.array([1.0, 0.0, 0.0]) - axis[0] * axis
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        across = np.cos(phi) * e1 + np.sin(phi) * e2
        out[i] = np.cos(tilt_rad) * axis + np.sin(tilt_rad) * across
    return out
