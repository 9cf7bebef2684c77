"""The batch's own error: it cannot start (bad roots, options, calibration, cluster)."""

from __future__ import annotations

from smartflash.core.errors import SmartFlashError


class BatchError(SmartFlashError, ValueError):
    """One line naming what is wrong; no session was solved."""
