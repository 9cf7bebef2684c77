"""The one error type of calibration: its message names the file, pose or LED at fault."""

from __future__ import annotations

from smartflash.core.errors import PipelineError


class CalibrationError(PipelineError, ValueError):
    """Calibration input is missing, degenerate or inconsistent (the message says what to fix)."""

    prefix = "Calibration failed: "
    fix = "Hold MODE; try again"

class LedNotSeenError(CalibrationError):
    """An LED's spot is usable in fewer than the poses needed: `led` and `retake`, the poses
    (0-based, in the order given) to capture again so that it is seen often enough."""

    def __init__(self, message: str, led: int, retake: list[int], seen: int) -> None:
        poses = " and ".join(str(k + 1) for k in retake)
        super().__init__(message, oled=f"LED {led} seen in {seen} pose(s): retake pose {poses}",
                         fix="Hold MODE: retake")
        self.led = led
        self.retake = retake
