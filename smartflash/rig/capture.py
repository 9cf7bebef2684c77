"""One capture cycle: ambient frames, then for each chosen LED in ring order on -> settle ->
capture -> off -> download, `frames_per_led` times, all written into a new session folder.

Every file an exposure makes (RAW+JPEG: both) is stored and checksummed with its role; the
manifest's `capture` records the mode, the LEDs and the frames per LED (session format 2,
docs/session-format.md). The ambient frame is taken as often as each LED's, so averaging at
load time lowers its noise as much as the lit frames'.

The LED is switched off as soon as the exposure is over and before the (slow) download, so the
LED on-time per frame is settle + exposure only. Each exposure's files are stored (written
under a temporary name, fsynced, linked; sha256; the manifest once per exposure) on a worker
thread while the camera takes the next exposure, and deleted from the camera once stored. On
any failure every LED is forced low, the partial session is kept and marked incomplete, and a
`CaptureError` names the session folder.

With `CycleSettings.min_led_to_room` set, the first LED frame is compared with the ambient
one (rig.light_check): the LED-to-room ratio and the LED frame's level go into the manifest's
`light` record, and a room too bright or frames nearly black are reported to `on_light`.
"""

from __future__ import annotations

import logging
import signal
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Any

from smartflash.core.errors import RigError, SmartFlashError
from smartflash.core.session import Session, frames_of
from smartflash.rig.camera_api import Camera, CameraError, CapturedFile
from smartflash.rig.leds import LedRing
from smartflash.rig.light_check import MEASURABLE, LightMeasure, measure_files

log = logging.getLogger(__name__)

AMBIENT = "ambient"
Progress = Callable[[int, int, str], None]
OnLight = Callable[[LightMeasure], None]


class CaptureError(RigError, RuntimeError):
    """A capture cycle failed; the partial session is kept, marked incomplete."""

    def __init__(self, message: str, session: Session) -> None:
        super().__init__(message)
        self.session = session


@dataclass(frozen=True)
class CycleSettings:
    """`leds`: the ring indices to fire (None: all); `mode`: the capture mode's name, only
    recorded; `min_led_to_room`: measure the light after the first LED frame and warn below
    this LED-to-room ratio (None: no measurement)."""

    settle_s: float = 0.05
    delete_after_download: bool = True
    leds: tuple[int, ...] | None = None
    frames_per_led: int = 1
    mode: str = "full"
    min_led_to_room: float | None = None


def extension_of(captured: CapturedFile) -> str:
    """A captured file's extension, lower case (`.jpg` when it has none)."""
    return PurePosixPath(captured.name).suffix.lower() or ".jpg"


MODES = ("fast", "full", "fine")


def mode_leds(mode: str, count: int) -> tuple[int, ...]:
    """The LEDs a capture mode fires: "fast" 4 at 90 degrees around the ring (the
    prototype's shorter cycle; all of a ring of fewer), else all."""
    if mode not in MODES:
        raise ValueError(f"capture mode must be one of {', '.join(MODES)}, got {mode!r}")
    if mode != "fast" or count <= 4:
        return tuple(range(count))
    return tuple(sorted({round(k * count / 4) % count for k in range(4)}))


def frame_stem(led: int | None, frame: int, frames_per_led: int) -> str:
    """`3`, `ambient` (one frame per LED) or `3-0`, `ambient-2` (several)."""
    base = AMBIENT if led is None else str(led)
    return base if frames_per_led == 1 else f"{base}-{frame}"


@dataclass
class _Exposure:
    """One exposure downloaded: its files (as the camera named them, with their bytes and
    download times) and the frame's timings, waiting to be stored."""

    led: int | None
    frame: int
    files: list[tuple[CapturedFile, bytes, float]]
    timings: dict[str, float]


def _take_frame(ring: LedRing, camera: Camera, led: int | None,
                settings: CycleSettings, frame: int = 0) -> _Exposure:
    """Expose one frame (LED `led` on, or all off for None), then download each of its
    files."""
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
    if not captured:
        raise CameraError("the camera reported no file for the exposure")
    _check_one_exposure(captured)
    files = []
    for item in captured:
        download_at = time.perf_counter()
        files.append((item, camera.download(item), time.perf_counter() - download_at))
    return _Exposure(led, frame, files, {"led_on_s": round(led_on_s, 6),
                                         "capture_s": round(capture_s, 6), "started": start})


def _check_one_exposure(captured: tuple[CapturedFile, ...]) -> None:
    """The files of one exposure are one frame: at most one per extension (RAW+JPEG to the
    camera's memory arrives as capt0000.cr2 + capt0001.jpg, stored as 3.cr2 + 3.jpg); two of
    one kind are two exposures, which would overwrite each other."""
    seen: dict[str, str] = {}
    for item in captured:
        ext = extension_of(item)
        if ext in seen:
            raise CameraError(f"the camera reported two {ext} files for one exposure "
                              f"({seen[ext]}, {item.name}): a late file of another exposure; "
                              "capture again")
        seen[ext] = item.name


def _store(session: Session, exposure: _Exposure, settings: CycleSettings
           ) -> list[dict[str, Any]]:
    """Write an exposure's files and their records, then the manifest once (a crash between
    files leaves a stored file unlisted, never a listed one missing)."""
    stem = frame_stem(exposure.led, exposure.frame, settings.frames_per_led)
    timings = {k: v for k, v in exposure.timings.items() if k != "started"}
    records = [session.add_image(stem + extension_of(item), data, exposure.led,
                                 {**timings, "download_s": round(download_s, 6)},
                                 frame=exposure.frame, save=False)
               for item, data, download_s in exposure.files]
    records[-1]["timings"]["total_s"] = exposure.timings["total_s"]
    session.save(sync_folder=False)
    return records


class _Storer:
    """Stores each exposure on a worker thread while the camera takes the next one, so the
    writing (fsync, sha256, the manifest) overlaps the camera's own time instead of adding to
    every frame. One exposure is stored at a time and the next waits for it, so at most two
    exposures' files are in memory; a file is deleted from the camera only once it is stored
    (a crash never loses the only copy), from the capturing thread (one thread talks to the
    camera)."""

    def __init__(self, session: Session, camera: Camera, settings: CycleSettings) -> None:
        self.session, self.camera, self.settings = session, camera, settings
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="capture-store")
        self._pending: tuple[Future, _Exposure] | None = None

    def submit(self, exposure: _Exposure) -> None:
        """Store `exposure` once the one before is stored (which this waits for)."""
        self.wait()
        # the frame's time up to here: exposure, download and any wait for the store before
        exposure.timings["total_s"] = round(time.perf_counter() - exposure.timings["started"],
                                            6)
        self._pending = (self._pool.submit(_store, self.session, exposure, self.settings),
                         exposure)

    def wait(self) -> list[dict[str, Any]] | None:
        """Wait for the exposure being stored (its error raised here), then delete its files
        from the camera; its records."""
        if self._pending is None:
            return None
        future, exposure = self._pending
        self._pending = None
        records = future.result()
        if self.settings.delete_after_download:
            for item, _, _ in exposure.files:
                self.camera.delete(item)
        log.debug("%s: %s", records[-1]["file"], records[-1]["timings"])
        return records

    def close(self) -> None:
        """Store what is pending (a failed cycle keeps every frame it downloaded)."""
        try:
            self.wait()
        except Exception as err:     # the cycle's own error is the one reported
            log.error("storing the last frame failed: %s", err)
        finally:
            self._pool.shutdown(wait=True)


def cycle_frames(count: int, settings: CycleSettings) -> list[tuple[int | None, int]]:
    """(LED or None for ambient, repetition) of every exposure of a cycle, in order: the
    ambient frames first, then each LED's frames one after another."""
    leds = range(count) if settings.leds is None else settings.leds
    bad = [k for k in leds if not 0 <= k < count]
    if bad or settings.frames_per_led < 1:
        raise ValueError(f"capture needs LEDs in 0..{count - 1} and frames_per_led >= 1, "
                         f"got LEDs {list(leds)} and {settings.frames_per_led}")
    reps = range(settings.frames_per_led)
    return [(None, r) for r in reps] + [(k, r) for k in leds for r in reps]


def frame_times(manifest: dict[str, Any]) -> dict[str, float]:
    """Mean seconds per exposure of a cycle: all of it, and the camera's capture + download
    part (the rest is ours: LED switching, writing, hashing), from the manifest's timings."""
    frames: dict[tuple[Any, Any], dict[str, float]] = {}
    for record in manifest.get("images", []):
        t = record.get("timings") or {}
        frame = frames.setdefault((record.get("led"), record.get("frame", 0)),
                                  {"total": 0.0, "camera": 0.0})
        frame["total"] = max(frame["total"], float(t.get("total_s", 0.0)))
        frame["camera"] += float(t.get("download_s", 0.0))
        frame.setdefault("capture", float(t.get("capture_s", 0.0)))
    if not frames:
        return {"frames": 0, "per_frame_s": 0.0, "camera_s": 0.0}
    total = sum(f["total"] for f in frames.values()) / len(frames)
    camera_s = sum(f["camera"] + f["capture"] for f in frames.values()) / len(frames)
    return {"frames": len(frames), "per_frame_s": round(total, 4),
            "camera_s": round(camera_s, 4)}


def stop_reason(err: BaseException) -> str:
    """Why a cycle stopped, in words: the signal's name for Ctrl-C and `systemctl stop`
    (KeyboardInterrupt and SystemExit(128 + signal) from rig/safety.py carry no message)."""
    if isinstance(err, KeyboardInterrupt):
        return "interrupted (SIGINT)"
    if isinstance(err, SystemExit):
        code = err.code if isinstance(err.code, int) else None
        if code is not None and code > 128:
            try:
                return f"stopped by {signal.Signals(code - 128).name}"
            except ValueError:
                pass
        return f"stopped (exit {err.code})"
    return str(err) or type(err).__name__


def measure_light(session: Session, minimum: float) -> LightMeasure | None:
    """Compare the session's first LED frame with its first ambient frame (their RAW where
    kept, linear whatever the camera's tone curve, else their JPEG or 16-bit image) and
    record the result as the manifest's `light` (saved with the manifest's next write). None
    when there is nothing to measure."""
    frames = frames_of(session.manifest)
    ambient = next((f for f in frames if f.led is None), None)
    lit = next((f for f in frames if f.led is not None), None)
    files = [None if f is None else f.file(("raw", "jpeg", "image")) for f in (ambient, lit)]
    if None in files or not all(PurePosixPath(n).suffix.lower() in MEASURABLE for n in files):
        log.info("light check skipped: no RAW, JPEG or PNG frame to measure")
        return None
    try:
        light = measure_files(*(session.path / n for n in files))
    except SmartFlashError as err:     # a check, not the capture: the frames are kept
        log.warning("light check skipped: %s", err)
        return None
    warnings = light.warnings(minimum)
    session.manifest["light"] = {"led_level": round(light.led_level, 4),
                                 "led_to_room": round(min(light.led_to_room, 1e6), 3),
                                 "warnings": warnings}
    for warning in warnings:
        log.warning("light: %s", warning)
    return light


def run_capture_cycle(ring: LedRing, camera: Camera, session: Session,
                      settings: CycleSettings = CycleSettings(),
                      progress: Progress | None = None,
                      on_light: OnLight | None = None) -> Session:
    """Capture the ambient frames and `frames_per_led` frames per chosen LED into `session`;
    mark it complete. `on_light` hears the light measurement when it warns."""
    frames = cycle_frames(len(ring), settings)
    session.manifest["capture"] = {
        "mode": settings.mode, "leds": sorted({k for k, _ in frames if k is not None}),
        "frames_per_led": settings.frames_per_led, "ambient_frames": settings.frames_per_led}
    done = 0
    measured = settings.min_led_to_room is None
    storer = _Storer(session, camera, settings)
    try:
        for done, (led, frame) in enumerate(frames):
            label = "ambient" if led is None else f"LED {led}"
            if settings.frames_per_led > 1:
                label += f" ({frame + 1}/{settings.frames_per_led})"
            if progress:
                progress(done, len(frames), label)
            storer.submit(_take_frame(ring, camera, led, settings, frame))
            if led is not None and not measured:
                measured = True
                storer.wait()             # the light check reads the stored files
                light = measure_light(session, settings.min_led_to_room)
                if light is not None and on_light and light.warnings(settings.min_led_to_room):
                    on_light(light)
        storer.wait()
    except BaseException as err:
        ring.all_off()
        storer.close()
        message = f"capture stopped at frame {done} of {len(frames)}: {stop_reason(err)}"
        session.mark_incomplete(message)
        log.error("%s (partial session kept in %s)", message, session.path)
        if isinstance(err, Exception):
            raise CaptureError(f"{message} (partial session kept in {session.path})",
                               session) from err
        raise
    storer.close()
    ring.all_off()
    session.manifest["capture"]["timing"] = frame_times(session.manifest)
    session.mark_complete()
    if progress:
        progress(len(frames), len(frames), "done")
    return session
