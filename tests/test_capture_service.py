"""One capture path (rig.capture_service): `smartflash capture` and the appliance's SHUTTER
write the same session record of the same twin scene, `cross_polarised` included."""

from __future__ import annotations

from pathlib import Path

from test_appliance_helpers import QuickSolver, pump

from smartflash.appliance.export import StickDetector
from smartflash.appliance.service import build_appliance
from smartflash.cli import main
from smartflash.core.config import load_config
from smartflash.core.session import read_manifest
from smartflash.sim.camera import build_simulated_camera, mock_led_levels

SIZE = (48, 32)
VARYING = ("session", "created", "updated")             # ids and times
IMAGE_VARYING = ("sha256", "bytes", "timings")          # the twin's noise, the clock


def comparable(manifest: dict) -> dict:
    """The record without ids and times (and the files' bytes, which the twin's real-time
    exposure and noise change)."""
    record = {k: v for k, v in manifest.items() if k not in VARYING}
    record["capture"] = {k: v for k, v in record["capture"].items() if k != "timing"}
    record["images"] = [{k: v for k, v in image.items() if k not in IMAGE_VARYING}
                        for image in record["images"]]
    record.pop("light", None)     # measured from the frames: compared by its keys below
    return record


def appliance_capture(config_path: Path, out: Path, factory) -> Path:
    """SHUTTER on the appliance, with the devices `smartflash capture --simulate` builds."""
    config = load_config(config_path)
    camera = build_simulated_camera(config, mock_led_levels(factory, config.leds),
                                    scene="sphere", size=SIZE, room_lux=20.0)
    (out / "media").mkdir(parents=True)
    (out / "mountinfo").write_text("")
    appliance = build_appliance(config, camera, pin_factory=factory, data_root=out,
                                detector=StickDetector(out / "mountinfo", [out / "media"]),
                                solver=QuickSolver(), power_off=lambda: None)
    ctl = appliance.controller
    try:
        ctl.start()
        pump(ctl)
        ctl.post("shutter")
        pump(ctl)
        assert ctl.state == "idle" and ctl.camera_status == "connected"
        (session,) = ctl.store.sessions()
        return session
    finally:
        ctl.shutdown()
        appliance.close()


def test_cli_and_appliance_write_the_same_session_record(tmp_path, capsys, mock_factory):
    config = tmp_path / "config.toml"
    config.write_text('[capture]\ncross_polarised = true\nmode = "fast"\n')
    width, height = SIZE
    assert main(["capture", "--simulate", "--config", str(config), "--size",
                 f"{width}x{height}", "--out", str(tmp_path / "cli")]) == 0
    cli = read_manifest(Path(capsys.readouterr().out.strip()))
    device = read_manifest(appliance_capture(config, tmp_path / "device", mock_factory))
    assert cli["cross_polarised"] is True and device["cross_polarised"] is True
    assert cli["status"] == device["status"] == "complete"
    assert cli["capture"]["leds"] == [0, 2, 4, 6] and len(cli["images"]) == 2 * 5
    assert cli["exposure"]["source"] == "config"
    assert set(cli.get("light", {})) == set(device.get("light", {}))
    assert comparable(cli) == comparable(device)


def test_a_capture_that_reconnects_the_camera_changes_its_status_on_the_event_thread(
        tmp_path, mock_factory):
    """The job connects the camera through the service and posts its state; the controller
    takes it on the thread that runs its loop (this one), never from the worker."""
    import threading

    from test_appliance_helpers import make_rig

    world, appliance = make_rig(tmp_path, mock_factory)
    ctl = appliance.controller
    writers: list[tuple[str, str, object]] = []

    class Watched(type(ctl)):
        def __setattr__(self, name, value):
            if name in ("camera_status", "camera_open"):
                writers.append((name, threading.current_thread().name, value))
            super().__setattr__(name, value)

    try:
        ctl.start()
        pump(ctl)
        ctl.__class__ = Watched
        world.camera.close()                 # asleep: the capture must reconnect first
        ctl.camera_status = "not connected"
        writers.clear()
        ctl.post("shutter")
        pump(ctl)
        assert ctl.state == "idle" and len(ctl.store.sessions()) == 1
        assert ("camera_status", threading.current_thread().name, "connected") in writers
        assert {thread for _, thread, _ in writers} == {threading.current_thread().name}
    finally:
        ctl.shutdown()
        appliance.close()
