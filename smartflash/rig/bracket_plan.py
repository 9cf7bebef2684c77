"""The response bracket's plan: which of the camera's shutter speeds to expose the card at.

From the time that puts the card at BRACKET_TOP of full scale (its highlights clip) down
BRACKET_STOPS stops, at every speed the camera lists about BRACKET_STEP_STOPS apart: third
stops on a third-stop dial, half stops on a half-stop one. Thirds give the fit overlap between
the frames' code bands even on an evenly lit card (pipeline.calibration.bracket_check); each
speed's time is the APEX value behind its label (core/shutter.py). Pure: the gain step
(rig/bracket.py) and the twin's bracket renderer both take it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from smartflash.core.errors import RigError
from smartflash.core.shutter import Shutter, speeds

BRACKET_STOPS = 8.0
BRACKET_STEP_STOPS = 1.0 / 3.0
BRACKET_TOP = 1.4   # the longest frame's card level, x full scale: its highlights clip


class BracketPlanError(RigError):
    """The camera offers no speeds to bracket with."""


def bracket_speeds(choices: Sequence[str], full_scale_s: float, longest_s: float | None = None,
                   stops: float = BRACKET_STOPS, step: float = BRACKET_STEP_STOPS,
                   grid: int | None = None) -> list[Shutter]:
    """The camera's speeds for a bracket, longest first: from `full_scale_s` x BRACKET_TOP
    (capped at `longest_s`, what the LEDs cover) down `stops` stops in steps of about
    `step`, each the listed speed nearest in stops, none twice. `grid`: the camera's dial
    (core/shutter.grid_of of its whole list; default that of `choices`)."""
    timed = sorted(speeds(choices, grid), key=lambda s: s.seconds)
    if not timed:
        raise BracketPlanError("response bracket: the camera lists no shutter speeds")
    top = full_scale_s * BRACKET_TOP
    if longest_s is not None:
        top = min(top, longest_s)
    picked: list[Shutter] = []
    for k in range(int(round(stops / step)) + 1):
        wanted = top / 2 ** (k * step)
        speed = min(timed, key=lambda s: abs(math.log2(s.seconds / wanted)))
        if not picked or picked[-1] != speed:
            picked.append(speed)
    return picked
