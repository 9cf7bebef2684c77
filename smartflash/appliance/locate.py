"""Light calibration on the device: the pose folders it captures and where the result goes.

    <data_root>/calibration-sessions/<name>/pose-<k>/ambient.jpg, 0.jpg ... 7.jpg
    <data_root>/calibration-sessions/<name>/gains/ambient.jpg, 0.jpg ... (white card)
    <data_root>/calibration-sessions/<name>/pose-<k>-retake<n>/, gains-retake<n>/ (captured
                                                 again after a fault; the first is kept)
    <data_root>/calibration-sessions/<name>/view-<k>/ambient.jpg  board views (intrinsics)
    <data_root>/calibration/intrinsics.json      camera intrinsics (the guided step on the
                                                 device, or `smartflash calibrate intrinsics`)
    <data_root>/calibration/<name>.json          LED positions (and gains) found from those
    <data_root>/calibration/latest.json          a copy of the newest, read by the solver

The folder layout is what `smartflash calibrate lights` reads; the solving itself is the
calibration pipeline's (mirror + ChArUco board of config [calibration.board]), run here in a
worker with progress. The gains come from the board's white paper lit by each LED
(pipeline.calibration.gains): without them every LED counts as equally bright, which the
narrow light cone of a small ring turns into degrees of normal error.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from smartflash import __version__
from smartflash.core.atomic import atomic_write_bytes
from smartflash.core.config import Config
from smartflash.core.errors import check_cancel
from smartflash.core.rigfile import load_rig, save_rig
from smartflash.core.session import FORMAT_VERSION, STATUS_INCOMPLETE, Session
from smartflash.rig.capture import AMBIENT

CALIBRATION_SESSIONS = "calibration-sessions"
CALIBRATION = "calibration"
INTRINSICS = "intrinsics.json"
LATEST = "latest.json"
GAINS = "gains"

Progress = Callable[[float, str], None]


def calibration_name(when: float | None = None) -> str:
    """A FAT-safe name for a calibration run, by local time."""
    return time.strftime("calib-%Y%m%d-%H%M%S", time.localtime(when))


def pose_dir(data_root: Path, name: str, pose: int, attempt: int = 0) -> Path:
    """The folder of mirror pose `pose` (0-based); a retake (`attempt` >= 1) gets its own."""
    return _attempt(data_root / CALIBRATION_SESSIONS / name / f"pose-{pose}", attempt)


def gains_dir(data_root: Path, name: str, attempt: int = 0) -> Path:
    return _attempt(data_root / CALIBRATION_SESSIONS / name / GAINS, attempt)


def _attempt(path: Path, attempt: int) -> Path:
    return path.with_name(f"{path.name}-retake{attempt}") if attempt else path


def _first_free(folder: Callable[[int], Path]) -> tuple[Path, int]:
    """The first of folder(0), folder(1), ... that does not exist: a capture retaken after a
    fault or a failed step never reuses (or overwrites) the earlier one."""
    attempt = 0
    while folder(attempt).exists():
        attempt += 1
    return folder(attempt), attempt


def _new_session(path: Path, name: str, kind: dict[str, Any],
                 info: dict[str, Any] | None) -> Session:
    """A fresh calibration capture folder (never reused: exclusive mkdir)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.mkdir()
    manifest: dict[str, Any] = {
        "format_version": FORMAT_VERSION, "software": f"smartflash {__version__}",
        "session": f"{name}/{path.name}", **kind,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "status": STATUS_INCOMPLETE,
        "error": None, "images": [], "exports": [], **(info or {})}
    session = Session(path, manifest)
    session.save()
    return session


def new_pose_session(data_root: Path, name: str, pose: int,
                     info: dict[str, Any] | None = None) -> Session:
    """A fresh session folder for one mirror pose (a retake gets the next free name)."""
    path, attempt = _first_free(lambda n: pose_dir(data_root, name, pose, n))
    return _new_session(path, name, {"kind": "calibration-pose", "pose": pose,
                                     "attempt": attempt}, info)


def view_dir(data_root: Path, name: str, view: int, attempt: int = 0) -> Path:
    """The folder of board view `view` (0-based) of the intrinsics step."""
    return _attempt(data_root / CALIBRATION_SESSIONS / name / f"view-{view}", attempt)


def new_view_session(data_root: Path, name: str, view: int,
                     info: dict[str, Any] | None = None) -> Session:
    """A fresh session folder for one board view of the intrinsics step (ambient.jpg only)."""
    path, attempt = _first_free(lambda n: view_dir(data_root, name, view, n))
    return _new_session(path, name, {"kind": "intrinsics-view", "view": view,
                                     "attempt": attempt}, info)


def new_gain_session(data_root: Path, name: str,
                     info: dict[str, Any] | None = None) -> Session:
    """A fresh session folder for the white card lit by each LED (the gain step)."""
    path, attempt = _first_free(lambda n: gains_dir(data_root, name, n))
    return _new_session(path, name, {"kind": "calibration-gains", "attempt": attempt}, info)


def intrinsics_path(data_root: Path) -> Path:
    return data_root / CALIBRATION / INTRINSICS


def calibration_saved(data_root: Path, name: str) -> bool:
    """Whether the LED positions of calibration `name` have been saved."""
    return (data_root / CALIBRATION / f"{name}.json").is_file()


def latest_path(data_root: Path) -> Path:
    return data_root / CALIBRATION / LATEST


def gains_measured(calibration: Path) -> bool:
    """Whether a calibration's LED gains were measured: its `gains_measured` flag, or for a
    rig file without one (written by other tools), whether any gain differs from 1."""
    try:
        rig = load_rig(calibration)
    except ValueError:
        return False
    flag = rig.extra.get("gains_measured")
    return bool(flag) if flag is not None else bool(np.any(rig.gains != 1.0))


class LightLocator:
    """Finds the LED positions (and gains) from the captured calibration and stores it.

    `calibrate` and `measure_gains` default to the calibration pipeline's calibrate_lights
    and calibrate_gains (tests hand in doubles with the same signatures).
    """

    def __init__(self, data_root: Path, config: Config,
                 calibrate: Callable[..., Any] | None = None,
                 measure_gains: Callable[..., Any] | None = None) -> None:
        self.data_root = data_root
        self.config = config
        self._calibrate = calibrate
        self._measure_gains = measure_gains

    def locate(self, name: str, pose_dirs: Sequence[Path], progress: Progress,
               cancel: threading.Event, gain_dir: Path | None = None) -> Path:
        """Solve the poses (then the gains from `gain_dir`, if given), save `<name>.json` and
        `latest.json`; return the saved file."""
        from smartflash.pipeline.calibration.board import spec_from_config
        from smartflash.pipeline.calibration.intrinsics import Intrinsics

        calibrate = self._calibrate or _pipeline_calibrate()
        board = spec_from_config(self.config)
        intrinsics = Intrinsics.load(self.data_root / CALIBRATION / INTRINSICS)
        share = 0.85 if gain_dir is not None else 1.0
        result = calibrate(list(pose_dirs), intrinsics, board,
                           lambda f, m: progress(share * f, m),
                           led_radius_mm=self.config.calibration.led_radius_mm, cancel=cancel)
        check_cancel(cancel, "calibration")
        folder = self.data_root / CALIBRATION
        folder.mkdir(parents=True, exist_ok=True)
        target = folder / f"{name}.json"
        result.save(target)
        if gain_dir is not None:
            progress(share, "measuring LED gains")
            try:
                self._store_gains(target, gain_dir, intrinsics, board, cancel)
            except Exception:
                # the positions are good: keep them (gains not measured), then report why
                atomic_write_bytes(folder / LATEST, target.read_bytes())
                raise
            check_cancel(cancel, "calibration")
        atomic_write_bytes(folder / LATEST, target.read_bytes())
        return target

    def check_view(self, folder: Path, view: int) -> int:
        """The board's corners found in a view's ambient frame; a CalibrationError (the page
        names the view to retake) when too few for the intrinsics."""
        from smartflash.pipeline.calibration.board import spec_from_config
        from smartflash.pipeline.calibration.detect import BoardDetector
        from smartflash.pipeline.calibration.errors import CalibrationError
        from smartflash.pipeline.calibration.images import find_frame, read_grey8
        from smartflash.pipeline.calibration.intrinsics import MIN_CORNERS

        path = find_frame(folder, AMBIENT)
        found = len(BoardDetector(spec_from_config(self.config)).detect(read_grey8(path)))
        if found < MIN_CORNERS:
            raise CalibrationError(f"{path}: {found} board corners, need {MIN_CORNERS}: keep "
                                   "the whole board in view, sharp and evenly lit",
                                   oled=f"Board not found in view {view + 1}",
                                   fix="Hold MODE: retake")
        return found

    def intrinsics(self, view_dirs: Sequence[Path], progress: Progress,
                   cancel: threading.Event) -> Path:
        """Camera intrinsics from the board views (each folder's ambient frame), saved as
        intrinsics.json; a CalibrationError says which views to shoot again."""
        from smartflash.pipeline.calibration.board import spec_from_config
        from smartflash.pipeline.calibration.images import find_frame
        from smartflash.pipeline.calibration.intrinsics import calibrate_intrinsics

        progress(0.1, "finding the board")
        images = [find_frame(folder, AMBIENT) for folder in view_dirs]
        result = calibrate_intrinsics(images, spec_from_config(self.config))
        check_cancel(cancel, "intrinsics")
        progress(0.9, f"rms {result.rms_px:.2f} px")
        return result.save(intrinsics_path(self.data_root))

    def _store_gains(self, target: Path, gain_dir: Path, intrinsics: Any, board: Any,
                     cancel: threading.Event) -> None:
        """Measure the gains with the positions just saved and write them into `target`."""
        measure = self._measure_gains or _pipeline_gains()
        rig = load_rig(target)
        aim = (0.0, 0.0, self.config.rig.working_distance_mm)
        if all(led.axis is not None for led in rig.leds):
            axes = np.array([led.axis for led in rig.leds])
            mu = rig.leds[0].mu if rig.leds[0].mu is not None else 1.0
        else:
            # The calibration does not measure the emission axes; the gains are fitted with
            # every LED aimed at the subject centre (cos^1 pattern) and that model is written
            # with them, so the solver uses the very model the gains belong to.
            axes = np.asarray(aim) - rig.positions_mm
            axes /= np.linalg.norm(axes, axis=1, keepdims=True)
            mu = 1.0
            rig.extra["emission"] = {"assumed": True, "aim_mm": list(aim), "mu": mu}
        gains = measure(gain_dir, rig.positions_mm, intrinsics, board, axes=axes, mu=mu,
                        aim_mm=aim, cancel=cancel)
        if len(gains) != len(rig.leds):
            raise ValueError(f"{gain_dir}: {len(gains)} gains for {len(rig.leds)} LEDs")
        for led, gain, axis in zip(rig.leds, gains, axes, strict=True):
            led.gain, led.axis, led.mu = float(gain), axis, mu
        rig.extra["gains_measured"] = True
        rig.extra["gains_session"] = str(gain_dir)
        save_rig(target, rig)


def _pipeline_calibrate() -> Callable[..., Any]:
    from smartflash.pipeline.calibration.lights import calibrate_lights

    return calibrate_lights


def _pipeline_gains() -> Callable[..., Any]:
    from smartflash.pipeline.calibration.gains import calibrate_gains

    return calibrate_gains
