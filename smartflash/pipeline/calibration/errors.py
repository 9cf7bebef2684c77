"""The one error type of calibration: its message names the file, pose or LED at fault."""

from __future__ import annotations


class CalibrationError(ValueError):
    """Calibration input is missing, degenerate or inconsistent (the message says what to fix)."""
