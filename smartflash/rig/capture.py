"""One capture cycle: an ambient frame, then for each LED in ring order on -> settle ->
capture -> off -> download, all written into a new session folder.

The LED is switched off as soon as the exposure is over and before the (slow) download, so the
LED on-time per frame is settle + exposure only. On any failure every LED is forced low, the
partial session is kept and marked incomplete, and a `CaptureError` names the session folder.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Any

from smartflash.core.errors import RigError
from smartflash.core.session import Session
from smartflash.rig.camera_api import Camera, CapturedFile
from smartflash.rig.leds import LedRing

log = logging.getLogger(__name__)

AMBIENT = "ambient"
Progress = Callable[[int, int, str], None]


class CaptureError(RigError, RuntimeError):
    """A capture cycle failed; the partial session is kept, marked incomplete."""

    def __init__(self, message: str, session: Session) -> None:
        super().__init__(message)
        self.session = session


@dataclass(frozen=True)
class CycleSettings:
    settle_s: float = 0.05
    delete_after_download: bool = True


def _extension(captured: CapturedFile) -> str:
    return PurePosixPath(captured.name).suffix.lower() or ".jpg"


def _take_frame(ring: LedRing, camera: Camera, session: Session, led: int | None,
                settings: CycleSettings) -> dict[str, Any]:
    """Expose one frame (LED `led` on, or all off for None), then download and store it."""
    start = time.perf_counter()
    if led is None:
        ring.all_off()
        captured = camera.capture()
        led_on_s = 0.0
        capture_s = time.perf_counter() - start
    else:
        with ring.exposure(led):
            on_at = time.perf_counter()
            time.sleep(settings.settle_s)
            exposure_at = time.perf_counter()
            captured = camera.capture()
            capture_s = time.perf_counter() - exposure_at
        led_on_s = time.perf_counter() - on_at
    download_at = time.perf_counter()
    data = camera.download(captured)
    download_s = time.perf_counter() - download_at
    name = (AMBIENT if led is None else str(led)) + _extension(captured)
    timings = {"led_on_s": round(led_on_s, 6), "capture_s": round(capture_s, 6),
               "download_s": round(download_s, 6)}
    record = session.add_image(name, data, led, timings)
    if settings.delete_after_download:
        camera.delete(captured)
    timings["total_s"] = round(time.perf_counter() - start, 6)
    record["timings"] = timings
    return record


def run_capture_cycle(ring: LedRing, camera: Camera, session: Session,
                      settings: CycleSettings = CycleSettings(),
                      progress: Progress | None = None) -> Session:
    """Capture the ambient frame and one frame per LED into `session`; mark it complete."""
    frames: list[int | None] = [None, *range(len(ring))]
    try:
        for done, led in enumerate(frames):
            label = "ambient" if led is None else f"LED {led}"
            if progress:
                progress(done, len(frames), label)
            record = _take_frame(ring, camera, session, led, settings)
            log.debug("%s: %s", label, record["timings"])
    except BaseException as err:
        ring.all_off()
        message = f"capture stopped at frame {len(session.manifest['images'])} " \
                  f"of {len(frames)}: {err or type(err).__name__}"
        session.mark_incomplete(message)
        log.error("%s (partial session kept in %s)", message, session.path)
        if isinstance(err, Exception):
            raise CaptureError(f"{message} (partial session kept in {session.path})",
                               session) from err
        raise
    ring.all_off()
    session.mark_complete()
    if progress:
        progress(len(frames), len(frames), "done")
    return session
