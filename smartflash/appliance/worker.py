"""Long work off the event thread: one job at a time, results posted back as events.

A job is a function of a `JobContext`; it reports progress and partial results through the
context, which posts them to the controller's queue tagged with the job's token. Cancelling
sets the job's event (the solvers check it between tiles) and retires the token, so whatever a
cancelled job still posts is recognised as stale and dropped by the controller.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Callable
from typing import Any

from smartflash.core.errors import ApplianceError

log = logging.getLogger(__name__)

Post = Callable[..., None]


class JobContext:
    """What a running job sees: its cancel event and a way to post progress and partials."""

    def __init__(self, token: int, post: Post) -> None:
        self.token = token
        self.cancel = threading.Event()
        self._post = post

    def progress(self, fraction: float, rows: list[str]) -> None:
        self._post("progress", token=self.token, fraction=float(fraction), rows=list(rows))

    def partial(self, name: str, **data: Any) -> None:
        self._post(name, token=self.token, **data)


class JobStillRunning(ApplianceError, RuntimeError):
    """A job was asked to start while the previous one had not stopped."""

    oled = "The last job did not stop."
    fix = "Hold MODE; restart if it stays"


class Worker:
    """Runs one job at a time on a daemon thread and posts `done_event` or `job_failed`."""

    def __init__(self, post: Post) -> None:
        self._post = post
        self._tokens = itertools.count(1)
        self._current: JobContext | None = None
        self._thread: threading.Thread | None = None
        self._name = ""

    @property
    def token(self) -> int | None:
        """Token of the job whose events are current, or None."""
        return self._current.token if self._current else None

    @property
    def busy(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, name: str, job: Callable[[JobContext], Any], done_event: str,
              wait_s: float = 0.0) -> int:
        """Run `job` on a new thread. One job at a time: a cancelled job still winding down
        is waited for up to `wait_s` (every long job checks its cancel flag between steps),
        and if it is still alive then, JobStillRunning is raised and nothing starts; two jobs
        would otherwise share the camera and the LEDs, and `busy` would see only one."""
        if self.busy:
            self.join(wait_s)
            if self.busy:
                raise JobStillRunning(f"job {self._name}: still running after {wait_s:g} s; "
                                      f"not starting {name}")
        self._name = name
        ctx = JobContext(next(self._tokens), self._post)
        self._current = ctx

        def run() -> None:
            try:
                result = job(ctx)
            except BaseException as err:  # reported to the state machine, never lost
                log.debug("job %s failed", name, exc_info=True)
                self._post("job_failed", token=ctx.token, error=err)
                return
            self._post(done_event, token=ctx.token, result=result)

        self._thread = threading.Thread(target=run, name=f"job-{name}", daemon=True)
        self._thread.start()
        return ctx.token

    def cancel(self) -> None:
        """Ask the current job to stop and retire its token."""
        if self._current is not None:
            self._current.cancel.set()
        self._current = None

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the job thread; True when none is left running."""
        if self._thread is not None:
            self._thread.join(timeout)
        return not self.busy
