"""The lights of an appliance session solved on a desktop, as the appliance chooses them.

A session folder from `smartflash capture` or the stick has images and session.json but no
lights.txt until the appliance solved it. `smartflash solve SESSION` then does what the
appliance does (appliance/solving.py): the calibration beside the session (the data root's
`calibration/latest.json` for `<root>/sessions/<name>/`, the stick's
`smartflash/calibration/latest.json` for `smartflash/<name>/`) with the near-light method,
else the directions toward the nominal ring of the session's recorded [rig] config from the
subject on the axis at the working distance (docs/lights.md), and the result's trust grade
says "uncalibrated".
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smartflash.appliance.solving import LIGHTS_FILE, lights_for
from smartflash.core.config import RigConfig, load_config
from smartflash.core.session import MANIFEST, frames_of, read_manifest

CALIBRATION_LATEST = ("calibration", "latest.json")


@dataclass
class SessionLights:
    """What a desktop solve of an appliance session uses: the calibration found (or None)
    and, without one, the nominal directions of the captured LEDs."""

    calibration: Path | None
    directions: np.ndarray | None
    working_distance_mm: float


def calibration_beside(session_dir: Path) -> Path | None:
    """The calibration of the device that wrote `session_dir`, where it keeps it."""
    for root in (session_dir.parent.parent, session_dir.parent):
        path = root.joinpath(*CALIBRATION_LATEST)
        if path.is_file() and not path.is_symlink():
            return path
    return None


def _rig(manifest: dict[str, Any]) -> tuple[RigConfig, int]:
    """The session's recorded [rig] and ring size, else the configured ones."""
    config = load_config()
    recorded = manifest.get("config") or {}
    rig = recorded.get("rig") or {}
    try:
        chosen = RigConfig(float(rig["ring_radius_mm"]), float(rig["ring_offset_mm"]),
                           float(rig["working_distance_mm"]))
    except (KeyError, TypeError, ValueError):
        chosen = config.rig
    pins = (recorded.get("leds") or {}).get("pins") or config.leds.pins
    return chosen, len(pins)


def session_lights(folder: str | Path, calibration: str | Path | None = None
                   ) -> SessionLights | None:
    """The lights for an appliance session with no lights.txt (None: not such a session,
    so the folder's own lights.txt or --lights apply)."""
    folder = Path(folder)
    if not (folder / MANIFEST).is_file() or (folder / LIGHTS_FILE).exists():
        return None
    manifest = read_manifest(folder)
    rig, ring = _rig(manifest)
    found = Path(calibration) if calibration is not None else calibration_beside(folder)
    if found is not None:
        return SessionLights(found, None, rig.working_distance_mm)
    leds = sorted({f.led for f in frames_of(manifest) if f.led is not None})
    directions, _ = lights_for(rig, leds, None, ring)
    return SessionLights(None, directions, rig.working_distance_mm)
