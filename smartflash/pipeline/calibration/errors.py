"""The one error type of calibration: its message names the file, pose or LED at fault."""

from __future__ import annotations

from smartflash.core.errors import PipelineError


class CalibrationError(PipelineError, ValueError):
    """Calibration input is missing, degenerate or inconsistent (the message says what to fix)."""

    prefix = "Calibration failed: "
    fix = "Hold MODE; try again"
