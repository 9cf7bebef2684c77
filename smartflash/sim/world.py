"""The simulated physical world that `smartflash run --simulate` puts around the appliance.

It supplies only devices and physics, never appliance logic: gpiozero `MockFactory` pins (the
buttons are pressed by driving their pins low for real durations, so gpiozero's own hold timer
decides press or hold), the twin's camera photographing whatever stands in front of the rig
(the object, the ChArUco mirror board of config [calibration.board] at the pose the user
tilted it to, or that board lying flat with a white card over its mirror), luma's `dummy`
OLED that saves every frame it is sent, and a folder standing in for the USB stick that is
"mounted" by writing a line into a mountinfo table the appliance's ordinary stick detector
reads. Faults a user or the hardware can cause are world actions too: unplug the camera,
another program claiming it, a broken OLED, pulling the stick. The battery is a Li-ion pack
(sim.battery) that the box's load drains as time passes, read through a simulated I2C bus by
the appliance's own gauge code; systemd's power-off is the world's too: the box goes dark.
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from gpiozero.pins.mock import MockFactory
from luma.core.device import dummy
from PIL import Image

from smartflash.core.atomic import atomic_write_bytes, atomic_write_json
from smartflash.core.config import Config
from smartflash.rig.camera_api import (
    CameraClaimedError,
    CameraDisconnectedError,
    CameraError,
    CameraNotFoundError,
    CameraSettings,
    CapturedFile,
)
from smartflash.sim.battery import Pack, SimI2CBus
from smartflash.sim.burst import ContinuousDrive
from smartflash.sim.calibration_scenes import (
    BoardPose,
    CalibrationScene,
    Look,
    Mirror,
    PrintedBoard,
    mirror_poses,
    view_poses,
)
from smartflash.sim.camera import SimulatedCamera, build_simulated_camera, mock_led_levels
from smartflash.sim.camera_model import Exposure
from smartflash.sim.render import ground_truth
from smartflash.sim.simrig import SimRig
from smartflash.sim.tone_profiles import DEMO_PROFILE

log = logging.getLogger(__name__)

STICK_LABEL = "SMARTSTICK"
# The box's load on its battery: a Pi 4 busy at about 0.6 A and the OLED at 5 V, and each lit
# LED's 1.0 A from the 5 V rail through its constant-current sink (hardware/wiring.md,
# "Supply"); drained every DRAIN_STEP_S.
PI_LOAD_W = 3.0
LED_LOAD_W = 5.0
DRAIN_STEP_S = 0.25
VIEWS = 30          # board views a person holding it would cycle through (intrinsics step)
PRESS_S = 0.08
PICTURE_STYLE = DEMO_PROFILE       # a measured tone curve (sim/tone_profiles.py)
CARD_DISTANCE_MM = 320.0
# The gain step's lighting: the LEDs light the paper at full drive, a dim room (as in the
# twin's own gain sessions, calibration_scenes.render_gain_session).
CARD_LOOK = {"paper_lit": True, "ambient": 0.15, "supersample": 2}
# What a Raspberry Pi OS mount table starts with; the stick's line is appended to it.
BASE_MOUNTINFO = (
    "22 1 179:2 / / rw,noatime shared:1 - ext4 /dev/mmcblk0p2 rw\n"
    "23 22 0:5 / /dev rw,relatime shared:2 - devtmpfs udev rw,size=1869604k\n"
    "24 22 179:1 / /boot/firmware rw,relatime shared:3 - vfat /dev/mmcblk0p1 rw,fmask=0022\n")


def _escape(path: Path) -> str:
    """A path as mountinfo writes it: space, tab, newline and backslash as octal escapes."""
    return "".join(f"\\{ord(c):03o}" if c in " \t\n\\" else c for c in str(path))


class MirrorRenderer:
    """The mirror board at one pose, for any LED drive (the same `render(weights)` as the
    twin's own renderer): room light plus the lit LEDs' contribution, linear in the drive."""

    def __init__(self, scene: CalibrationScene, hidden: set[int] | None = None) -> None:
        self.scene = scene
        self.hidden = hidden if hidden is not None else set()   # LEDs covered (hide:led:N)
        self._cache: dict[int | None, np.ndarray] = {}

    def _image(self, led: int | None) -> np.ndarray:
        if led not in self._cache:
            self._cache[led] = self.scene.render(led)
        return self._cache[led]

    def render(self, weights: Sequence[float]) -> np.ndarray:
        base = self._image(None)
        out = base.copy()
        for led, weight in enumerate(weights):
            if weight > 0 and led not in self.hidden:
                out += np.float32(weight) * (self._image(led) - base)
        return out


def printed_board(config: Config) -> tuple[PrintedBoard, Mirror]:
    """The physical board and mirror that config [calibration.board] describes."""
    table = config.calibration.board
    board = PrintedBoard(**{f.name: getattr(table, f.name) for f in fields(PrintedBoard)})
    return board, Mirror(thickness_mm=table.mirror_thickness_mm, index=table.mirror_index)


def card_pose(board: PrintedBoard, distance_mm: float, seed: int) -> BoardPose:
    """The board lying nearly frontal (tilted 3-8 degrees) with its centre on the optical
    axis at `distance_mm`."""
    rng = np.random.default_rng(seed + 7)
    tilt, phi = np.radians(rng.uniform(3.0, 8.0)), rng.uniform(0.0, 2 * np.pi)
    R, _ = cv2.Rodrigues(tilt * np.array([np.cos(phi), np.sin(phi), 0.0]))
    centre = np.array([*np.array(board.size_mm) / 2, 0.0])
    return BoardPose(R, np.array([0.0, 0.0, distance_mm]) - R @ centre)


class WorldCamera:
    """The camera on the rig (Camera protocol): the twin's camera for whatever is in front
    of it now, plus the cable (unplugged, or claimed by another program)."""

    def __init__(self, current: SimulatedCamera, sync: Callable[[bool], None] | None = None,
                 frame_rate: float = 3.0) -> None:
        self.current = current
        self.sync, self.frame_rate = sync, frame_rate
        self._drive: ContinuousDrive | None = None
        self.unplugged = False
        self.claimed = False
        self._settings: CameraSettings | None = None
        self._open = False

    def view(self, camera: SimulatedCamera) -> None:
        """Something else is now in front of the lens."""
        if self._open:
            camera.open()
        if self._settings is not None:
            camera.configure(self._settings)
        self.current = camera

    def _check(self) -> None:
        if self.unplugged:
            self._open = False
            raise CameraDisconnectedError("simulated camera unplugged (-7 I/O error)")

    def open(self) -> None:
        if self.claimed:
            raise CameraClaimedError("could not claim the USB device (-53): another program "
                                     "holds the camera")
        if self.unplugged:
            raise CameraNotFoundError("no camera found (-105 model not found)")
        self.current.open()
        self._open = True

    def close(self) -> None:
        self.current.close()
        self._open = False

    def reconnect(self) -> list[str]:
        """Close, re-open (the cable's state decides) and re-apply the last settings."""
        self.close()
        self.open()
        return self.configure(self._settings) if self._settings is not None else []

    def configure(self, settings: CameraSettings) -> list[str]:
        self._check()
        self._settings = settings
        return self.current.configure(settings)

    def capture(self) -> tuple[CapturedFile, ...]:
        self._check()
        return self.current.capture()

    def download(self, captured: CapturedFile) -> bytes:
        self._check()
        return self.current.download(captured)

    def delete(self, captured: CapturedFile) -> None:
        self._check()
        self.current.delete(captured)

    def summary(self) -> dict[str, Any]:
        return self.current.summary()

    def shutter_speeds(self) -> list[str] | None:
        self._check()
        return self.current.shutter_speeds()

    # -- continuous drive: X-sync on the hot shoe's mock pin --------------------------------
    def supports_burst(self) -> bool:
        return self.sync is not None

    def start_burst(self) -> None:
        self._check()
        if self.sync is None:
            raise CameraError("this simulated camera has no X-sync wiring")
        self._drive = ContinuousDrive(self.current, self.sync, self.frame_rate)
        self._drive.start_burst()

    def stop_burst(self) -> None:
        if self._drive is not None:
            self._drive.stop_burst()

    def burst_files(self, expected: int, timeout_s: float) -> list[CapturedFile]:
        self._check()
        if self._drive is None:
            raise CameraError("no burst was started")
        return self._drive.burst_files(expected, timeout_s)


class RecordingOled(dummy):
    """luma's dummy device that also keeps every frame (and when it came) and can break;
    each frame is also handed to every function in `listeners` (the terminal display)."""

    def __init__(self, frames_dir: Path | None = None, **kwargs: Any) -> None:
        super().__init__(width=128, height=64, mode="1", **kwargs)
        self.frames_dir = frames_dir
        self.frames: list[tuple[float, Image.Image]] = []
        self.listeners: list[Callable[[Image.Image], None]] = []
        self.broken = False
        self._lock = threading.Lock()
        if frames_dir is not None:
            frames_dir.mkdir(parents=True, exist_ok=True)
            for old in frames_dir.glob("frame-*.png"):   # a previous run's frames
                old.unlink()

    def display(self, image: Image.Image) -> None:
        if self.broken:
            raise OSError(121, "Remote I/O error (simulated I2C fault)")
        super().display(image)
        with self._lock:
            frame = self.image.copy()
            self.frames.append((time.monotonic(), frame))
            if self.frames_dir is not None:
                frame.convert("L").save(self.frames_dir / f"frame-{len(self.frames) - 1:04d}.png")
        for listener in self.listeners:
            listener(frame)

    def save_gif(self, path: Path, scale: int = 2, max_frame_s: float = 3.0) -> Path:
        """All frames as an animated GIF, each shown as long as it was on the screen."""
        with self._lock:
            frames = list(self.frames)
        if not frames:
            raise ValueError("no OLED frames to save")
        times = [t for t, _ in frames] + [frames[-1][0] + 2.0]
        durations = [max(40, min(int((b - a) * 1000), int(max_frame_s * 1000)))
                     for a, b in zip(times, times[1:], strict=False)]
        images = [img.convert("L").resize((img.width * scale, img.height * scale),
                                          Image.Resampling.NEAREST) for _, img in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=durations,
                       loop=0)
        return path

    def cleanup(self) -> None:  # the real device's atexit hook would blank it; keep frames
        pass


class SimWorld:
    """Pins, camera, OLED and stick of a simulated rig, and the actions a user can take."""

    def __init__(self, config: Config, out_dir: str | os.PathLike[str], *,
                 size: tuple[int, int] = (648, 432), scene: str = "sphere", poses: int = 6,
                 seed: int = 0, record_frames: bool = True, factory: MockFactory | None = None,
                 battery_speed: float = 1.0, rig: SimRig | None = None,
                 **camera_kwargs: Any) -> None:
        self.config = config
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.factory = factory or MockFactory()
        self._led_levels = mock_led_levels(self.factory, config.leds)
        self.rig = rig or SimRig.for_config(config, seed=seed)
        # A DSLR out of the box shoots its picture style, not pure sRGB: the JPEGs carry
        # the camera's tone curve (engine.TONE_PROFILES, measured on real cameras) that
        # only a measured response curve undoes.
        camera_kwargs.setdefault("profile", PICTURE_STYLE)
        self.object_camera = build_simulated_camera(config, self.led_levels, scene=scene,
                                                    size=size, rig=self.rig, seed=seed,
                                                    **camera_kwargs)
        self._camera_kwargs = camera_kwargs
        sync_pin = self.factory.pin(config.capture.xsync_pin)
        self.camera = WorldCamera(self.object_camera,
                                  lambda closed: sync_pin.drive_low() if closed
                                  else sync_pin.drive_high(),
                                  frame_rate=config.capture.burst_frame_rate)
        self.oled = RecordingOled(self.out / "oled" if record_frames else None)
        self.data_root = self.out / "data"
        self.media = self.out / "media"
        self.stick_dir = self.media / STICK_LABEL
        self._unplugged_dir = self.out / "stick-unplugged"
        self.mountinfo = self.out / "mountinfo"
        self.board, self.mirror = printed_board(config)
        self.look = Look(led_radius_mm=config.calibration.led_radius_mm)
        self.seed = seed
        self.poses_count = poses
        self._poses: list[Any] | None = None
        self.pose = -1
        self._views: list[Any] | None = None
        self.view = -1
        self.hidden: set[int] = set()
        self.board_camera: SimulatedCamera | None = None
        self.media.mkdir(exist_ok=True)
        self._unplugged_dir.mkdir(exist_ok=True)
        self._write_mountinfo(stick=False)
        battery = config.battery
        self.pack = Pack(cells=battery.cells)
        self.i2c = SimI2CBus(self.pack, battery.chip, battery.i2c_address, battery.shunt_ohm)
        self.battery_speed = battery_speed
        self.powered_off = threading.Event()
        self._drain_stop = threading.Event()
        self._drain = threading.Thread(target=self._drain_loop, name="world-battery",
                                       daemon=True)
        self._drain.start()

    # -- the battery --------------------------------------------------------------------------
    def load_w(self) -> float:
        """Power the box draws from its 5 V rail now: the Pi and OLED, plus each lit LED."""
        return PI_LOAD_W + LED_LOAD_W * sum(self.led_levels())

    def _drain_loop(self) -> None:
        while not self._drain_stop.wait(DRAIN_STEP_S):
            if not self.powered_off.is_set():
                self.pack.drain(self.load_w(), DRAIN_STEP_S * self.battery_speed)

    def set_charge(self, percent: float) -> None:
        """The pack at `percent` (the box has been running a while, or was charged)."""
        self.pack.set_percent(percent)
        log.info("world: battery at %.0f%%", percent)

    def power_off(self) -> None:
        """What systemd's power-off does to the box: it goes dark (recorded for the tests)."""
        self.powered_off.set()
        log.info("world: the box powered off")

    # -- the rig's wiring -----------------------------------------------------------------
    def led_levels(self) -> list[float]:
        """Drive level of each LED now, read from its mock pin (1 = on)."""
        return self._led_levels()

    def write_intrinsics(self) -> Path:
        """The camera's intrinsics file, as `smartflash calibrate intrinsics` would leave it
        (the simulated lens is known exactly)."""
        model = self.object_camera.model
        return atomic_write_json(self.data_root / "calibration" / "intrinsics.json", {
            "version": 1, "kind": "intrinsics", "K": np.asarray(model.K).tolist(),
            "dist": np.asarray(model.dist).ravel().tolist(),
            "image_size": [model.width, model.height], "rms_px": 0.0,
            "camera": {"model": "simulated"}, "date": ""})

    # -- buttons ----------------------------------------------------------------------------
    def _pin(self, button: str) -> Any:
        pins = {"shutter": self.config.buttons.shutter_pin, "mode": self.config.buttons.mode_pin}
        if button not in pins:
            raise ValueError(f"no button {button!r}; the rig has 'shutter' and 'mode'")
        return self.factory.pin(pins[button])

    def press(self, button: str, duration_s: float = PRESS_S) -> None:
        """Press and release `button` (pulled up: pressed = low)."""
        pin = self._pin(button)
        pin.drive_low()
        time.sleep(duration_s)
        pin.drive_high()

    def hold(self, button: str) -> None:
        """Hold `button` a little longer than the configured hold time."""
        self.press(button, self.config.buttons.hold_s + 0.3)

    # -- what stands in front of the camera --------------------------------------------------
    def tilt_mirror(self) -> int:
        """Put the mirror board in front of the rig at its next pose; returns the pose index."""
        model = self.object_camera.model
        if self._poses is None:
            self._poses = mirror_poses(model, self.rig, self.board, self.poses_count, self.seed)
        self.pose = (self.pose + 1) % len(self._poses)
        self._mirror_board_at(self._poses[self.pose], self.seed + 100 + self.pose)
        log.info("world: mirror tilted to pose %d", self.pose + 1)
        return self.pose

    def hold_board(self) -> int:
        """Hold the board (its mirror in the window) in front of the camera at the next view
        angle of the intrinsics step: tilted and placed over the frame as a person following
        the OLED would (calibration_scenes.view_poses); returns the view index."""
        model = self.object_camera.model
        if self._views is None:
            self._views = view_poses(model, self.board, VIEWS, self.seed)
        self.view = (self.view + 1) % len(self._views)
        self._mirror_board_at(self._views[self.view], self.seed + 200 + self.view)
        log.info("world: board held at view %d", self.view + 1)
        return self.view

    def _mirror_board_at(self, pose: BoardPose, seed: int) -> None:
        """The board with its mirror at `pose` in front of the camera, in the room's light."""
        scene = CalibrationScene(self.object_camera.model, self.board, pose, self.rig,
                                 self.mirror, look=self.look, exposure=self._exposure())
        self._view_board(scene, seed)

    def place_card(self) -> None:
        """Lay the board flat in front of the rig with a white card over the mirror (the gain
        step): matte paper lit by each LED."""
        scene = CalibrationScene(self.object_camera.model, self.board,
                                 card_pose(self.board, CARD_DISTANCE_MM, self.seed), self.rig,
                                 look=replace(self.look, **CARD_LOOK), exposure=self._exposure())
        self._view_board(scene, self.seed + 99)
        log.info("world: board with the white card in front of the camera")

    def _exposure(self) -> Exposure:
        """The exposure the appliance sets the camera to (its config)."""
        return Exposure.from_camera_config(self.config.camera)

    def _view_board(self, scene: CalibrationScene, seed: int) -> None:
        camera = SimulatedCamera(self.object_camera.scene, self.rig, self.led_levels,
                                 self.object_camera.model,
                                 image_format=self.object_camera.image_format, seed=seed,
                                 color=False, **self._camera_kwargs)
        camera.renderer = MirrorRenderer(scene, self.hidden)
        self.board_camera = camera
        self.camera.view(camera)

    def hide_led(self, led: int, hidden: bool = True) -> None:
        """Cover LED `led` (a finger, the mirror's frame): its light reaches no mirror view
        until `show:led:N` (the twin's script: hide:led:N)."""
        (self.hidden.add if hidden else self.hidden.discard)(led)
        if self.board_camera is not None:
            self.board_camera._cache.clear()      # its renders were made with the old cover
        log.info("world: LED %d %s", led, "hidden" if hidden else "shown again")

    def move_board(self, where: str) -> None:
        """Take the board out of the camera's view (`out`: the camera sees the room and the
        object) or bring it back where it was (`in`)."""
        if where == "out":
            self.camera.view(self.object_camera)
        elif self.board_camera is not None:
            self.camera.view(self.board_camera)
        log.info("world: board moved %s of view", where)

    def place_object(self) -> None:
        """Put the object back in front of the rig."""
        self.camera.view(self.object_camera)
        log.info("world: object in front of the camera")

    # -- what the world knows and the appliance does not ------------------------------------
    def write_true_rig(self) -> Path:
        """The rig as it really is (LED positions, gains, axes, mu, lens) as a rig file, for
        comparing an on-device calibration or solving with the truth."""
        return self.rig.save(self.out / "rig-true.json", self.object_camera.model)

    def normal_error(self, normal: np.ndarray, normal_file: Path) -> dict[str, Any]:
        """Angular error (degrees) of a solved normal map (H, W, 3, read from `normal_file`)
        against the object's true normals, within the object's mask where the solver gave a
        normal."""
        truth = ground_truth(self.object_camera.scene, self.object_camera.model)
        if normal.shape != truth.normal.shape:
            raise ValueError(f"{normal_file}: {normal.shape[1]}x{normal.shape[0]} but the "
                             f"camera is {truth.normal.shape[1]}x{truth.normal.shape[0]}")
        solved = truth.mask & (np.linalg.norm(normal, axis=2) > 0.5)
        cosine = np.clip(np.sum(normal * truth.normal, axis=2), -1.0, 1.0)[solved]
        angle = np.degrees(np.arccos(cosine))
        if not angle.size:
            raise ValueError(f"{normal_file}: no solved pixel on the object")
        return {"normal_file": str(normal_file), "pixels": int(angle.size),
                "coverage": float(solved.sum() / max(1, truth.mask.sum())),
                "mean_deg": float(angle.mean()), "median_deg": float(np.median(angle)),
                "p90_deg": float(np.percentile(angle, 90))}

    # -- the USB stick --------------------------------------------------------------------
    def _write_mountinfo(self, stick: bool) -> None:
        text = BASE_MOUNTINFO
        if stick:
            text += (f"40 22 8:1 / {_escape(self.stick_dir)} rw,nosuid,nodev,relatime "
                     "shared:20 - vfat /dev/sda1 rw,fmask=0022,dmask=0022,codepage=437\n")
        atomic_write_bytes(self.mountinfo, text.encode("utf-8"))

    @property
    def stick_present(self) -> bool:
        return self.stick_dir.is_dir()

    def insert_stick(self) -> None:
        """Plug the stick in: its files appear at the mount point and the table lists it."""
        if self.stick_present:
            return
        held = self._unplugged_dir / STICK_LABEL
        if held.is_dir():
            held.rename(self.stick_dir)
        else:
            self.stick_dir.mkdir()
        self._write_mountinfo(stick=True)
        log.info("world: stick inserted")

    def remove_stick(self) -> None:
        """Pull the stick: it leaves the table and its files are gone from the mount point
        (kept aside, as they are on the real stick, for the next insert)."""
        if not self.stick_present:
            return
        self._write_mountinfo(stick=False)
        self.stick_dir.rename(self._unplugged_dir / STICK_LABEL)
        log.info("world: stick removed")

    def stick_files(self) -> Path:
        """Where the stick's files are now (mounted or in a drawer)."""
        return self.stick_dir if self.stick_present else self._unplugged_dir / STICK_LABEL

    def close(self) -> None:
        self._drain_stop.set()
        self.factory.reset()


# -- scripted users ---------------------------------------------------------------------------
ACTIONS = {
    "press": ("shutter", "mode"), "hold": ("mode", "shutter"), "wait": None,
    "insert": ("stick",), "remove": ("stick",), "tilt": ("mirror", "board"),
    "place": ("object", "card"), "sleep": None, "unplug": ("camera",), "plug": ("camera",),
    "battery": None, "hide": None, "show": None, "move": ("board:out", "board:in"),
}


class ScriptError(RuntimeError):
    """A script is malformed, or the appliance did not do what the script waited for."""


def parse_script(text: str) -> list[tuple[str, str]]:
    """`press:shutter,wait:idle,...` as (verb, argument) pairs, checked before anything runs."""
    actions = []
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        verb, _, arg = item.partition(":")
        if verb not in ACTIONS:
            raise ScriptError(f"script: unknown action {item!r}; actions are "
                              f"{', '.join(sorted(ACTIONS))}")
        allowed = ACTIONS[verb]
        if allowed is not None and arg not in allowed:
            raise ScriptError(f"script: {item!r}: {verb} takes one of {', '.join(allowed)}")
        if verb in ("hide", "show") and not re.fullmatch(r"led:\d+", arg):
            raise ScriptError(f"script: {item!r}: {verb} takes led:N (an LED index)")
        if verb in ("sleep", "battery"):
            try:
                float(arg)
            except ValueError:
                raise ScriptError(f"script: {item!r}: {verb} takes a number (seconds, "
                                  "percent)") from None
        actions.append((verb, arg))
    return actions


def demo_script(poses: int, gains: bool = True) -> str:
    """Calibrate with `poses` mirror poses and the gain card (its frames, then its response
    bracket) or skip it, pick the fine capture mode (frames per LED, auto-exposure), capture
    and solve, show a camera fault and its acknowledgement, export: every page appears on
    the OLED."""
    calibrate = ["hold:mode", "wait:guiding"]
    for k in range(poses):
        calibrate += ["tilt:mirror", "press:shutter",
                      "wait:guiding" if k < poses - 1 else "wait:gain_guide"]
    calibrate += (["sleep:1", "place:card", "press:shutter", "wait:idle"] if gains
                  else ["sleep:1", "hold:mode", "wait:idle"])
    # the BEAMS pages: the summary, LEDs 0-3, LEDs 4-7
    calibrate += ["sleep:1.5", "press:mode", "sleep:1.5", "press:mode", "sleep:1.5"]
    # LEDs 4-7 -> capture mode (SHUTTER: full -> fine) -> controls -> ready
    calibrate += ["press:mode", "sleep:1", "press:shutter", "sleep:1.5", "press:mode",
                  "press:mode"]
    fault = ["unplug:camera", "press:shutter", "wait:error", "sleep:1.5", "plug:camera",
             "hold:mode", "wait:idle"]
    return ",".join(["wait:idle", "press:mode", "press:mode", *calibrate, "place:object",
                     "press:shutter", "sleep:0.5", "press:shutter", "wait:idle",
                     # result -> BEAMS summary, 1/2, 2/2 -> capture mode -> controls
                     # -> ready
                     *["press:mode"] * 6, *fault, "insert:stick", "wait:idle",
                     "sleep:2"])


def wait_for(controller: Any, state: str, timeout_s: float) -> None:
    """Block until the appliance has settled in `state`; ScriptError if it settles elsewhere."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if controller.stopped:
            raise ScriptError(f"waited for {state}, the appliance stopped")
        if controller.settled():
            time.sleep(0.05)        # settled twice in a row: nothing was in flight
            if controller.settled():
                if controller.state == state:
                    return
                detail = f": {controller.error[0]}" if controller.error else ""
                raise ScriptError(f"waited for {state}, the appliance is in "
                                  f"{controller.state}{detail}")
        time.sleep(0.02)
    raise ScriptError(f"waited {timeout_s:.0f} s for {state}; still {controller.state}")


def perform(world: SimWorld, controller: Any, verb: str, arg: str,
            timeout_s: float = 300.0) -> None:
    """Do one scripted action in the world (or wait on the appliance)."""
    log.info("script: %s%s", verb, f":{arg}" if arg else "")
    if verb == "press":
        world.press(arg)
    elif verb == "hold":
        world.hold(arg)
    elif verb == "wait":
        wait_for(controller, arg, timeout_s)
    elif verb == "insert":
        world.insert_stick()
    elif verb == "remove":
        world.remove_stick()
    elif verb == "tilt" and arg == "board":
        world.hold_board()
    elif verb == "tilt":
        world.tilt_mirror()
    elif verb == "place" and arg == "card":
        world.place_card()
    elif verb == "place":
        world.place_object()
    elif verb == "unplug":
        world.camera.unplugged = True
    elif verb == "plug":
        world.camera.unplugged = False
    elif verb == "sleep":
        time.sleep(float(arg))
    elif verb == "battery":
        world.set_charge(float(arg))
    elif verb in ("hide", "show"):
        world.hide_led(int(arg.split(":")[1]), verb == "hide")
    elif verb == "move":
        world.move_board(arg.split(":")[1])
