"""The gphoto2 adapter's burst calls against a scripted Canon EOS widget tree.

libgphoto2's virtual camera has no `eosremoterelease` (the fresh-interpreter scenario below
shows the adapter saying so), so the EOS calls are checked against a scripted config tree and
event stream that follow libgphoto2's ptp2 driver (camlibs/ptp2/config.c): `drivemode` a radio
widget with the camera's choices, `eosremoterelease` a radio widget whose "Press Full" holds
the shutter button down until "Release Full", then one FILE_ADDED per file. The drive lists are
real ones: the EOS 600D's `Single` only (tahoma2d PR #1027) and the Nikon D500's still-capture
modes (libgphoto2 issue #121); no public EOS dump found lists continuous drive over USB, so the
remote-release sequence itself is untested on a real camera. tests/test_camera_dumps.py drives
the same calls over the dumps themselves.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from smartflash.rig.camera import GPhotoCamera, match_continuous
from smartflash.rig.camera_api import CameraError


class GPhoto2Error(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code, self.string = code, "scripted"


GP = SimpleNamespace(GP_WIDGET_RADIO=5, GP_WIDGET_MENU=6, GP_EVENT_UNKNOWN=0,
                     GP_EVENT_TIMEOUT=1, GP_EVENT_FILE_ADDED=2, GP_EVENT_CAPTURE_COMPLETE=4,
                     GPhoto2Error=GPhoto2Error)


class Widget:
    def __init__(self, value: str, choices: list[str]) -> None:
        self.value, self.choices = value, choices

    def get_value(self) -> str:
        return self.value

    def set_value(self, value: str) -> None:
        assert value in self.choices, value
        self.value = value

    def get_choices(self) -> list[str]:
        return list(self.choices)

    def get_type(self) -> int:
        return GP.GP_WIDGET_RADIO

    def get_readonly(self) -> bool:
        return False


EOS_600D_DRIVE = ["Single"]
D500_DRIVE = ["Single Shot", "Burst", "Continuous Low Speed", "Timer", "Mirror Up",
              "Quiet Release", "Unknown value 8018"]


class ScriptedEos:
    """A Canon EOS as libgphoto2 shows it: the config tree, set_single_config, events."""

    RELEASES = ["None", "Press Half", "Press Full", "Release Half", "Release Full",
                "Immediate", "Press 1", "Press 2", "Press 3", "Release 1", "Release 2",
                "Release 3"]

    def __init__(self, drive_choices: list[str] | None, frames: int = 9,
                 raw_jpeg: bool = False) -> None:
        self.widgets = {"eosremoterelease": Widget("None", self.RELEASES)}
        if drive_choices is not None:
            self.widgets["drivemode"] = Widget(drive_choices[0], drive_choices)
        self.applied: list[tuple[str, str]] = []
        self.frames, self.raw_jpeg = frames, raw_jpeg
        self.events: list[tuple[int, object]] = []

    def get_config(self) -> SimpleNamespace:
        def child(name: str) -> Widget:
            if name not in self.widgets:
                raise GPhoto2Error(-2)
            return self.widgets[name]
        return SimpleNamespace(get_child_by_name=child)

    def set_single_config(self, name: str, widget: Widget) -> None:
        self.applied.append((name, widget.get_value()))
        if (name, widget.get_value()) == ("eosremoterelease", "Press Full"):
            for k in range(self.frames):
                for ext in (("CR2", "JPG") if self.raw_jpeg else ("JPG",)):
                    self.events.append((GP.GP_EVENT_FILE_ADDED, SimpleNamespace(
                        folder="/store_00020001/DCIM/100CANON", name=f"IMG_{k:04d}.{ext}")))

    def wait_for_event(self, timeout_ms: int) -> tuple[int, object]:
        if self.events:
            return self.events.pop(0)
        return GP.GP_EVENT_TIMEOUT, None


def adapter(camera: ScriptedEos, files_per_frame: int = 1) -> GPhotoCamera:
    gphoto = GPhotoCamera(pair_wait_s=0.05)
    gphoto._gp, gphoto._camera = GP, camera          # the scripted libgphoto2 session
    gphoto._expected_files = files_per_frame
    return gphoto


def test_a_burst_sets_continuous_drive_holds_the_release_and_restores_the_drive():
    eos = ScriptedEos(D500_DRIVE)
    camera = adapter(eos)
    assert camera.supports_burst()
    camera.start_burst()
    assert eos.applied == [("drivemode", "Continuous Low Speed"),
                           ("eosremoterelease", "Press Full")]
    camera.stop_burst()
    assert eos.applied[2:] == [("eosremoterelease", "Release Full"),
                               ("drivemode", "Single Shot")]
    files = camera.burst_files(9, timeout_s=2.0)
    assert [f.name for f in files] == [f"IMG_{k:04d}.JPG" for k in range(9)]


def test_burst_files_collects_raw_and_jpeg_pairs():
    eos = ScriptedEos(["Continuous Low Speed"], frames=3, raw_jpeg=True)
    camera = adapter(eos, files_per_frame=2)
    camera.start_burst()
    camera.stop_burst()
    assert eos.applied == [("eosremoterelease", "Press Full"),
                           ("eosremoterelease", "Release Full")]   # drive already continuous
    names = [f.name for f in camera.burst_files(3, timeout_s=2.0)]
    assert names == ["IMG_0000.CR2", "IMG_0000.JPG", "IMG_0001.CR2", "IMG_0001.JPG",
                     "IMG_0002.CR2", "IMG_0002.JPG"]


def test_a_camera_without_continuous_drive_is_refused_with_the_fix():
    camera = adapter(ScriptedEos(None))
    assert not camera.supports_burst()
    with pytest.raises(CameraError, match='capture.trigger = "single"'):
        camera.start_burst()
    camera = adapter(ScriptedEos(EOS_600D_DRIVE))
    assert not camera.supports_burst()
    with pytest.raises(CameraError, match="set continuous drive on the camera"):
        camera.start_burst()


@pytest.mark.parametrize(("choices", "chosen"), [
    (EOS_600D_DRIVE, None),
    (D500_DRIVE, "Continuous Low Speed"),
    (["Single", "Continuous high speed", "Continuous low speed"], "Continuous low speed"),
    (["Single", "Super high speed continuous shooting"], "Super high speed continuous shooting"),
    (["Single", "Continuous timer"], None),
])
def test_the_slowest_plain_continuous_mode_is_chosen(choices, chosen):
    assert match_continuous(choices) == chosen


SCENARIO = """
import json, os, sys
from smartflash.sim.vcamera import prepare_vcamera_dir
prepare_vcamera_dir(sys.argv[1])
from smartflash.rig.camera import GPhotoCamera
camera = GPhotoCamera()
camera.open()
print(json.dumps({"burst": camera.supports_burst()}))
camera.close()
"""


def test_the_virtual_camera_offers_no_burst(tmp_path: Path):
    out = subprocess.run([sys.executable, "-c", SCENARIO, str(tmp_path / "vcam")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {"burst": False}


def test_a_wired_release_holds_the_shutter_where_usb_offers_none(mock_factory):
    from smartflash.rig.release import WiredRelease

    release = WiredRelease(19, pin_factory=mock_factory)
    eos = ScriptedEos(D500_DRIVE)
    del eos.widgets["eosremoterelease"]
    camera = adapter(eos)
    camera._wired_release = release
    assert camera.supports_burst() and not release.pressed
    camera.start_burst()
    assert release.pressed and eos.applied == [("drivemode", "Continuous Low Speed")]
    camera.stop_burst()
    assert not release.pressed and eos.applied[1:] == [("drivemode", "Single Shot")]
    release.close()
    assert mock_factory.pin(19).state == 0


def test_a_wired_release_is_never_held_in_single_drive(mock_factory):
    """The 600D's drive is set on its own button: held down in Single it shoots one frame, so
    the burst is refused before the release is pressed (the cycle falls back to single
    frames where the trigger is "auto": supports_burst is False)."""
    from smartflash.rig.release import WiredRelease

    release = WiredRelease(19, pin_factory=mock_factory)
    eos = ScriptedEos(EOS_600D_DRIVE)
    del eos.widgets["eosremoterelease"]
    camera = adapter(eos)
    camera._wired_release = release
    assert not camera.supports_burst()
    with pytest.raises(CameraError, match="reads 'Single'"):
        camera.start_burst()
    assert all(s.state == 0 for s in mock_factory.pin(19).states) and not release.pressed
    assert eos.applied == []
    release.close()
