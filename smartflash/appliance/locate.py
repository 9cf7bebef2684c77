"""Light calibration on the device: the pose folders it captures and where the result goes.

    <data_root>/calibration-sessions/<name>/pose-<k>/ambient.jpg, 0.jpg ... 7.jpg
    <data_root>/calibration/intrinsics.json      camera intrinsics (`smartflash calibrate`)
    <data_root>/calibration/<name>.json          the LED positions found from those poses
    <data_root>/calibration/latest.json          a copy of the newest, read by the solver

The folder layout is what `smartflash calibrate lights` reads; the solving itself is the
calibration pipeline's (mirror + ChArUco board), run here in a worker with progress.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from smartflash import __version__
from smartflash.core.atomic import atomic_write_bytes
from smartflash.core.session import FORMAT_VERSION, STATUS_INCOMPLETE, Session

CALIBRATION_SESSIONS = "calibration-sessions"
CALIBRATION = "calibration"
INTRINSICS = "intrinsics.json"
LATEST = "latest.json"

Progress = Callable[[float, str], None]


def calibration_name(when: float | None = None) -> str:
    """A FAT-safe name for a calibration run, by local time."""
    return time.strftime("calib-%Y%m%d-%H%M%S", time.localtime(when))


def pose_dir(data_root: Path, name: str, pose: int) -> Path:
    return data_root / CALIBRATION_SESSIONS / name / f"pose-{pose}"


def new_pose_session(data_root: Path, name: str, pose: int,
                     info: dict[str, Any] | None = None) -> Session:
    """A fresh session folder for one mirror pose (never reused: exclusive mkdir)."""
    path = pose_dir(data_root, name, pose)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.mkdir()
    manifest: dict[str, Any] = {
        "format_version": FORMAT_VERSION, "software": f"smartflash {__version__}",
        "session": f"{name}/{path.name}", "kind": "calibration-pose", "pose": pose,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "status": STATUS_INCOMPLETE,
        "error": None, "images": [], "exports": [], **(info or {})}
    session = Session(path, manifest)
    session.save()
    return session


def latest_path(data_root: Path) -> Path:
    return data_root / CALIBRATION / LATEST


class LightLocator:
    """Finds the LED positions from the captured mirror poses and stores the calibration."""

    def __init__(self, data_root: Path,
                 calibrate: Callable[..., Any] | None = None) -> None:
        self.data_root = data_root
        self._calibrate = calibrate

    def locate(self, name: str, pose_dirs: Sequence[Path], progress: Progress,
               cancel: threading.Event) -> Path:
        """Solve the poses, save `<name>.json` and `latest.json`; return the saved file."""
        from smartflash.pipeline.calibration.board import BoardSpec
        from smartflash.pipeline.calibration.intrinsics import Intrinsics

        calibrate = self._calibrate or _pipeline_calibrate()
        intrinsics = Intrinsics.load(self.data_root / CALIBRATION / INTRINSICS)
        result = calibrate(list(pose_dirs), intrinsics, BoardSpec(), progress)
        if cancel.is_set():
            raise InterruptedError("calibration cancelled")
        folder = self.data_root / CALIBRATION
        folder.mkdir(parents=True, exist_ok=True)
        target = folder / f"{name}.json"
        result.save(target)
        atomic_write_bytes(folder / LATEST, target.read_bytes())
        return target


def _pipeline_calibrate() -> Callable[..., Any]:
    from smartflash.pipeline.calibration.lights import calibrate_lights

    return calibrate_lights
