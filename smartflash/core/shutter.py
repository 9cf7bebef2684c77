"""One shutter speed: the camera's label, the time it really gives, and its APEX value.

A camera labels its speeds with rounded nominal values: "1/125" is 2^-7 s, "1/30" 2^-5 s,
"1/6" on a third-stop dial 2^(-8/3) s. APEX (ASA PH2.5-1960, the Additive System of
Photographic Exposure; ISO 2720:1974 annex; Exif 2.3 tag ShutterSpeedValue) defines the time
value Tv = -log2(t): the speeds a camera offers are t = 2^(-k/3) (third stops) or 2^(-k/2)
(half stops) and the label is a rounded nominal number (1/15, 1/125, 1/1000; on half-stop dials
1/45, 1/350, and Canon's 0.3 for 2^-1.5 s, 0.24 stop off). So the true time of a label is
2^(-Tv) with Tv the label's APEX value rounded to the camera's grid. The grid is a property of
the camera's whole list (`grid_of`): third stops when every label lies within
`GRID_TOLERANCE_STOPS` of the third-stop grid (ISO 2720's third-stop labels do, 1/15 for 2^-4
s farthest at 0.093 stop), else half stops; a few labels alone can be ambiguous ("1/6", "1/10",
"1/20" are thirds on one camera and halves on another), so the list's grid travels with a
bracket (bracket.json `shutter_grid`). A label without a known grid is rounded to the nearer
grid when within the tolerance, else kept at its face value, as is a bare time in seconds.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from smartflash.core.exposure import parse_seconds

GRID_TOLERANCE_STOPS = 0.1    # ISO 2720's nominal labels lie within 0.093 stop of 2^(-k/n)
THIRDS, HALVES = 3, 2          # steps per stop of the camera's speed dial


@dataclass(frozen=True)
class Shutter:
    """A shutter speed: `label` as the camera lists it ("" for a bare time), `seconds` the
    time it gives (the APEX value's power of two behind a rounded label)."""

    label: str
    seconds: float

    @property
    def apex(self) -> float:
        """The APEX time value Tv = -log2(t) (Exif ShutterSpeedValue)."""
        return -math.log2(self.seconds)

    @property
    def nominal_s(self) -> float | None:
        """The label's face value in seconds (None for a bare time or "bulb")."""
        return parse_seconds(self.label) if self.label else None

    @classmethod
    def exact(cls, seconds: float) -> Shutter:
        """A bare time, taken as exact."""
        if not (seconds > 0 and math.isfinite(seconds)):
            raise ValueError(f"a shutter time must be positive, got {seconds!r}")
        return cls("", float(seconds))

    @classmethod
    def from_label(cls, label: str, grid: int | None = None) -> Shutter | None:
        """The speed a camera labelled `label` gives on a dial of `grid` steps per stop (None:
        the nearer of thirds and halves); None when the label is not a time ("bulb")."""
        nominal = parse_seconds(label)
        if nominal is None:
            return None
        return cls(label, true_seconds(nominal, grid))


def _off_grid(tv: float, steps: int) -> float:
    """Distance in stops from `tv` to the nearest multiple of 1/steps."""
    return abs(tv - round(tv * steps) / steps)


def true_seconds(nominal_s: float, grid: int | None = None) -> float:
    """The time behind a nominal label of `nominal_s` seconds on a dial of `grid` steps per
    stop: 2^-(Tv rounded to the grid). Without a grid: the nearer of thirds and halves when
    within GRID_TOLERANCE_STOPS, else `nominal_s` itself."""
    tv = -math.log2(nominal_s)
    if grid:
        return 2.0 ** (-round(tv * grid) / grid)
    steps = min((THIRDS, HALVES), key=lambda n: _off_grid(tv, n))
    if _off_grid(tv, steps) > GRID_TOLERANCE_STOPS:
        return nominal_s
    return 2.0 ** (-round(tv * steps) / steps)


def grid_of(labels: Iterable[str]) -> int | None:
    """The dial of a camera's list: THIRDS when every timed label lies within
    GRID_TOLERANCE_STOPS of the third-stop grid, else HALVES when the labels round to
    distinct half-stop values, else None (each label by itself)."""
    tvs = sorted({-math.log2(t) for label in labels if (t := parse_seconds(label)) is not None})
    if not tvs:
        return None
    if all(_off_grid(tv, THIRDS) <= GRID_TOLERANCE_STOPS for tv in tvs):
        return THIRDS
    halves = [round(tv * HALVES) for tv in tvs]
    return HALVES if len(set(halves)) == len(halves) else None


def speeds(labels: Iterable[str], grid: int | None = None) -> list[Shutter]:
    """The timed speeds of a camera's list, read on `grid` (default: the list's own), in
    list order."""
    labels = list(labels)
    grid = grid or grid_of(labels)
    return [s for label in labels if (s := Shutter.from_label(label, grid)) is not None]
