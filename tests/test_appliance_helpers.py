"""Shared pieces of the appliance tests: a small simulated rig and a quick solver double."""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from smartflash.appliance.service import Appliance, build_appliance
from smartflash.appliance.solving import SolveSummary
from smartflash.core.atomic import atomic_write_json
from smartflash.core.config import load_config
from smartflash.core.errors import Cancelled
from smartflash.sim.world import SimWorld

SIZE = (48, 32)


def sphere_normals(h: int = 16, w: int = 24) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    u, v = (x - w / 2) / (h / 2.2), -(y - h / 2) / (h / 2.2)
    r2 = u * u + v * v
    normal = np.zeros((h, w, 3), np.float32)
    inside = r2 < 1
    normal[inside] = np.stack([u, v, np.sqrt(np.clip(1 - r2, 0, 1))], -1)[inside]
    return normal


class QuickSolver:
    """Stands in for the engine where its run time would dominate: writes a result file,
    reports a preview and progress, honours cancel."""

    def __init__(self, delay_s: float = 0.0) -> None:
        self.delay_s = delay_s
        self.calls = 0

    def solve(self, session_dir: Path, leds, progress, cancel: threading.Event,
              on_preview) -> SolveSummary:
        self.calls += 1
        results = session_dir / "results"
        on_preview(SolveSummary(results / "preview", sphere_normals(), ["preview"]))
        for step in range(5):
            if cancel.is_set():
                raise Cancelled("solve cancelled")
            progress(step / 5, f"step {step}")
            time.sleep(self.delay_s)
        normals = sphere_normals()
        atomic_write_json(results / "result.json", {  # what a solve records, as the stick reads
            "method": "fake", "leds": list(leds), "images": [f"{k}.jpg" for k in leds],
            "height": normals.shape[0], "width": normals.shape[1]})
        return SolveSummary(results, sphere_normals(), ["fit 100%"])


class FakeCalibration:
    """What calibrate_lights returns: something with save(path)."""

    def __init__(self, pose_dirs, intrinsics) -> None:
        self.pose_dirs, self.intrinsics = pose_dirs, intrinsics

    def save(self, path: Path) -> Path:
        leds = [{"position_mm": [float(-45 * np.sin(a)), float(-45 * np.cos(a)), 45.0],
                 "gain": 1.0} for a in np.arange(8) * np.pi / 4]
        return atomic_write_json(path, {"version": 1, "K": self.intrinsics.K.tolist(),
                                        "dist": [0.0] * 5, "leds": leds})


def fake_calibrate(calls: list, seen: dict | None = None):
    """calibrate_lights' double; `seen` receives the board and LED radius it was given."""
    def calibrate(pose_dirs, intrinsics, board, progress, *, led_radius_mm, cancel=None):
        calls.append(list(pose_dirs))
        if seen is not None:
            seen.update(board=board, led_radius_mm=led_radius_mm)
        progress(0.5, "half way")
        return FakeCalibration(pose_dirs, intrinsics)
    return calibrate


FAKE_GAINS = np.array([1.1, 0.9, 1.05, 0.95, 1.0, 1.02, 0.98, 1.0])


FAKE_TILT = np.array([[1.5, -0.5], [-2.0, 1.0], [0.3, 3.2], [-1.1, -1.9], [2.5, 0.4],
                      [-0.2, -2.8], [1.9, 1.9], [-3.0, 0.1]])


def fake_beams(calls: list):
    """calibrate_beams' double (the tests' tiny images hold no detectable board): the
    nominal axes, mu 3.4 ... 3.75 and FAKE_GAINS, with made-up aim offsets."""
    from smartflash.pipeline.calibration.beams import BeamFit, nominal_axes

    def measure(folder, positions_mm, intrinsics, board, *, aim_mm, mu_start, cancel=None,
                lut=None):
        calls.append({"folder": Path(folder), "positions_mm": positions_mm, "aim_mm": aim_mm,
                      "mu_start": mu_start, "lut": lut})
        n = len(positions_mm)
        return BeamFit(axes=nominal_axes(positions_mm, aim_mm), aim_offset_deg=FAKE_TILT,
                       mu=3.4 + 0.05 * np.arange(n), gains=FAKE_GAINS.copy(),
                       axis_sigma_deg=np.full(n, 0.2), mu_sigma=np.full(n, 0.03),
                       gain_sigma=np.full(n, 0.002), residual=np.full(n, 0.009),
                       smooth_residual=np.full(n, 0.001), coverage=1.0, points=1000)
    return measure


def make_rig(tmp_path: Path, factory, *, poses: int | None = 2, solver=None, calibrate=None,
             measure_beams=None, exporter=None, size=SIZE, notifier=None,
             config=None, trigger: str = "single",
             room_lux: float = 20.0) -> tuple[SimWorld, Appliance]:
    """The appliance on the simulated rig; `trigger` is capture.trigger ("single" for the
    flows that count or break single captures; tests/test_burst.py runs "auto"), `room_lux`
    the room light on the object."""
    from smartflash.appliance.locate import LightLocator

    config = config or load_config()
    config = replace(config, capture=replace(config.capture, trigger=trigger))
    if trigger == "burst":   # a burst is JPEG only (burst.py); "auto" picks by the format
        config = replace(config, camera=replace(config.camera, image_format="jpeg"))
    world = SimWorld(config, tmp_path / "sim", size=size,
                     poses=poses or config.calibration.poses, factory=factory,
                     record_frames=False, exposure_s=0.004, room_lux=room_lux)
    world.write_intrinsics()
    from smartflash.appliance.export import StickDetector

    kwargs = {}
    if calibrate is not None or measure_beams is not None:
        kwargs["locator"] = LightLocator(world.data_root, config, calibrate=calibrate,
                                         measure_beams=measure_beams,
                                         check_poses=calibrate is None)
    if exporter is not None:
        kwargs["exporter"] = exporter
    appliance = build_appliance(config, world.camera, pin_factory=factory, oled=world.oled,
                                data_root=world.data_root,
                                detector=StickDetector(world.mountinfo, [world.media]),
                                poses=poses, solver=solver or QuickSolver(),
                                notifier=notifier, battery_bus=world.i2c,
                                power_off=world.power_off, **kwargs)
    return world, appliance


def pump(controller, timeout_s: float = 20.0, until=None) -> None:
    """Run the main loop here until `until()` (default: settled twice in a row)."""
    deadline = time.monotonic() + timeout_s
    calm = 0
    while time.monotonic() < deadline:
        controller.step(timeout=0.01)
        if until is not None:
            if until():
                return
            continue
        calm = calm + 1 if controller.settled() else 0
        if calm >= 3:
            return
    raise AssertionError(f"appliance did not settle in {timeout_s} s (state "
                         f"{controller.state})")
