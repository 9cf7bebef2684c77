"""A calibrated LED's beam correction over emission directions (the beam calibration's flat
field, docs/beams.md): where the cos^mu model's misfit on the white card had structure, the
calibration file keeps, per LED, the smooth log misfit on a grid of emission directions, and
the solver multiplies the model's weight by its exponential.

Grid coordinates of a direction d leaving the LED: (d . e1 / d . axis, d . e2 / d . axis),
the tangents of the angle off the axis along the two unit vectors e1, e2 across it that the
file gives; cell (i, j) holds the value at tan_min + (j, i) / (cells - 1) * (tan_max -
tan_min). Between cells the value is bilinear; outside the grid (directions the card did not
cover) it is 0, the model alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from smartflash.pipeline.photometry.errors import SolveInputError


@dataclass(frozen=True)
class FlatField:
    """One LED's log-gain grid (cells x cells) over emission directions."""

    e1: np.ndarray
    e2: np.ndarray
    tan_min: np.ndarray
    tan_max: np.ndarray
    log_gain: np.ndarray

    @classmethod
    def from_json(cls, data: Any, where: str) -> FlatField:
        """Parse a calibration file's `flat_field` record, naming `where` when it is bad."""
        try:
            out = cls(*(np.asarray(data[key], float) for key in
                        ("e1", "e2", "tan_min", "tan_max", "log_gain")))
        except (KeyError, TypeError, ValueError) as err:
            raise SolveInputError(f"{where}: flat_field is malformed ({err})") from None
        cells = out.log_gain.shape
        if (out.e1.shape != (3,) or out.e2.shape != (3,) or out.tan_min.shape != (2,)
                or out.tan_max.shape != (2,) or len(cells) != 2 or cells[0] != cells[1]
                or cells[0] < 2 or np.any(out.tan_max <= out.tan_min)
                or not np.all(np.isfinite(out.log_gain))):
            raise SolveInputError(f"{where}: flat_field needs e1, e2 (3 numbers), tan_min < "
                                  "tan_max (2 numbers) and a square log_gain grid of finite "
                                  "numbers")
        return out

    def factor(self, leaving: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """Multipliers (M,) of the model for directions `leaving` (3, M) the LED (any
        length), `axis` its unit axis, both in OpenCV's camera frame as e1 and e2 are."""
        along = axis @ leaving
        cells = self.log_gain.shape[0]
        span = self.tan_max - self.tan_min
        with np.errstate(divide="ignore", invalid="ignore"):
            fx = ((self.e1 @ leaving) / along - self.tan_min[0]) / span[0] * (cells - 1)
            fy = ((self.e2 @ leaving) / along - self.tan_min[1]) / span[1] * (cells - 1)
        inside = (along > 0) & (fx >= 0) & (fx <= cells - 1) & (fy >= 0) & (fy <= cells - 1)
        out = np.ones(leaving.shape[1], np.float32)
        x, y = fx[inside], fy[inside]
        x0 = np.minimum(np.floor(x).astype(int), cells - 2)
        y0 = np.minimum(np.floor(y).astype(int), cells - 2)
        wx, wy = x - x0, y - y0
        g = self.log_gain
        value = ((1 - wy) * ((1 - wx) * g[y0, x0] + wx * g[y0, x0 + 1])
                 + wy * ((1 - wx) * g[y0 + 1, x0] + wx * g[y0 + 1, x0 + 1]))
        out[inside] = np.exp(value)
        return out
