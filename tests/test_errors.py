"""The one error family: every explained failure is a SmartFlashError of its layer with a fix
line, the error page picks its text by type, and there is one cancellation exception."""

from __future__ import annotations

import errno
import importlib
import inspect
import pkgutil

import pytest

import smartflash
from smartflash.appliance.export import ExportError, StickFullError, StickRemovedError
from smartflash.appliance.messages import DISK_FULL, describe
from smartflash.core.config import ConfigError
from smartflash.core.errors import (
    ApplianceError,
    Cancelled,
    CoreError,
    DeployError,
    PipelineError,
    RigError,
    SmartFlashError,
)
from smartflash.core.session import SessionError
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.rig.camera_api import CameraClaimedError, CameraError
from smartflash.rig.leds import LedWatchdogError

LAYERS = {"core": CoreError, "pipeline": PipelineError, "rig": RigError,
          "appliance": ApplianceError, "deploy": DeployError,
          "batch": PipelineError}  # the batch drives the pipeline on a cluster


def _modules():
    for info in pkgutil.walk_packages(smartflash.__path__, "smartflash."):
        if info.name.startswith(("smartflash.sim", "smartflash.cli")) or \
                info.name.endswith("__main__"):
            continue
        yield importlib.import_module(info.name)


def test_every_error_class_is_in_the_family_of_its_layer():
    seen = 0
    for module in _modules():
        layer = LAYERS.get(module.__name__.split(".")[1])
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ != module.__name__ or not issubclass(cls, Exception):
                continue
            if cls is Cancelled or module.__name__ == "smartflash.core.errors":
                continue
            # internal signals that never leave their module: between solver and writers, and
            # inside the document validator (it raises the caller's error class)
            if cls.__name__ in ("StreamAborted", "_Invalid"):
                continue
            assert issubclass(cls, SmartFlashError), cls
            if layer is not None:  # the layers of DESIGN.md (batch is a tool above them)
                assert issubclass(cls, layer), (cls, layer)
            assert cls.fix, cls
            seen += 1
    assert seen >= 20


def test_the_error_page_picks_text_by_type_not_name():
    class CalibrationError(RuntimeError):  # same name, not the family: no special text
        pass

    assert describe(CalibrationError("a/x.jpg: boom")) == ("CalibrationError: boom",
                                                           "Hold MODE: continue")
    from smartflash.pipeline.calibration import errors

    text, fix = describe(errors.CalibrationError("pose-1/1.jpg: LED 1: no spot"))
    # the whole problem, with the pose its file names (the page wraps it, never cuts it)
    assert text == "Calibration failed: pose 2: LED 1: no spot" and fix == "Hold MODE; try again"
    assert describe(SolveInputError("a/2.jpg: corrupt JPEG data"))[0] == \
        "Solve failed: corrupt JPEG data"


def test_a_wrapper_shows_the_error_it_came_from():
    from smartflash.core.session import Session
    from smartflash.rig.capture import CaptureError

    try:
        try:
            raise CameraClaimedError("gphoto2: -53")
        except CameraError as inner:
            raise CaptureError("frame 2 failed", Session.__new__(Session)) from inner
    except CaptureError as err:
        assert describe(err) == ("Another program holds the camera.", "Close it; hold MODE")
    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as inner:
            raise SessionError("sessions/x: cannot write") from inner
    except SessionError as err:
        assert describe(err) == DISK_FULL


@pytest.mark.parametrize("err, text, fix", [
    (StickRemovedError("gone"), "Stick removed during export. Nothing lost.",
     "Re-insert to resume"),
    (StickFullError("full"), "USB stick full.", "Use a bigger stick"),
    (ExportError("/media/x: bad"), "Export: bad", "Hold MODE: continue"),
    (LedWatchdogError("LED 3 on 2.1 s"), "LED watchdog tripped: LEDs forced off.",
     "Hold MODE: continue"),
    (ConfigError("c.toml: leds.max_on_s: must be > 0"), "leds.max_on_s: must be > 0",
     "Hold MODE: continue"),
])
def test_page_texts(err, text, fix):
    assert describe(err) == (text, fix)


def test_messages_are_one_line():
    err = CalibrationError("board.png: OpenCV said\n  bad\n  things")
    assert str(err) == "board.png: OpenCV said bad things"


def test_one_cancellation_exception():
    """No other cancellation spelling is left in the package."""
    for module in _modules():
        for name, cls in inspect.getmembers(module, inspect.isclass):
            if issubclass(cls, BaseException) and "ancel" in name:
                assert cls is Cancelled, (module.__name__, name)
    assert not issubclass(Cancelled, SmartFlashError)
