"""Where a data root keeps its calibration files: written by the device's light calibration,
read by the capture (its metered exposure, its response curve) and by the solver.

    <data_root>/calibration/intrinsics.json      camera intrinsics
    <data_root>/calibration/<name>.json          LED positions (and gains) of one calibration
    <data_root>/calibration/latest.json          a copy of the newest
"""

from __future__ import annotations

from pathlib import Path

CALIBRATION = "calibration"
LATEST = "latest.json"


def latest_path(data_root: Path) -> Path:
    """The newest calibration's copy under `data_root` (it may not exist yet)."""
    return Path(data_root) / CALIBRATION / LATEST


def latest_calibration(data_root: Path) -> Path | None:
    """The newest calibration file under `data_root`, None where there is none."""
    path = latest_path(data_root)
    return path if path.is_file() else None
