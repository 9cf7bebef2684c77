"""`smartflash capture`: one capture cycle (ambient + one frame per LED) into a new session."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from gpiozero.pins import Factory

from smartflash.core.calibration_files import latest_calibration
from smartflash.core.config import ConfigError, load_config
from smartflash.core.errors import RigError
from smartflash.core.outpath import check_output_folder
from smartflash.core.session import SessionError, SessionStore
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.rig import safety
from smartflash.rig.assembly import build_camera, build_ring, build_sync, cycle_settings
from smartflash.rig.burst import BurstError
from smartflash.rig.camera_api import Camera, CameraError
from smartflash.rig.capture import MODES, CaptureError, frame_times
from smartflash.rig.capture_service import (
    CameraState,
    CaptureListener,
    CaptureRequest,
    CaptureService,
)
from smartflash.rig.exposure_check import ExposureError
from smartflash.rig.leds import LedRing
from smartflash.rig.light_check import LightMeasure
from smartflash.rig.sync import XSync

log = logging.getLogger("smartflash.capture")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "capture", help="run one capture cycle into a new session folder",
        description="Capture an ambient frame and one frame per LED into a new session folder "
                    "under DATA_ROOT/sessions (or --out) and print that folder.")
    parser.add_argument("--config", metavar="PATH", help="configuration file (TOML)")
    parser.add_argument("--out", metavar="DATA_ROOT", help="data root to write under "
                        "(default: storage.data_root of the config)")
    parser.add_argument("--mode", choices=MODES,
                        help="capture mode (default capture.mode): fast = 4 LEDs at 90 deg, "
                             "full = all LEDs, fine = all LEDs, several frames each and "
                             "auto-exposure")
    parser.add_argument("--simulate", action="store_true",
                        help="use mock GPIO pins and the simulated camera instead of hardware")
    parser.add_argument("--scene", default="sphere",
                        help="with --simulate: the scene in front of the camera")
    parser.add_argument("--size", default="648x432", metavar="WxH",
                        help="with --simulate: the simulated sensor size")
    parser.add_argument("--via-gphoto2", action="store_true",
                        help="with --simulate: carry every frame through libgphoto2's virtual "
                             "camera, so the real python-gphoto2 path runs end to end")
    parser.add_argument("--room-lux", type=float, default=20.0, metavar="LUX",
                        help="with --simulate: room light on the object in every frame, lux "
                             "(default 20: a dim room; an office is 300-500)")
    parser.set_defaults(func=run)


def _simulated_devices(config, scene: str, size: str, via_gphoto2: bool,
                       room_lux: float) -> tuple[Factory, Camera]:
    """MockFactory pins and the twin's camera, which sees whichever LED pins are high."""
    from gpiozero.pins.mock import MockFactory

    from smartflash.sim.camera import build_simulated_camera, mock_led_levels, parse_sensor_size
    from smartflash.sim.vcamera import RoutedCamera, prepare_vcamera_dir, slot_bytes_for

    width, height = parse_sensor_size(size)
    factory = MockFactory()
    camera = build_simulated_camera(config, mock_led_levels(factory, config.leds), scene=scene,
                                    size=(width, height), room_lux=room_lux)
    if via_gphoto2:
        folder = prepare_vcamera_dir(slot_bytes=slot_bytes_for(width, height))
        return factory, RoutedCamera(camera, folder)
    return factory, camera


class _LogListener(CaptureListener):
    """The capture's events as log lines: camera notices, each frame, a light warning."""

    def camera(self, state: CameraState) -> None:
        for notice in state.notices:
            log.info("camera: %s", notice)

    def frame(self, done: int, total: int, label: str) -> None:
        if done < total:
            log.info("frame %d/%d: %s", done + 1, total, label)

    def light(self, light: LightMeasure, minimum: float) -> None:
        log.warning("light: %s", light.short(minimum))


def run(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
    except ConfigError as err:
        log.error("%s", err)
        return 2
    if args.simulate:
        try:
            factory, camera = _simulated_devices(config, args.scene, args.size,
                                                 args.via_gphoto2, args.room_lux)
        except ValueError as err:
            log.error("%s", err)
            return 2
    else:
        factory, camera = None, build_camera(config)
    root = Path(args.out) if args.out else config.storage.root
    try:
        check_output_folder(root, SessionError)
    except SessionError as err:
        log.error("%s", err)
        return 1
    ring: LedRing | None = None
    sync: XSync | None = None     # the simulated camera here shoots single frames only
    try:
        cycle_settings(config, args.mode, light_check=True)  # refused before any device moves
    except ExposureError as err:
        log.error("%s", err)
        return 2
    try:
        ring = build_ring(config, factory)
        safety.install(ring)
        mode = args.mode or config.capture.mode
        if not args.simulate:
            sync = build_sync(config, factory)
        ring.arm()
        service = CaptureService(config, ring, camera, SessionStore(root), sync)
        session = service.capture(CaptureRequest(mode, latest_calibration(root)),
                                  _LogListener())
        times = frame_times(session.manifest)
        log.info("%s mode, %d frames at %s: %.3f s per frame (camera %.3f s of it)", mode,
                 times["frames"], session.manifest["exposure"].get("shutter_speed"),
                 times["per_frame_s"], times["camera_s"])
    except (CameraError, CaptureError, BurstError, RigError, CalibrationError) as err:
        log.error("%s", err)
        return 1
    finally:
        if ring is not None:
            ring.close()
        if sync is not None:
            sync.close()
        camera.close()
    print(session.path)
    return 0
