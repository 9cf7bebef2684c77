"""The OLED as the appliance sees it: show a page, never raise.

An I2C write error or an unplugged display is logged once and the appliance carries on without
a screen; the display is retried every `retry_s` (re-opened through `reopen` when given) so a
re-seated connector brings the screen back. Identical frames are not sent again (an I2C frame
costs tens of milliseconds on the Pi).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

from PIL import Image

log = logging.getLogger(__name__)


class Display:
    """Wraps a luma device (or anything with `display(image)`), or None for no screen."""

    def __init__(self, device: Any | None, *, reopen: Callable[[], Any] | None = None,
                 retry_s: float = 10.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._device = device
        self._reopen = reopen
        self._retry_s = retry_s
        self._clock = clock
        self._failed_at: float | None = None if device is not None else clock()
        self._last: bytes | None = None
        self.frames_shown = 0
        self.error: str | None = None if device is not None else "no display"

    @property
    def ok(self) -> bool:
        return self.error is None

    def show(self, image: Image.Image) -> bool:
        """Send `image` unless it equals the last frame; False if the display failed."""
        data = image.tobytes()
        if self._device is None and not self._try_reopen():
            return False
        if data == self._last:
            return True
        try:
            self._device.display(image)
        except Exception as err:  # luma and smbus raise OSError and their own errors
            self._fail(err)
            return False
        if self.error is not None:
            log.info("OLED back")
            self.error = None
        self._last = data
        self.frames_shown += 1
        return True

    def _fail(self, err: Exception) -> None:
        if self.error is None:
            log.error("OLED failed (%s); carrying on without a screen", err)
        self.error = str(err) or type(err).__name__
        self._failed_at = self._clock()
        self._last = None
        if self._reopen is not None:
            self._device = None

    def _try_reopen(self) -> bool:
        if self._reopen is None or self._failed_at is None:
            return False
        if self._clock() - self._failed_at < self._retry_s:
            return False
        try:
            self._device = self._reopen()
        except Exception as err:
            self._failed_at = self._clock()
            log.debug("OLED still unavailable: %s", err)
            return False
        self._failed_at = None
        return True
