"""The batch's own error: it cannot start (bad roots, options, calibration, cluster). The
batch drives the pipeline on a cluster: its errors are the pipeline layer's."""

from __future__ import annotations

from smartflash.core.errors import PipelineError


class BatchError(PipelineError, ValueError):
    """One line naming what is wrong; no session was solved."""
