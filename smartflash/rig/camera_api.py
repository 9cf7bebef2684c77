"""What the capture cycle needs from a camera, and the errors a camera may raise.

Implemented by the python-gphoto2 adapter (`smartflash.rig.camera`) on the Pi and by the
simulated cameras of `smartflash.sim`. The cycle calls `capture()` while exactly one LED is on
(the exposure happens inside it and is over when it returns), turns the LED off, then calls
`download()` and, when configured, `delete()` for every file the exposure made (one, or two
for RAW+JPEG).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from smartflash.core.errors import RigError


@dataclass(frozen=True)
class CapturedFile:
    """An image on the camera: its folder and name there (as libgphoto2 reports them)."""

    folder: str
    name: str


@dataclass(frozen=True)
class CameraSettings:
    """Settings the capture cycle asks for; `None` leaves the camera's own value."""

    capture_target: str | None = None   # "sdram" (memory) or "card"
    image_format: str | None = None     # "jpeg", "raw" or "raw+jpeg"
    shutter_speed: str | None = None    # as the camera spells it, e.g. "1/60"
    iso: str | None = None              # e.g. "100"
    aperture: str | None = None         # e.g. "8"
    white_balance: str | None = None    # "daylight": a fixed white balance, never Auto
    focus: str | None = None            # "manual": refuse a camera that reports autofocus


class CameraError(RigError, RuntimeError):
    """A camera failure with a message a user can act on."""

    prefix = "Camera: "


class CameraNotFoundError(CameraError):
    """No camera on USB (libgphoto2 -105 model not found, -52 USB device not found)."""

    oled = "No camera found. Check USB cable and power."


class CameraClaimedError(CameraError):
    """Another program holds the camera (libgphoto2 -53: could not claim the USB device)."""

    oled = "Another program holds the camera."
    fix = "Close it; hold MODE"


class CameraBusyError(CameraError):
    """The camera is busy (libgphoto2 -110), e.g. still writing or focusing."""

    oled = "Camera did not answer in time."
    fix = "Wait; hold MODE"


class CameraDisconnectedError(CameraError):
    """The camera went away mid-session (libgphoto2 -7 I/O error, -52 after open)."""

    oled = "Camera disconnected or asleep."
    fix = "Reconnect; hold MODE"


class CameraTimeoutError(CameraError):
    """The camera did not answer in time (libgphoto2 -10, or our own capture deadline)."""

    oled = "Camera did not answer in time."
    fix = "Wait; hold MODE"


class CameraStorageFullError(CameraError):
    """The card or the camera's store is full."""

    oled = "Camera card full."
    fix = "Free card; hold MODE"


class CameraSettingError(CameraError):
    """The camera does not offer what photometry needs (a fine JPEG, manual exposure, a fixed
    white balance, manual focus): the message names the setting and what to do on the
    camera."""

    oled = "Camera setting needed."
    fix = "Fix camera; hold MODE"


class Camera(Protocol):
    """A camera kept open for the whole session (re-opening per frame costs seconds)."""

    def open(self) -> None: ...

    def close(self) -> None: ...

    def reconnect(self) -> list[str]:
        """Close and re-open the session (after a disconnect or sleep) and re-apply the last
        settings; returns the warnings of re-applying them."""
        ...

    def configure(self, settings: CameraSettings) -> list[str]:
        """Apply what the camera offers; return one warning per setting it lacks where its
        own value will do; raise CameraSettingError (naming the setting and what to do on
        the camera) where photometry cannot use what it offers."""
        ...

    def capture(self) -> tuple[CapturedFile, ...]:
        """Expose one frame; returns, once the exposure is over and the files exist, every
        file the camera made of it (RAW+JPEG: both)."""
        ...

    def download(self, captured: CapturedFile) -> bytes: ...

    def supports_burst(self) -> bool:
        """Whether it shoots a burst in continuous drive held by a release over USB; such a
        camera is also a `smartflash.rig.burst.BurstCamera`."""
        ...

    def delete(self, captured: CapturedFile) -> None: ...

    def summary(self) -> dict[str, Any]:
        """Model, serial, lens, settings: recorded in each session manifest."""
        ...

    def shutter_speeds(self) -> list[str] | None:
        """The camera's own list of shutter speeds as it spells them (auto-exposure keeps to
        it); None when it offers no shutter-speed setting it lets us change."""
        ...
