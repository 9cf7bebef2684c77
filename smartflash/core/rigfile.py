"""Rig / calibration files: JSON with `K`, `dist` and `leds` (DESIGN.md "Conventions").

`leds` is a list in ring order; each entry has `position_mm` ([x, y, z], OpenCV camera frame,
mm), `gain` and, where known, `axis` (unit emission axis, camera frame) and `mu` (cos^mu
anisotropy). Extra top-level keys (residuals, board pose, metadata) are kept verbatim.

An LED's datasheet gives its viewing angle 2 theta_1/2, the full angle at which its intensity
falls to half of the on-axis value; for a cos^mu pattern that is mu = ln 0.5 / ln cos theta_1/2
(70 deg: mu = 3.5; 30 deg: mu = 20; 120 deg: the Lambertian mu = 1).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smartflash.core.atomic import atomic_write_json
from smartflash.core.config import RigConfig
from smartflash.core.documents import Arr, Num, Obj, Opt, load_json, validate
from smartflash.core.errors import CoreError

RIG_FILE_VERSION = 1


def nominal_positions(rig: RigConfig, count: int) -> np.ndarray:
    """(count, 3) LED positions in mm (camera frame) of the ring configured in `rig` (the
    config's [rig]): LED 0 at 12 o'clock (-y), clockwise as seen from the subject (toward -x),
    `ring_offset_mm` forward."""
    phi = np.arange(count) * (2.0 * np.pi / count)
    r = rig.ring_radius_mm
    return np.stack([-r * np.sin(phi), -r * np.cos(phi),
                     np.full(count, rig.ring_offset_mm)], axis=1)


def mu_from_viewing_angle(viewing_angle_deg: float) -> float:
    """The cos^mu exponent of an LED whose intensity halves at half its viewing angle."""
    if not 0.0 < viewing_angle_deg < 180.0:
        raise ValueError(f"viewing angle must be in (0, 180) degrees, got {viewing_angle_deg}")
    return float(np.log(0.5) / np.log(np.cos(np.radians(viewing_angle_deg) / 2.0)))


def viewing_angle_from_mu(mu: float) -> float:
    """The full angle (degrees) at half intensity of a cos^mu pattern (inverse of the above)."""
    if mu <= 0:
        raise ValueError(f"mu must be positive, got {mu}")
    return float(2.0 * np.degrees(np.arccos(0.5 ** (1.0 / mu))))


class RigFileError(CoreError, ValueError):
    """A rig or calibration file is missing, unreadable or malformed (the message names it)."""


@dataclass
class Led:
    """One LED of the ring: position in mm (camera frame), relative gain, optional anisotropy."""

    position_mm: np.ndarray
    gain: float = 1.0
    axis: np.ndarray | None = None
    mu: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"position_mm": [float(v) for v in self.position_mm],
                               "gain": float(self.gain)}
        if self.axis is not None:
            out["axis"] = [float(v) for v in self.axis]
        if self.mu is not None:
            out["mu"] = float(self.mu)
        out.update(self.extra)
        return out


@dataclass
class Rig:
    """Intrinsics, distortion (OpenCV order) and the LEDs in ring order."""

    K: np.ndarray
    dist: np.ndarray
    leds: list[Led]
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def positions_mm(self) -> np.ndarray:
        """(N, 3) LED positions in mm, camera frame."""
        return np.array([led.position_mm for led in self.leds], dtype=float)

    @property
    def gains(self) -> np.ndarray:
        return np.array([led.gain for led in self.leds], dtype=float)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"version": RIG_FILE_VERSION,
                               "K": np.asarray(self.K, dtype=float).tolist(),
                               "dist": np.asarray(self.dist, dtype=float).ravel().tolist(),
                               "leds": [led.to_json() for led in self.leds]}
        out.update({k: v for k, v in self.extra.items() if k not in out})
        return out


def _vector(value: Any, length: int, where: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (length,) or not np.all(np.isfinite(arr)):
        raise RigFileError(f"{where} must be {length} finite numbers, got {value!r}")
    return arr


def rig_from_json(data: dict[str, Any], source: str = "<rig>") -> Rig:
    """Build a Rig from parsed JSON, raising RigFileError naming `source` and the bad key."""
    try:
        K = np.asarray(data["K"], dtype=float)
        dist = np.asarray(data.get("dist", [0, 0, 0, 0, 0]), dtype=float).ravel()
        raw_leds = data["leds"]
    except KeyError as err:
        raise RigFileError(f"{source}: missing key {err.args[0]!r}") from None
    except (TypeError, ValueError) as err:
        raise RigFileError(f"{source}: K/dist are not numeric: {err}") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise RigFileError(f"{source}: K must be a 3x3 matrix of finite numbers")
    if not isinstance(raw_leds, list) or not raw_leds:
        raise RigFileError(f"{source}: 'leds' must be a non-empty list")
    leds = []
    for i, entry in enumerate(raw_leds):
        where = f"{source}: leds[{i}]"
        if not isinstance(entry, dict) or "position_mm" not in entry:
            raise RigFileError(f"{where} needs 'position_mm'")
        known = {"position_mm", "gain", "axis", "mu"}
        axis = entry.get("axis")
        leds.append(Led(position_mm=_vector(entry["position_mm"], 3, f"{where}.position_mm"),
                        gain=float(entry.get("gain", 1.0)),
                        axis=None if axis is None else _vector(axis, 3, f"{where}.axis"),
                        mu=None if entry.get("mu") is None else float(entry["mu"]),
                        extra={k: v for k, v in entry.items() if k not in known}))
    extra = {k: v for k, v in data.items() if k not in {"K", "dist", "leds", "version"}}
    return Rig(K=K, dist=dist, leds=leds, extra=extra)


def load_rig(path: str | os.PathLike[str]) -> Rig:
    """Read a rig/calibration JSON file."""
    source = str(path)
    data = load_json(path, RigFileError, what="rig file")
    if not isinstance(data, dict):
        raise RigFileError(f"{source}: top level must be a JSON object")
    return rig_from_json(validate(data, RIG_SCHEMA, source, RigFileError), source)


_VEC3 = Arr(Num(-1e7, 1e7), 3, 3)
# DESIGN.md "Conventions": K, dist (OpenCV order), leds in ring order with position_mm, gain
# and where known axis and mu; what rig_from_json then relies on.
RIG_SCHEMA = Obj({"K": Arr(Arr(Num(-1e9, 1e9), 3, 3), 3, 3), "dist": Arr(Num(), 0, 14),
                  "leds": Arr(Obj({"position_mm": _VEC3, "gain": Num(0, 1e6),
                                   "axis": Opt(_VEC3), "mu": Opt(Num(0, 1e6))},
                                  required=("position_mm",)), 1, 1024)},
                 required=("K", "leds"))


def save_rig(path: str | os.PathLike[str], rig: Rig) -> Path:
    """Write a rig/calibration JSON file atomically."""
    return atomic_write_json(path, rig.to_json())
