"""Light calibration on the device: the pose folders it captures and where the result goes.

    <data_root>/calibration-sessions/<name>/pose-<k>/ambient.jpg, 0.jpg ... 7.jpg
    <data_root>/calibration-sessions/<name>/gains/ambient.jpg, 0.jpg ... (white card)
    <data_root>/calibration-sessions/<name>/response/bracket-00.jpg ..., bracket.json  (the
                                                 card under LED 0 at a bracket of speeds)
    <data_root>/calibration-sessions/<name>/pose-<k>-retake<n>/, gains-retake<n>/ (captured
                                                 again after a fault; the first is kept)
    <data_root>/calibration-sessions/<name>/view-<k>/ambient.jpg  board views (intrinsics)
    <data_root>/calibration/intrinsics.json      camera intrinsics (the guided step on the
                                                 device, or `smartflash calibrate intrinsics`)
    <data_root>/calibration/<name>.json          LED positions (and gains) found from those
    <data_root>/calibration/latest.json          a copy of the newest, read by the solver

The folder layout is what `smartflash calibrate lights` reads; the solving itself is the
calibration pipeline's (mirror + ChArUco board of config [calibration.board]), run here in a
worker with progress. Each LED's beam (axis, cos^mu falloff) and gain come from the board
lying flat with the white card over its window, lit by each LED (pipeline.calibration.beams):
without them every LED counts as equally bright and aimed as built, with the datasheet's
viewing angle, which a real ring's spread turns into degrees of normal error. The card at a
bracket of shutter speeds (rig.bracket) gives the camera's JPEG response curve
(pipeline.calibration.response): stored in the calibration file as "response", it linearises
the card's own JPEGs for the beam fit and every later JPEG the solver reads. Where the card
was metered (capture.auto_exposure = "calibration"), its exposure is stored as "exposure".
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
from smartflash.core.calibration_files import CALIBRATION, LATEST
from smartflash.core.config import Config
from smartflash.core.errors import check_cancel
from smartflash.core.rigfile import load_rig, mu_from_viewing_angle, save_rig
from smartflash.core.session import FORMAT_VERSION, STATUS_INCOMPLETE, Session
from smartflash.rig.capture import AMBIENT

CALIBRATION_SESSIONS = "calibration-sessions"
INTRINSICS = "intrinsics.json"
GAINS = "gains"
RESPONSE = "response"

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


def new_response_session(data_root: Path, name: str,
                         info: dict[str, Any] | None = None) -> Session:
    """A fresh session folder for the response bracket of the gain step."""
    path, attempt = _first_free(lambda n: _attempt(
        data_root / CALIBRATION_SESSIONS / name / RESPONSE, n))
    return _new_session(path, name, {"kind": "calibration-response", "attempt": attempt},
                        info)


def intrinsics_path(data_root: Path) -> Path:
    return data_root / CALIBRATION / INTRINSICS


def calibration_saved(data_root: Path, name: str) -> bool:
    """Whether the LED positions of calibration `name` have been saved."""
    return (data_root / CALIBRATION / f"{name}.json").is_file()


def gains_measured(calibration: Path) -> bool:
    """Whether a calibration's LED gains were measured: its `gains_measured` flag, or for a
    rig file without one (written by other tools), whether any gain differs from 1."""
    try:
        rig = load_rig(calibration)
    except ValueError:
        return False
    flag = rig.extra.get("gains_measured")
    return bool(flag) if flag is not None else bool(np.any(rig.gains != 1.0))


def beam_info(calibration: Path) -> Any:
    """What the beams pages show of a calibration (pages.BeamInfo), or None when it has no
    beams (no file, unreadable, or LEDs without axes)."""
    from smartflash.appliance.pages import BeamInfo

    try:
        rig = load_rig(calibration)
    except ValueError:
        return None
    if any(led.axis is None or led.mu is None for led in rig.leds):
        return None
    beams = rig.extra.get("beams")
    measured = isinstance(beams, dict) and not rig.extra.get("emission", {}).get("assumed")
    offsets = [tuple(led.extra.get("aim_offset_deg", (0.0, 0.0))) for led in rig.leds]
    residual = max((float(led.extra.get("beam_residual", 0.0)) for led in rig.leds),
                   default=None) if measured else None
    return BeamInfo(aim_offset_deg=offsets, mu=[float(led.mu) for led in rig.leds],
                    gains=[float(led.gain) for led in rig.leds], residual=residual,
                    flat_field=bool(measured and beams.get("flat_field")), measured=measured)


class LightLocator:
    """Finds the LED positions (and beams and gains) from the captured calibration and
    stores it.

    `calibrate` and `measure_beams` default to the calibration pipeline's calibrate_lights
    and calibrate_beams (tests hand in doubles with the same signatures); `check_poses`
    False leaves each pose unchecked as it is taken (for doubles that read no frames).
    """

    def __init__(self, data_root: Path, config: Config,
                 calibrate: Callable[..., Any] | None = None,
                 measure_beams: Callable[..., Any] | None = None,
                 check_poses: bool = True) -> None:
        self.data_root = data_root
        self.config = config
        self.check_poses = check_poses
        self._calibrate = calibrate
        self._measure_beams = measure_beams

    def locate(self, name: str, pose_dirs: Sequence[Path], progress: Progress,
               cancel: threading.Event, gain_dir: Path | None = None,
               bracket_dir: Path | None = None,
               exposure: dict[str, Any] | None = None) -> Path:
        """Solve the poses (then the response from `bracket_dir` and the beams and gains from
        `gain_dir`, if given), save `<name>.json` (with the card's metered `exposure`, if
        any) and `latest.json`; return the saved file."""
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
        self._store_nominal_beams(target, exposure)
        self._store_optics(target, pose_dirs)
        if gain_dir is not None:
            try:
                lut = None
                if bracket_dir is not None:
                    progress(share, "camera response")
                    lut = self._store_response(target, bracket_dir)
                progress(share, "measuring LED beams")
                self._store_beams(target, gain_dir, intrinsics, board, cancel, lut)
            except Exception:
                # the positions are good: keep them (gains not measured), then report why
                atomic_write_bytes(folder / LATEST, target.read_bytes())
                raise
            check_cancel(cancel, "calibration")
        atomic_write_bytes(folder / LATEST, target.read_bytes())
        return target

    def pose_checker(self, pose: int, earlier: list[Any]) -> Any:
        """The checks of mirror pose `pose` (0-based) as its frames arrive
        (appliance/pose_check.py); `earlier`: the mirror normals of the poses kept."""
        from smartflash.appliance.pose_check import PoseChecker, Unchecked
        from smartflash.pipeline.calibration.board import spec_from_config
        from smartflash.pipeline.calibration.intrinsics import Intrinsics

        if not self.check_poses:
            return Unchecked()
        path = intrinsics_path(self.data_root)
        K = dist = None
        if path.is_file():
            intrinsics = Intrinsics.load(path)
            K, dist = np.asarray(intrinsics.K, float), np.asarray(intrinsics.dist, float)
        return PoseChecker(spec_from_config(self.config), K, dist, self.config.rig,
                           len(self.config.leds.pins), earlier, pose,
                           self.config.calibration.led_radius_mm)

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

    def _aim_and_mu(self) -> tuple[tuple[float, float, float], float]:
        """The ring as built: aimed at the working distance, the fitted LED's mu."""
        return ((0.0, 0.0, float(self.config.rig.working_distance_mm)),
                mu_from_viewing_angle(self.config.leds.viewing_angle_deg))

    def _store_nominal_beams(self, target: Path, exposure: dict[str, Any] | None) -> None:
        """The beams as built, until (or unless) the white card measures them; the card's
        metered exposure."""
        from smartflash.pipeline.calibration.beams import assume_nominal_beams

        rig = load_rig(target)
        assume_nominal_beams(rig, *self._aim_and_mu())
        if exposure is not None and exposure.get("source") == "auto":
            rig.extra["exposure"] = exposure
        save_rig(target, rig)

    def _store_optics(self, target: Path, pose_dirs: Sequence[Path]) -> None:
        """The lens's focal length and focus distance at calibration time (the first pose's
        EXIF, else what the camera reported): a capture at another zoom or focus moves the
        LEDs relative to the camera, and its trust grade says so."""
        from smartflash.pipeline.photometry.trust import capture_optics

        found = capture_optics(Path(pose_dirs[0])) if pose_dirs else {}
        if found:
            rig = load_rig(target)
            rig.extra["optics"] = found
            save_rig(target, rig)

    def _store_response(self, target: Path, bracket_dir: Path) -> np.ndarray:
        """Fit the camera's response from the bracket, store it in `target`; its luma table
        (for the card's frames)."""
        from smartflash.pipeline.calibration.response import fit_bracket_folder

        curve = fit_bracket_folder(bracket_dir)
        rig = load_rig(target)
        rig.extra["response"] = {**curve.to_json(), "session": str(bracket_dir)}
        save_rig(target, rig)
        return curve.luma_lut

    def _store_beams(self, target: Path, gain_dir: Path, intrinsics: Any, board: Any,
                     cancel: threading.Event, lut: np.ndarray | None = None) -> None:
        """Fit the beams and gains with the positions just saved (the card's JPEGs through
        `lut`, the fitted response, where given) and write them into `target`."""
        measure = self._measure_beams or _pipeline_beams()
        rig = load_rig(target)
        aim, mu = self._aim_and_mu()
        fit = measure(gain_dir, rig.positions_mm, intrinsics, board, aim_mm=aim, mu_start=mu,
                      cancel=cancel, lut=lut)
        fit.apply(rig, str(gain_dir))
        save_rig(target, rig)


def _pipeline_calibrate() -> Callable[..., Any]:
    from smartflash.pipeline.calibration.lights import calibrate_lights

    return calibrate_lights


def _pipeline_beams() -> Callable[..., Any]:
    from smartflash.pipeline.calibration.beams import calibrate_beams

    return calibrate_beams
