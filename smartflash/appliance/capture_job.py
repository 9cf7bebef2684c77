"""A capture's events as the appliance hears them (rig.capture_service): the job's progress
rows and partials for the OLED, and the camera's state as an event for the controller's
queue, so the camera status changes on the event thread only."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from smartflash.appliance.worker import JobContext, Post
from smartflash.rig.capture_service import CameraState, CaptureListener
from smartflash.rig.light_check import LightMeasure


class JobListener(CaptureListener):
    """Progress rows prefixed by `label`, with `note` (the exposure; `describe` turns the
    chosen one into it) beside the percentage; a light warning as the `light` partial; the
    camera's state posted as the `camera` event through `post` (the controller's queue,
    untagged: it holds whichever job is current); `on_frame(done, total)` after each frame."""

    def __init__(self, ctx: JobContext, label: str = "", note: str = "", *,
                 post: Post | None = None,
                 describe: Callable[[dict[str, Any]], str] | None = None,
                 on_frame: Callable[[int, int], None] | None = None) -> None:
        self.ctx, self.label, self.note = ctx, label, note
        self._post, self._describe, self._on_frame = post, describe, on_frame

    def camera(self, state: CameraState) -> None:
        if self._post is not None:
            self._post("camera", state=state)

    def metering(self, mode: str, auto: bool) -> None:
        self.ctx.progress(0.0, [f"{mode}: metering" if auto else mode])

    def exposed(self, exposure: dict[str, Any]) -> None:
        if self._describe is not None:
            self.note = self._describe(exposure)

    def frame(self, done: int, total: int, label: str) -> None:
        if self._on_frame is not None:     # `done` frames taken: a check may stop the cycle
            self._on_frame(done, total)
        self.ctx.progress(done / total,
                          [f"{self.label}frame {min(done + 1, total)}/{total}", label, self.note])

    def light(self, light: LightMeasure, minimum: float) -> None:
        self.ctx.partial("light", rows=light.oled_rows(minimum), short=light.short(minimum))
