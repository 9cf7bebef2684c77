"""Solving a captured session on the device: light directions, preview, full result.

Directions come from the latest light calibration (LED positions, camera frame) when there is
one, else from the nominal ring of config [rig]; either way they point from the subject centre
on the optical axis at the working distance toward each LED (distant-light approximation,
DESIGN.md frames) and are written into the session as `lights.txt`, so `smartflash solve` on
the exported session gives the same result. The preview is solved at 1/preview_scale first and
shown on the OLED; the full-resolution result goes to `<session>/results/`. With a calibration
and an engine that offers it, the near-light method (LED positions, gains and axes from the
rig file) is used instead of the configured distant-light method. With `viewer_long_side`
the full result gets its viewer page too (`results/viewer/`, pipeline/viewer), which the
export carries to the stick with the rest.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from smartflash.appliance.locate import gains_measured
from smartflash.core.atomic import atomic_write_bytes
from smartflash.core.config import RigConfig
from smartflash.core.frames import cv_to_photometric
from smartflash.core.rigfile import load_rig, nominal_positions
from smartflash.pipeline.photometry.quality import quality_figures
from smartflash.pipeline.photometry.trust import DEFAULT_MAX_AGE_DAYS, attach_trust

if TYPE_CHECKING:
    from smartflash.pipeline.photometry.api import SolveResult

log = logging.getLogger(__name__)

LIGHTS_FILE = "lights.txt"
THUMB_WIDTH = 128

Progress = Callable[[float, str], None]


def light_directions(positions_mm: np.ndarray, working_distance_mm: float) -> np.ndarray:
    """Unit directions (photometric frame) from (0, 0, working distance) toward each LED."""
    v = np.asarray(positions_mm, float) - np.array([0.0, 0.0, working_distance_mm])
    return cv_to_photometric(v / np.linalg.norm(v, axis=1, keepdims=True))


def lights_for(rig: RigConfig, leds: int | Sequence[int], calibration: Path | None,
               ring: int | None = None) -> tuple[np.ndarray, str]:
    """Directions for the captured LEDs (`leds`: their ring indices, or a count meaning
    0..count-1, of a ring of `ring` LEDs) and where they came from (calibration or nominal)."""
    chosen = list(range(leds)) if isinstance(leds, int) else list(leds)
    ring = ring if ring is not None else max(chosen) + 1
    if calibration is not None and calibration.is_file():
        positions = load_rig(calibration).positions_mm
        if len(positions) == ring:
            return (light_directions(positions[chosen], rig.working_distance_mm),
                    str(calibration))
    return (light_directions(nominal_positions(rig, ring)[chosen], rig.working_distance_mm),
            "nominal")


def write_lights(session_dir: Path, directions: np.ndarray) -> Path:
    text = "".join(f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in directions)
    return atomic_write_bytes(session_dir / LIGHTS_FILE, text.encode("ascii"))


@dataclass
class SolveSummary:
    """The result shown on the OLED: a small normal map and quality figures."""

    out_dir: Path
    normal: np.ndarray
    rows: list[str] = field(default_factory=list)


def quality_rows(result_dir: Path, meta: dict) -> list[str]:
    """"NN% solved" (solved / masked pixels), "fit err N.N%" (median RMS residual / albedo:
    how far the photos depart from the shape found) and the size solved."""
    figures = quality_figures(result_dir, meta)
    rows = [f"{100.0 * (figures['coverage'] or 0.0):.0f}% solved"]
    if figures["residual"] is not None:
        rows.append(f"fit err {100.0 * figures['residual']:.1f}%")
    rows.append(f"{meta.get('width', '?')}x{meta.get('height', '?')} px")
    return rows


class SessionSolver:
    """Preview then full solve of a session folder with the photometric engine."""

    def __init__(self, method: str, preview_scale: int, rig: RigConfig,
                 calibration: Callable[[], Path | None],
                 viewer_long_side: int | None = None, near_method: str = "robust",
                 full_maps: bool = False, ring: int | None = None,
                 stick_formats: bool = False,
                 max_age_days: float = DEFAULT_MAX_AGE_DAYS) -> None:
        self.method = method
        self.ring = ring  # LEDs on the ring (None: as many as the session captured)
        self.preview_scale = preview_scale
        self.rig = rig
        self.calibration = calibration
        self.viewer_long_side = viewer_long_side  # None: no viewer page
        self.near_method = near_method
        self.full_maps = full_maps
        self.stick_formats = stick_formats  # results/formats/ (pipeline/formats) for the stick
        self.max_age_days = max_age_days

    def solve(self, session_dir: Path, leds: int | Sequence[int], progress: Progress,
              cancel: threading.Event,
              on_preview: Callable[[SolveSummary], None]) -> SolveSummary:
        from smartflash.pipeline.photometry.api import ALL_METHODS, solve_folder

        calibration = self.calibration()
        directions, source = lights_for(self.rig, leds, calibration, self.ring)
        write_lights(session_dir, directions)
        options: dict = {"method": self.method, "full_maps": self.full_maps}
        if calibration is not None and source != "nominal" and "near" in ALL_METHODS:
            # near lights with the calibrated LED positions, gains and emission axes
            options = {"method": "near", "calibration": calibration,
                       "distance": self.rig.working_distance_mm,
                       "near_method": self.near_method, "full_maps": self.full_maps}
        results = session_dir / "results"
        if self.preview_scale > 1:
            preview = solve_folder(session_dir, results / "preview",
                                   preview_scale=self.preview_scale, cancel=cancel,
                                   progress=lambda f, m: progress(0.2 * f, m), **options)
            on_preview(SolveSummary(preview.out_dir, preview.thumbnail,
                                    quality_rows(preview.out_dir, preview.meta)))
        full = solve_folder(session_dir, results, cancel=cancel,
                            progress=lambda f, m: progress(0.2 + 0.8 * f, m),
                            viewer_side=self.viewer_long_side, **options)
        trust = attach_trust(full.out_dir, session_dir,
                             calibration if source != "nominal" else None,
                             nominal=source == "nominal", max_age_days=self.max_age_days)
        rows = [*trust.rows(), *(row for row in quality_rows(full.out_dir, full.meta)[:2]
                                 if row not in trust.reasons)]
        if options["method"] == "near" and not gains_measured(calibration):
            rows.append("no LED gains")
        if self.stick_formats and not cancel.is_set():
            progress(1.0, "writing the stick's formats")
            self._formats(full, session_dir, calibration if source != "nominal" else None,
                          cancel)
        if self.viewer_long_side is not None and not cancel.is_set():
            progress(1.0, "writing the viewer")
            self._viewer(full, session_dir, calibration if source != "nominal" else None)
        return SolveSummary(full.out_dir, full.thumbnail, rows)

    def _formats(self, full: SolveResult, session_dir: Path, calibration: Path | None,
                 cancel: threading.Event) -> None:
        """results/formats/: the light formats for the stick (a failure is logged: the
        result itself stands; a cancel between frames leaves none of them)."""
        from smartflash.core.errors import SmartFlashError, check_cancel
        from smartflash.pipeline.formats.convert import stick_formats

        try:
            stick_formats(full.out_dir, session_dir, full.meta, full.viewer, calibration,
                          cancel=lambda: check_cancel(cancel, "stick formats"))
        except (SmartFlashError, OSError) as err:
            log.error("no stick formats for %s: %s", session_dir.name, err)

    def _viewer(self, full: SolveResult, session_dir: Path, calibration: Path | None) -> None:
        """results/viewer/ for the stick from the maps the solve reduced (a failure is
        logged: the result itself stands)."""
        from smartflash.pipeline.viewer.page import ViewerError, write_viewer

        try:
            written = write_viewer(full.out_dir, session_dir, calibration,
                                   self.viewer_long_side, full.viewer)
        except (ViewerError, OSError) as err:
            log.error("no viewer for %s: %s", session_dir.name, err)
            return
        log.info("viewer %s: %.1f MB in %.2f s", written.folder, written.bytes / 1e6,
                 written.seconds)
