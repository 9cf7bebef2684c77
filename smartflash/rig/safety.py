"""Process-wide LED safety hooks: SIGTERM/SIGINT and interpreter exit force every LED low.

Python runs neither `finally` blocks nor atexit handlers on SIGTERM unless a handler turns the
signal into an exit (PLATFORM-NOTES), so `install()` adds one: it drives the LEDs low first,
then raises SystemExit (SIGTERM) or KeyboardInterrupt (SIGINT) so the program unwinds through its
own `finally` blocks and marks any partial session incomplete.
"""

from __future__ import annotations

import atexit
import signal
import threading
import weakref
from types import FrameType

from smartflash.rig.leds import LedRing

_rings: weakref.WeakSet[LedRing] = weakref.WeakSet()
_hooks = {"atexit": False, "signals": False}


def all_rings_off() -> None:
    """Force every registered ring low (lock-free; callable from a signal handler)."""
    for ring in list(_rings):
        ring.all_off()


def _on_signal(signum: int, frame: FrameType | None) -> None:
    all_rings_off()
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise SystemExit(128 + signum)


def install(ring: LedRing) -> None:
    """Register `ring` with the exit and signal hooks (installed once, from the main thread)."""
    _rings.add(ring)
    if not _hooks["atexit"]:
        atexit.register(all_rings_off)
        _hooks["atexit"] = True
    if not _hooks["signals"] and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_signal)
        signal.signal(signal.SIGINT, _on_signal)
        _hooks["signals"] = True
