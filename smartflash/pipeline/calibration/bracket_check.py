"""What a response bracket shows, per channel, and whether it can determine the curve.

Before a fitted curve is trusted, each channel's samples are checked: which codes the frames
show and by how many samples (`MIN_SAMPLES`), and how wide, in stops of exposure, each run of
codes that no frame shows is. Inside such a gap only the fit's smoothness prior (second
differences of ln g over the codes, response_fit) carries the curve: it runs straight across
the gap in (code, ln exposure), so its error there is about kappa w^2 / 8 stops for a gap of
w stops, kappa = |z''(e) / z'(e)| the bend of the code z against the log exposure e (per
stop). The measured tone curves of the twin's camera family (sim/tone_profiles.py) have
kappa <= 1.2 /stop over 95 % of codes 20-245 (4.6 at the sharpest node, the RX100 II), so a
gap of `MAX_GAP_STOPS` = 0.25 stop costs ~0.7 % of the curve there (2.5 % at that node): less
than one 8-bit code in the mid-tones. A wider gap is refused, naming the missing codes and
what to change. On an evenly lit card (0.36 stop of vignetting) half stops leave gaps of
~0.1 stop and fit within 1.5 %; whole stops leave ~0.65 stop and are refused (fitted anyway
they are 4-11 % off: the periodic ambiguity of Grossberg & Nayar).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.response_fit import FitResult

MIN_SAMPLES = 4            # a code counts as seen when this many samples read it
MAX_GAP_STOPS = 0.25


def gaps(fit: FitResult, low: int, top: int) -> list[tuple[int, int, float]]:
    """(first code, last code, width in stops) of each run of unseen codes between the
    lowest and the highest seen code of [low, top)."""
    seen = np.flatnonzero(fit.seen[low:top] >= MIN_SAMPLES) + low
    if len(seen) < 2:
        return []
    out = []
    x = fit.x
    for before, after in zip(seen[:-1], seen[1:], strict=True):
        if after - before > 1:
            # exposure from the boundary between `before` and the gap to the one after it
            width = ((x[after] + x[after - 1]) - (x[before] + x[before + 1])) / 2 / math.log(2)
            out.append((int(before + 1), int(after - 1), float(width)))
    return out


def check_coverage(fit: FitResult, low: int, top: int, channel: str) -> None:
    """CalibrationError naming the widest gap of `channel` when it is wider than the prior
    bridges, or when the channel shows almost no codes."""
    seen = int((fit.seen[low:top] >= MIN_SAMPLES).sum())
    if seen < 16:
        raise CalibrationError(f"response bracket: the {channel} channel shows only {seen} "
                               "codes: fill the frame with the white card and widen the "
                               "shutter range")
    found = gaps(fit, low, top)
    if not found:
        return
    first, last, width = max(found, key=lambda g: g[2])
    if width > MAX_GAP_STOPS:
        raise CalibrationError(
            f"response bracket: {channel} codes {first}-{last} never seen (a gap of "
            f"{width:.2f} stop between the frames' code bands; the fit bridges at most "
            f"{MAX_GAP_STOPS:g}): take the bracket in third stops or light the card over a "
            "wider range")


def uncertainty_of(fits: Sequence[FitResult], low: int, top: int,
                   names: Sequence[str] = ("blue", "green", "red", "luma")) -> dict:
    """The curve's own uncertainty per channel: the bootstrap's relative error (%, median
    and largest over the seen codes), the samples' rms misfit (stops) and the widest gap."""
    out = {}
    for name, fit in zip(names, fits, strict=True):
        seen = np.flatnonzero(fit.seen[low:top] >= MIN_SAMPLES) + low
        rel = np.expm1(fit.spread[seen]) * 100.0 if len(seen) else np.zeros(1)
        found = gaps(fit, low, top)
        out[name] = {"median_pct": round(float(np.median(rel)), 3),
                     "max_pct": round(float(np.max(rel)), 3),
                     "residual_stops": round(fit.residual_stops, 4),
                     "codes_seen": [int(seen.min()), int(seen.max())] if len(seen) else [],
                     "widest_gap_stops": round(max((g[2] for g in found), default=0.0), 3)}
    return out
