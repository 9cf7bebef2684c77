"""Errors of the photometric engine: one class, a message that names the file and the problem."""

from __future__ import annotations


class SolveInputError(ValueError):
    """Bad solve input (images, lights, mask, calibration); str() is one line naming the file."""


class SolveCancelled(RuntimeError):
    """The caller's cancel event was set; the solve stopped between tiles and wrote nothing."""
