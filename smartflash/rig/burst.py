"""Burst capture: the camera shoots in continuous drive, the LEDs follow its X-sync pulses.

Instead of one USB trigger, wait and download per frame (about 3 s a frame on the EOS 1200D),
the camera is released once in continuous drive (about 3 frames/s on the 1200D) and every
frame's X-sync edge, read on a GPIO (`smartflash.rig.sync`), advances the ring to the next
LED, as RTI dome controllers do. Frame 0 is the ambient frame (all LEDs off), then the LEDs of
the plan (`capture.cycle_frames`). The files are downloaded after the burst.

Timing, for frame k whose sync edge is seen at e_k (the callback may run late by up to
`jitter_s`, never early): frame k's exposure is over by e_k + exposure_s, so at
e_k + exposure_s + margin_s the ring switches frame k's LED off and frame k+1's on. That LED is
then lit for the whole of frame k+1 however late the callback ran, as long as the switch comes
before frame k+1 opens; each switch is checked against the earliest moment frame k+1 can have
opened (its own edge less `jitter_s`), so a callback too late to keep up fails the burst instead
of lighting the wrong frame. The pulse's end is never used: cameras hold X closed for
different times. LED safety (DESIGN.md): every LED goes on through `LedRing.exposure`, one at a
time, the watchdog's `max_on_s` must cover a frame interval, and all LEDs go low on a missing
pulse, a timeout or any fault.

The 1200D's buffer holds about 6 RAW frames (fewer RAW+JPEG), after which the burst slows to
the card's write speed and each LED would stay on for a card write: bursts are for JPEG (and a
RAW+JPEG burst is refused when longer than `raw_buffer_frames`).

Before a burst is accepted, the number of camera frames must equal the number of sync pulses
and the plan (extra dark frames after the plan, from a release that came late, are kept as
ambient frames); `pipeline.photometry.sync_check` then checks each frame's light against its
LED on the downloaded images.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, Protocol

import numpy as np

from smartflash.core.errors import RigError
from smartflash.core.imagefiles import JPEG_SUFFIXES, file_role
from smartflash.core.session import Session
from smartflash.pipeline.photometry.load import decode_image
from smartflash.pipeline.photometry.sync_check import check_frames
from smartflash.rig.camera_api import CapturedFile
from smartflash.rig.capture import AMBIENT, CycleSettings, cycle_frames, frame_stem
from smartflash.rig.leds import LedRing

log = logging.getLogger(__name__)

Progress = Callable[[int, int, str], None]
CHECK_SCALE = 8          # frames are checked at 1/8 size: the light's direction is coarse


class BurstError(RigError, RuntimeError):
    """A burst lost its sync with the LEDs (a missing, doubled or late pulse, a camera that
    stopped, frames that do not match their LEDs); the session is kept, marked incomplete."""

    oled = "Burst out of sync: capture again."
    fix = "Check X-sync cable; SHUTTER"


class SyncClock(Protocol):
    """Time and sync edges: `XSync` on the Pi, the twin's virtual-time camera in tests."""

    def now(self) -> float: ...

    def sleep_until(self, when: float) -> None: ...

    def next_edge(self, deadline: float) -> float | None: ...


class BurstCamera(Protocol):
    """A camera that can shoot continuously while released and list the files afterwards."""

    def start_burst(self) -> None:
        """Continuous drive, then hold the release: frames follow at the camera's rate."""
        ...

    def stop_burst(self) -> None:
        """Let go of the release (and restore the drive mode)."""
        ...

    def burst_files(self, expected: int, timeout_s: float) -> list[CapturedFile]:
        """Every file the burst made, in capture order (RAW+JPEG: two per frame)."""
        ...

    def download(self, captured: CapturedFile) -> bytes: ...

    def delete(self, captured: CapturedFile) -> None: ...


@dataclass(frozen=True)
class BurstTiming:
    """The camera's rhythm and our allowances, in seconds.

    `frame_rate`: continuous-drive frames per second; `exposure_s`: the shutter time;
    `margin_s`: after the exposure's end before switching; `jitter_s`: how late a sync
    callback may run; `first_frame_s`: the longest shutter lag before frame 0.
    """

    frame_rate: float
    exposure_s: float
    margin_s: float = 0.03
    jitter_s: float = 0.05
    first_frame_s: float = 2.0

    @property
    def interval_s(self) -> float:
        return 1.0 / self.frame_rate

    @property
    def tail_s(self) -> float:
        """How long after the release a pulse is still one more frame of this burst."""
        return self.interval_s + 2 * self.jitter_s

    @property
    def pulse_timeout_s(self) -> float:
        """A pulse later than this after the previous one is missing (a dropped pulse makes
        the gap two intervals)."""
        return 1.5 * self.interval_s + self.jitter_s

    @property
    def min_gap_s(self) -> float:
        """Two pulses closer than this are one frame's double pulse, not two frames."""
        return 0.5 * self.interval_s

    @property
    def led_on_s(self) -> float:
        """The longest an LED stays on in a burst that keeps its rhythm: one interval plus the
        lateness allowed at both ends."""
        return self.interval_s + 2 * self.jitter_s

    @property
    def led_on_max_s(self) -> float:
        """The longest an LED can stay on at all: until a missing pulse is given up on."""
        return self.pulse_timeout_s

    def problems(self, max_on_s: float) -> list[str]:
        """Why these timings cannot work with the LED watchdog's `max_on_s`."""
        found = []
        if self.exposure_s + self.margin_s + 2 * self.jitter_s >= self.interval_s:
            found.append(f"exposure {self.exposure_s:g} s + margin {self.margin_s:g} s + "
                         f"callback jitter 2 x {self.jitter_s:g} s leaves no time to switch "
                         f"LEDs between frames at {self.frame_rate:g} frames/s: shorten the "
                         "exposure or use capture.trigger = \"single\"")
        if self.led_on_max_s >= max_on_s:
            found.append(f"an LED may stay on up to {self.led_on_max_s:.2f} s in a burst (one "
                         "frame interval, or until a missing pulse is given up on), past the "
                         f"LED watchdog's {max_on_s:g} s: raise leds.max_on_s (within the "
                         "LED's pulse rating) or the frame rate")
        return found


@dataclass
class BurstRecord:
    """What happened: sync edges, each LED's on and off times, extra frames, problems."""

    edges: list[float] = field(default_factory=list)
    lit: dict[int, tuple[int, float, float]] = field(default_factory=dict)  # frame: led, on, off
    extra_edges: list[float] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    frames: int = 0
    camera_s: float = 0.0
    download_s: float = 0.0

    def on_times(self) -> list[float]:
        """Each lit frame's LED on-time, in frame order."""
        return [off - on for _, (_, on, off) in sorted(self.lit.items())]


def _frame_stems(files: Sequence[CapturedFile]) -> list[list[CapturedFile]]:
    """The burst's files grouped into frames, in the order the camera announced them. On the
    card a camera names a RAW+JPEG pair alike (IMG_0042.CR2 + IMG_0042.JPG); in its memory it
    numbers every file (capt0000.cr2 + capt0001.jpg, one shot): a file joins the frame before
    when it has that frame's stem, or a role (RAW, JPEG) that frame lacks."""
    frames: list[list[CapturedFile]] = []
    for item in files:
        stem, role = PurePosixPath(item.name).stem, file_role(item.name)
        last = frames[-1] if frames else None
        if last is not None and (PurePosixPath(last[0].name).stem == stem or (
                role is not None and role not in {file_role(f.name) for f in last})):
            last.append(item)
        else:
            frames.append([item])
    return frames


def _sequence(ring: LedRing, clock: SyncClock, plan: Sequence[int | None],
              timing: BurstTiming, record: BurstRecord, progress: Progress | None) -> None:
    """Follow the sync pulses through the plan, switching LEDs; raise BurstError on a pulse
    that is missing, doubled or comes before its LED could be switched on."""
    start = clock.now()
    with ExitStack() as lit:
        on_at: float | None = None

        def switch(frame: int) -> None:
            """Frame `frame - 1`'s LED off, frame `frame`'s (if any) on."""
            nonlocal on_at
            lit.close()
            if on_at is not None:
                led_before = record.lit[frame - 1][0]
                record.lit[frame - 1] = (led_before, on_at, clock.now())
                log.debug("frame %d: LED %d on %.3f s", frame - 1, led_before,
                          clock.now() - on_at)
                on_at = None
            led = plan[frame] if frame < len(plan) else None
            if led is not None:
                lit.enter_context(ring.exposure(led))
                on_at = clock.now()
                record.lit[frame] = (led, on_at, on_at)

        switch(0)
        for k, led in enumerate(plan):
            previous = record.edges[-1] if record.edges else None
            deadline = (start + timing.first_frame_s if previous is None
                        else previous + timing.pulse_timeout_s)
            edge = clock.next_edge(deadline)
            if edge is None and previous is None:
                raise BurstError(f"no X-sync pulse within {timing.first_frame_s:g} s of the "
                                 "release: check the hot-shoe X-sync wiring (smartflash "
                                 "doctor) and that the camera shoots in continuous drive, or "
                                 'set capture.trigger = "single"')
            if edge is None:
                raise BurstError(f"no sync pulse for frame {k} of {len(plan)} within "
                                 f"{deadline - (previous or start):.2f} s: a dropped pulse or "
                                 "a camera that stopped shooting")
            if previous is not None and edge - previous < timing.min_gap_s:
                raise BurstError(f"two sync pulses {1000 * (edge - previous):.0f} ms apart at "
                                 f"frame {k}: a double pulse or a bouncing contact")
            if led is not None and on_at is not None and on_at > edge - timing.jitter_s:
                raise BurstError(f"LED {led} went on {1000 * (on_at - edge):.0f} ms after "
                                 f"frame {k}'s sync edge: the switch came too late for it")
            record.edges.append(edge)
            if progress:
                progress(k, len(plan), "ambient" if led is None else f"LED {led}")
            clock.sleep_until(edge + timing.exposure_s + timing.margin_s)
            switch(k + 1)


def _off_rhythm(record: BurstRecord, timing: BurstTiming) -> list[str]:
    """Sync edges off the burst's own rhythm by more than the callback jitter allowed: a late
    callback (harmless while the switch-time check held, which it did if we got here)."""
    gaps = np.diff(record.edges)
    if len(gaps) < 2:
        return []
    rhythm = float(np.median(gaps))
    start = record.edges[0]
    return [f"sync pulse of frame {k} seen {1000 * abs(edge - start - k * rhythm):.0f} ms off "
            "the burst's rhythm: a late callback (its LED still covered the frame)"
            for k, edge in enumerate(record.edges)
            if abs(edge - start - k * rhythm) > timing.jitter_s]


def _count_extras(clock: SyncClock, timing: BurstTiming, record: BurstRecord) -> None:
    """Pulses after the plan, until `tail_s` after the release: frames of a late release."""
    until = clock.now() + timing.tail_s
    while (edge := clock.next_edge(until)) is not None:
        last = record.extra_edges[-1] if record.extra_edges else record.edges[-1]
        if edge - last < timing.min_gap_s:
            raise BurstError(f"two sync pulses {1000 * (edge - last):.0f} ms apart after the "
                             "last frame: a double pulse")
        record.extra_edges.append(edge)


def run_burst_cycle(ring: LedRing, camera: BurstCamera, clock: SyncClock, session: Session,
                    timing: BurstTiming, settings: CycleSettings,
                    led_azimuths: Sequence[float], progress: Progress | None = None,
                    download_timeout_s: float = 30.0, raw_buffer_frames: int = 6) -> BurstRecord:
    """One burst into `session`: ambient then each LED of the plan, one frame per sync pulse.

    `led_azimuths[i]`: LED i's direction around the lens in image coordinates (radians,
    atan2(y, x) of its position in the camera frame), for the check that each frame shows its
    LED's light. The session is marked complete only when pulses, frames and plan agree and
    every frame passes that check; otherwise it is kept incomplete with the reason, every LED
    low, and a `BurstError` raised.
    """
    plan = [led for led, _ in cycle_frames(len(ring), settings)]
    reps = [rep for _, rep in cycle_frames(len(ring), settings)]
    problems = timing.problems(ring.max_on_s)
    if problems:
        raise BurstError("; ".join(problems))
    session.manifest["capture"] = {
        "mode": settings.mode, "trigger": "burst",
        "leds": sorted({k for k in plan if k is not None}),
        "frames_per_led": settings.frames_per_led, "ambient_frames": settings.frames_per_led}
    record = BurstRecord()
    started = clock.now()
    try:
        try:
            camera.start_burst()
            _sequence(ring, clock, plan, timing, record, progress)
            camera.stop_burst()
            record.camera_s = clock.now() - started
            _count_extras(clock, timing, record)
            record.warnings = _off_rhythm(record, timing)
            for warning in record.warnings:
                log.warning("%s", warning)
        finally:
            ring.all_off()
        stored = _store(camera, session, record, plan, reps, settings, download_timeout_s,
                        raw_buffer_frames)
        problems = _check_images(stored, [*plan, *[None] * len(record.extra_edges)],
                                 led_azimuths)
        if problems:
            raise BurstError("; ".join(problems))
    except BaseException as err:
        ring.all_off()
        try:
            camera.stop_burst()
        except Exception:
            log.exception("letting go of the camera's release")
        message = f"burst stopped after {len(record.edges)} of {len(plan)} frames: " \
                  f"{err or type(err).__name__}"
        session.manifest["burst"] = _summary(record)
        session.mark_incomplete(message)
        log.error("%s (partial session kept in %s)", message, session.path)
        if isinstance(err, BurstError):
            raise BurstError(f"{message} (session kept in {session.path})") from err
        raise
    session.manifest["burst"] = _summary(record)
    session.mark_complete()
    if progress:
        progress(len(plan), len(plan), "done")
    return record


def _store(camera: BurstCamera, session: Session, record: BurstRecord,
           plan: Sequence[int | None], reps: Sequence[int], settings: CycleSettings,
           timeout_s: float, raw_buffer_frames: int) -> list[list[Path]]:
    """Download every frame with checksums (refusing frame counts that do not match); the
    stored files of each frame."""
    pulses = len(record.edges) + len(record.extra_edges)
    download_at = time.perf_counter()
    frames = _frame_stems(camera.burst_files(pulses, timeout_s))
    record.frames = len(frames)
    if len(frames) != pulses:
        raise BurstError(f"the camera made {len(frames)} frames for {pulses} sync pulses "
                         f"(plan {len(plan)}): a pulse was lost or doubled")
    if any(len(files) > 1 for files in frames) and len(frames) > raw_buffer_frames:
        raise BurstError(f"a RAW+JPEG burst of {len(frames)} frames overruns the camera's "
                         f"buffer of about {raw_buffer_frames}: burst JPEG only")
    extras = settings.frames_per_led
    stored: list[list[Path]] = []
    for index, files in enumerate(frames):
        if index < len(plan):
            led, rep = plan[index], reps[index]
            stem = frame_stem(led, rep, settings.frames_per_led)
            lit = record.lit.get(index)
        else:   # a late release: one more dark frame, kept as ambient
            led, rep, stem, lit = None, extras, f"{AMBIENT}-{extras}", None
            extras += 1
        edge = (record.edges + record.extra_edges)[index]
        stored.append([])
        for item in files:
            started = time.perf_counter()
            data = camera.download(item)
            timings = {"sync_s": round(edge - record.edges[0], 6),
                       "led_on_s": round(lit[2] - lit[1], 6) if lit else 0.0,
                       "download_s": round(time.perf_counter() - started, 6)}
            name = stem + (PurePosixPath(item.name).suffix.lower() or ".jpg")
            session.add_image(name, data, led, timings, frame=rep)
            stored[-1].append(session.path / name)
            if settings.delete_after_download:
                camera.delete(item)
    record.download_s = time.perf_counter() - download_at
    return stored


def _check_images(stored: Sequence[Sequence[Path]], leds: Sequence[int | None],
                  led_azimuths: Sequence[float]) -> list[str]:
    """`sync_check` on each frame's JPEG (or its only file) at 1/8 size, linearised."""
    frames = []
    for files in stored:
        path = next((f for f in files if f.suffix.lower() in JPEG_SUFFIXES), files[0])
        decoded = decode_image(path, CHECK_SCALE)
        frames.append(decoded.linear(decoded.grey))
    return check_frames(frames, leds, led_azimuths)


def _summary(record: BurstRecord) -> dict[str, Any]:
    on = record.on_times()
    return {"sync_pulses": len(record.edges) + len(record.extra_edges),
            "extra_frames": len(record.extra_edges), "frames": record.frames,
            "camera_s": round(record.camera_s, 4), "download_s": round(record.download_s, 4),
            "led_on_s_max": round(max(on), 4) if on else 0.0, "warnings": record.warnings,
            "edges_s": [round(e - record.edges[0], 4) for e in record.edges]
            if record.edges else []}
