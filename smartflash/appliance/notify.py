"""systemd service notifications (sd_notify(3)) over the datagram socket in `NOTIFY_SOCKET`.

READY=1 once the self-test passed, STATUS=<text> for `systemctl status`, WATCHDOG=1 from the
healthy main loop at half of `WATCHDOG_USEC`, STOPPING=1 on the way out. Without
`NOTIFY_SOCKET` (a terminal, the simulation) every call is a no-op. An abstract socket name
starts with "@" (sd_notify(3)).
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable, Mapping

log = logging.getLogger(__name__)


class Notifier:
    """Sends sd_notify messages; `watchdog()` rate-limits itself to half the interval."""

    def __init__(self, environ: Mapping[str, str] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self._address = "\0" + address[1:] if address.startswith("@") else address
        usec = env.get("WATCHDOG_USEC", "")
        self.watchdog_s = int(usec) / 1e6 if usec.isdigit() and int(usec) > 0 else None
        self._clock = clock
        self._last_ping = -float("inf")
        self._status: str | None = None
        self.sent: list[str] = []

    @property
    def enabled(self) -> bool:
        return bool(self._address)

    def send(self, message: str) -> bool:
        """Send one datagram; failures are logged, never raised (the service keeps running)."""
        if not self._address:
            return False
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
                sock.setblocking(False)   # a stalled receiver must not stall the main loop
                sock.connect(self._address)
                sock.send(message.encode("utf-8"))
        except OSError as err:
            log.warning("sd_notify %r failed: %s", message, err)
            return False
        self.sent.append(message)
        return True

    def ready(self, status: str) -> None:
        self._status = status
        self.send(f"READY=1\nSTATUS={status}")

    def status(self, status: str) -> None:
        if status != self._status:
            self._status = status
            self.send(f"STATUS={status}")

    def watchdog(self) -> None:
        if self.watchdog_s is None:
            return
        now = self._clock()
        if now - self._last_ping >= self.watchdog_s / 2:
            self._last_ping = now
            self.send("WATCHDOG=1")

    def stopping(self) -> None:
        self.send("STOPPING=1")
