"""Errors of the photometric engine: one class, a message that names the file and the problem."""

from __future__ import annotations

from smartflash.core.errors import PipelineError


class SolveInputError(PipelineError, ValueError):
    """Bad solve input (images, lights, mask, calibration); str() is one line naming the file."""

    prefix = "Solve failed: "
