"""Coordinate-frame conventions of DESIGN.md, converted in one place.

Positions (LEDs, surface points) live in OpenCV's camera frame: x right, y down, z forward, mm.
Directions (normals, light directions) live in the photometric frame: x right, y up, z toward
the camera. A direction (x, y, z) in OpenCV's frame is (x, -y, -z) in the photometric frame.
"""

from __future__ import annotations

import numpy as np

_FLIP = np.array([1.0, -1.0, -1.0])


def cv_to_photometric(vectors: np.ndarray) -> np.ndarray:
    """Convert direction vectors (..., 3) from OpenCV's camera frame to the photometric frame."""
    return np.asarray(vectors) * _FLIP


def photometric_to_cv(vectors: np.ndarray) -> np.ndarray:
    """Convert direction vectors (..., 3) from the photometric frame to OpenCV's camera frame."""
    return np.asarray(vectors) * _FLIP
