"""Issue 12.9: `reconnect` is part of the Camera protocol, so the controller calls it on every
camera the same way (no duck typing: the Pi and the simulation take one path)."""

from __future__ import annotations

import inspect

import pytest

from smartflash.rig.camera import GPhotoCamera
from smartflash.rig.camera_api import Camera
from smartflash.sim.camera import SimulatedCamera
from smartflash.sim.vcamera import RoutedCamera
from smartflash.sim.world import WorldCamera

PROTOCOL = {name for name, _ in inspect.getmembers(Camera, inspect.isfunction)
            if not name.startswith("_")}


def test_reconnect_is_in_the_protocol():
    assert {"open", "close", "reconnect", "configure", "capture", "download", "delete",
            "summary"} <= PROTOCOL


@pytest.mark.parametrize("cls", [GPhotoCamera, SimulatedCamera, RoutedCamera, WorldCamera])
def test_every_camera_implements_the_whole_protocol(cls):
    missing = {name for name in PROTOCOL if not callable(getattr(cls, name, None))}
    assert not missing, (cls.__name__, missing)


def test_the_controller_no_longer_duck_types_the_camera():
    from smartflash.appliance import controller

    assert 'getattr(self.camera, "reconnect"' not in inspect.getsource(controller)


def test_world_camera_reconnect_reapplies_settings_and_reports_the_cable(tmp_path):
    from smartflash.core.config import load_config
    from smartflash.rig.assembly import camera_settings
    from smartflash.rig.camera_api import CameraNotFoundError
    from smartflash.sim.camera import build_simulated_camera

    config = load_config(None)
    cam = WorldCamera(build_simulated_camera(config, lambda: [0.0] * 8, size=(64, 48)))
    cam.open()
    cam.configure(camera_settings(config))
    assert cam.reconnect() == cam.current.configure(camera_settings(config))
    cam.unplugged = True
    with pytest.raises(CameraNotFoundError):
        cam.reconnect()
