"""A camera (the `Camera` protocol of smartflash.rig.camera_api) that photographs the twin.

capture() really exposes: for `exposure_s` of wall time it samples which LEDs are on (the
`led_levels` callable, wired to gpiozero mock pins in the simulation) and weights each LED by
the fraction of the exposure it was on, so a capture cycle that switches its LED off too early
gets a dark frame, exactly as the real shutter would. The frame is then rendered in luminance
(cd/m^2, the LEDs in candela plus the room light in lux), passed through the sensor model at the
configured f-number, ISO and shutter (ISO 12232 exposure, electrons, raw channel
sensitivities, noise, saturation) and developed by the camera's image engine (engine.py) into
what a DSLR writes: a Bayer DNG for "raw", a JPEG through the profile's tone curve for "jpeg",
both for "raw+jpeg" (two files per capture, RAW first), or a 16-bit linear PNG ("linear", the
twin's older stand-in for RAW).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from smartflash.core.shutter import Shutter, grid_of
from smartflash.rig.camera_api import CameraError, CameraSettings, CapturedFile
from smartflash.sim.camera_model import (
    CANON_1200D_PIXEL_MM,
    CANON_1200D_SIZE,
    CameraModel,
    Exposure,
    Sensor,
    ShutterTiming,
    encode_samples,
)
from smartflash.sim.dng import RawFormat
from smartflash.sim.engine import Development, files_of
from smartflash.sim.library import make_scene
from smartflash.sim.render import Renderer
from smartflash.sim.scenes import Scene
from smartflash.sim.simrig import DEFAULT_WORKING_DISTANCE_MM, SimRig

log = logging.getLogger(__name__)

FOLDER = "/store_00020001/DCIM/100CANON"
DEFAULT_ROOM_LUX = 20.0    # a dim room (IES: 20-50 lux for a dim living room)
WEIGHT_STEPS = 50          # LED on-fractions are rounded to 1/50 of the exposure
DEFAULT_CACHE_BYTES = 512 * 2 ** 20
ENCODE_BAND_ROWS = 256
# The EOS 1200D's shutter speeds in third stops, spelled as libgphoto2's ptp2 driver does.
CANON_SHUTTER_SPEEDS = (
    "30", "25", "20", "15", "13", "10", "8", "6", "5", "4", "3.2", "2.5", "2", "1.6", "1.3",
    "1", "0.8", "0.6", "0.5", "0.4", "0.3", "1/4", "1/5", "1/6", "1/8", "1/10", "1/13", "1/15",
    "1/20", "1/25", "1/30", "1/40", "1/50", "1/60", "1/80", "1/100", "1/125", "1/160", "1/200",
    "1/250", "1/320", "1/400", "1/500", "1/640", "1/800", "1/1000", "1/1250", "1/1600",
    "1/2000", "1/2500", "1/3200", "1/4000")
SHUTTER_GRID = grid_of(CANON_SHUTTER_SPEEDS)      # third stops: "1/6" is 2^(-8/3) s


class SimulatedCamera:
    """Renders `scene` lit by the LEDs of `rig` that `led_levels()` reports on (ring order).

    `exposure_s` is the wall-clock time a capture keeps the shutter open and samples the LED
    levels (every `sample_interval_s`); `latency_s` a shutter lag before it. The brightness
    follows the configured shutter speed, ISO and aperture (the shipped config's until
    `configure` says otherwise); `room_lux` of room light falls on the scene in every frame.
    `last_weights` holds the on-fractions of the last exposure. `renderer` is anything with
    `render(weights) -> linear image`. `profile` is the JPEG tone curve (engine.TONE_PROFILES)
    and `raw_format` the raw encoding and channel sensitivities.
    """

    def __init__(self, scene: Scene, rig: SimRig, led_levels: Callable[[], Sequence[float]],
                 camera_model: CameraModel | None = None, *, sensor: Sensor | None = None,
                 image_format: str = "jpeg", exposure_s: float = 0.02, latency_s: float = 0.0,
                 room_lux: float = DEFAULT_ROOM_LUX, light_model: str = "near", seed: int = 0,
                 color: bool = True, jpeg_quality: int = 95, sample_interval_s: float = 0.001,
                 cache_bytes: int = DEFAULT_CACHE_BYTES, profile: str = "neutral",
                 raw_format: RawFormat | None = None) -> None:
        Development((2, 2), image_format, profile, RawFormat())  # validates both
        if exposure_s <= 0 or latency_s < 0:
            raise ValueError(f"need exposure_s > 0 and latency_s >= 0, got {exposure_s}, "
                             f"{latency_s}")
        self.scene, self.rig, self.led_levels = scene, rig, led_levels
        self.model = camera_model or CameraModel.canon_1200d().scaled(648, 432)
        pose = getattr(scene, "pose", None)       # focused on the object
        self.focus_distance_mm = (float(pose.t[2]) if pose is not None
                                  else DEFAULT_WORKING_DISTANCE_MM)
        self.sensor = sensor or Sensor()
        self.renderer = Renderer(scene, rig, self.model, room_lux, light_model)
        self.image_format, self.exposure_s, self.latency_s = image_format, exposure_s, latency_s
        self.color, self.jpeg_quality = color, jpeg_quality
        self.profile, self.raw_format = profile, raw_format or RawFormat()
        self.sample_interval_s = sample_interval_s
        shipped = Exposure.shipped()
        self.shutter_s, self.iso, self.aperture = shipped.shutter_s, shipped.iso, shipped.aperture
        self.capture_target = "sdram"
        self.last_weights: np.ndarray | None = None
        self._rng = np.random.default_rng(seed)
        self.shutter_timing = ShutterTiming()
        self._shutter_rng = np.random.default_rng(seed + 7919)
        self._cache: OrderedDict[tuple[float, ...], np.ndarray] = OrderedDict()
        self._cache_bytes = cache_bytes
        # name -> bytes once developed; before that the frame's LED weights and its names
        self._files: dict[str, bytes | tuple[np.ndarray, tuple[str, ...]]] = {}
        self._counter = 0
        self._open = False
        self._lock = threading.Lock()

    # -- Camera protocol -------------------------------------------------------------------
    def open(self) -> None:
        self._open = True

    def close(self) -> None:
        self._open = False

    def reconnect(self) -> list[str]:
        """A new session; the twin keeps its settings, as the real adapter re-applies them."""
        self.close()
        self.open()
        return []

    def configure(self, settings: CameraSettings) -> list[str]:
        warnings: list[str] = []
        if settings.capture_target is not None:
            if settings.capture_target in ("sdram", "card"):
                self.capture_target = settings.capture_target
            else:
                warnings.append(f"capture target {settings.capture_target!r} unknown; "
                                f"keeping {self.capture_target!r}")
        if settings.image_format is not None:
            fmt = settings.image_format
            if fmt in ("jpeg", "raw", "raw+jpeg"):
                self.image_format = fmt
            else:
                warnings.append(f"image format {fmt!r} not simulated; keeping "
                                f"{self.image_format!r} (use 'jpeg', 'raw' or 'raw+jpeg')")
        if settings.shutter_speed:
            speed = Shutter.from_label(settings.shutter_speed, SHUTTER_GRID)
            seconds = None if speed is None else speed.seconds
            if seconds is None:
                warnings.append(f"shutter speed {settings.shutter_speed!r} is not like '1/60' "
                                f"or '2'; keeping {self.shutter_s:g} s")
            else:
                self.shutter_s = seconds
        if settings.iso:
            try:
                self.iso = float(settings.iso)
            except ValueError:
                warnings.append(f"ISO {settings.iso!r} is not a number; keeping {self.iso:g}")
        if settings.aperture:
            try:
                self.aperture = float(settings.aperture)
            except ValueError:
                warnings.append(f"aperture {settings.aperture!r} is not a number; keeping "
                                f"{self.aperture:g}")
        for w in warnings:
            log.warning("simulated camera: %s", w)
        return warnings

    def capture(self) -> tuple[CapturedFile, ...]:
        """Expose; the frame is rendered and encoded at download, after the shutter closed,
        so the LED is not kept on while the simulation computes (a real camera's LED time is
        its exposure, not our rendering)."""
        return self.store_exposure(self._expose_weights())

    def store_exposure(self, weights: np.ndarray) -> tuple[CapturedFile, ...]:
        """Keep a frame exposed with LED on-fractions `weights` as the camera's next file(s);
        developed at download (also the burst cameras' way of storing a frame)."""
        with self._lock:
            self._counter += 1
            names = tuple(f"IMG_{self._counter:04d}.{ext}" for ext in files_of(self.image_format))
            for name in names:
                self._files[name] = (np.asarray(weights, dtype=float), names)
        return tuple(CapturedFile(FOLDER, name) for name in names)

    def download(self, captured: CapturedFile) -> bytes:
        self._require_open()
        try:
            frame = self._files[captured.name]
        except KeyError:
            raise CameraError(f"simulated camera has no file {captured.folder}/"
                              f"{captured.name}") from None
        if isinstance(frame, tuple):   # not developed yet: its LED weights and file names
            weights, names = frame
            developed = dict(self.develop(self.render_linear(weights)))
            with self._lock:
                for name in names:
                    if name in self._files:    # not deleted meanwhile
                        self._files[name] = developed[name.rsplit(".", 1)[1]]
            return developed[captured.name.rsplit(".", 1)[1]]
        return frame

    def supports_burst(self) -> bool:
        """On its own it shoots single frames; `sim.burst` puts it in continuous drive."""
        return False

    def delete(self, captured: CapturedFile) -> None:
        self._require_open()
        if self._files.pop(captured.name, None) is None:
            raise CameraError(f"simulated camera has no file {captured.folder}/{captured.name}")

    def shutter_speeds(self) -> list[str]:
        """The EOS 1200D's shutter speeds in third stops, as gphoto2 spells them."""
        return list(CANON_SHUTTER_SPEEDS)

    def summary(self) -> dict[str, Any]:
        return {"model": "Smart Flash simulated camera (Canon EOS 1200D model)",
                "serial": "SIM-0001", "lens": "simulated pinhole",
                "size": [self.model.width, self.model.height],
                "scene": self.scene.name, "image_format": self.image_format,
                "tone_profile": self.profile,
                "shutter_speed_s": self.shutter_s, "iso": self.iso, "aperture": self.aperture,
                "capture_target": self.capture_target,
                # what a real body reports in EXIF (or gphoto2's focal/focus widgets): the
                # lens's focal length and where it is focused, which the trust grade
                # compares between the calibration and a capture
                "focal_length_mm": round(self.model.fx * CANON_1200D_PIXEL_MM
                                         * CANON_1200D_SIZE[0] / self.model.width, 2),
                "focus_distance_m": round(self.focus_distance_mm / 1000.0, 3)}

    # -- exposure --------------------------------------------------------------------------
    def expose(self) -> bytes:
        """Expose one frame in real time and return its encoded bytes (not stored): one file,
        what the virtual gphoto2 camera can carry."""
        if len(files_of(self.image_format)) != 1:
            raise CameraError(f"image format {self.image_format!r} makes two files per capture; "
                              "libgphoto2's virtual camera carries one: use 'jpeg' or 'raw'")
        return self.encode(self.render_linear(self._expose_weights()))

    def _expose_weights(self) -> np.ndarray:
        """Shutter latency, then the exposure: each LED's on-fraction (`last_weights`)."""
        self._require_open()
        if self.latency_s:
            time.sleep(self.latency_s)
        weights = self.integrate_levels()
        self.last_weights = weights
        return weights

    def integrate_levels(self, window_s: float | None = None) -> np.ndarray:
        """Fraction of the exposure (`window_s`, default `exposure_s` of wall time) each LED
        was on (sample-and-hold integration)."""
        window_s = self.exposure_s if window_s is None else window_s
        start = last = time.monotonic()
        end = start + window_s
        on = np.zeros(self.rig.count)
        levels = self.current_levels()
        while True:
            now = time.monotonic()
            on += levels * (min(now, end) - last)
            last = now
            if now >= end:
                break
            time.sleep(min(self.sample_interval_s, end - now))
            levels = self.current_levels()
        return np.round(on / window_s * WEIGHT_STEPS) / WEIGHT_STEPS

    def current_levels(self) -> np.ndarray:
        levels = np.clip(np.asarray(self.led_levels(), dtype=float), 0.0, 1.0)
        if levels.shape != (self.rig.count,):
            raise CameraError(f"led_levels() gave {levels.shape[0] if levels.ndim else 0} "
                              f"levels for a ring of {self.rig.count} LEDs")
        return levels

    def render_linear(self, weights: Sequence[float]) -> np.ndarray:
        """Noise-free linear scene image for LED `weights`, cached per distinct weights."""
        key = tuple(float(w) for w in weights)
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        image = self.renderer.render(key)
        with self._lock:
            self._cache[key] = image
            while (sum(v.nbytes for v in self._cache.values()) > self._cache_bytes
                   and len(self._cache) > 1):
                self._cache.popitem(last=False)
        return image

    def develop(self, linear: np.ndarray) -> list[tuple[str, bytes]]:
        """Sensor (channel sensitivities, noise, exposure, ISO, aperture, saturation), then the
        image engine: (extension, bytes) of every file of the configured format, in row bands
        so that a full 18 MP frame needs little more than its own size."""
        height, width = linear.shape[:2]
        channels = 3 if (self.color or linear.ndim == 3) else 1
        shape = (height, width, channels) if channels == 3 else (height, width)
        development = Development(shape, self.image_format, self.profile, self.raw_format)
        exposure = self.exposure
        sensitivity = np.asarray(self.raw_format.sensitivity, np.float32)
        with self._lock:
            # this exposure's own shutter time: the APEX time plus the curtains' error
            exposure = replace(exposure, shutter_s=self.shutter_timing.actual(
                exposure.shutter_s, self._shutter_rng))
            for top in range(0, height, ENCODE_BAND_ROWS):
                band = linear[top:top + ENCODE_BAND_ROWS]
                if channels == 3 and band.ndim == 2:
                    band = np.repeat(band[..., None], 3, axis=2)
                scene = band * sensitivity if channels == 3 else band
                development.band(top, self.sensor.expose(scene, exposure, self._rng))
        return development.files(encode_samples, self.jpeg_quality)

    def encode(self, linear: np.ndarray) -> bytes:
        """The one file of a single-file format (`develop` for RAW+JPEG)."""
        (only,) = self.develop(linear)
        return only[1]

    @property
    def exposure(self) -> Exposure:
        """The configured f-number, ISO and shutter time."""
        return Exposure(self.aperture, self.iso, self.shutter_s)

    def _require_open(self) -> None:
        if not self._open:
            raise CameraError("simulated camera is not open (call open() first)")


def mock_led_levels(factory: Any, leds: Any) -> Callable[[], list[float]]:
    """The `led_levels` wiring of the simulation: each LED's drive level (1 = on), read from
    its gpiozero mock pin in ring order; `leds` is the config's [leds] section."""
    pins, on = list(leds.pins), 1 if leds.active_high else 0

    def levels() -> list[float]:
        return [float(factory.pin(pin).state == on) for pin in pins]

    return levels


def build_simulated_camera(config: Any, led_levels: Callable[[], Sequence[float]], *,
                           scene: str | Scene = "sphere", size: tuple[int, int] = (648, 432),
                           image_format: str | None = None, seed: int = 0,
                           rig: SimRig | None = None, **camera_kwargs: Any) -> SimulatedCamera:
    """The twin's camera for a loaded config (or None for the shipped defaults).

    The ring comes from `config.rig` and `config.leds.pins` (count), the scene sits at
    `config.rig.working_distance_mm`; the image format comes from
    `config.camera.image_format` unless given ("raw" is a Bayer DNG, "raw+jpeg" both files);
    the LEDs' intensity is `config.leds.intensity_cd`. `camera_kwargs` go to `SimulatedCamera`
    (exposure_s, latency_s, room_lux, ...).
    """
    if rig is None:
        if config is None:
            rig = SimRig.ring(seed=seed)
        else:
            rig = SimRig.for_config(config, seed=seed)
    if image_format is None:
        image_format = getattr(getattr(config, "camera", None), "image_format", "jpeg")
    model = CameraModel.canon_1200d().scaled(*size)
    distance = float(getattr(getattr(config, "rig", None), "working_distance_mm",
                             DEFAULT_WORKING_DISTANCE_MM))
    scene_obj = make_scene(scene, distance_mm=distance) if isinstance(scene, str) else scene
    return SimulatedCamera(scene_obj, rig, led_levels, model, image_format=image_format,
                           seed=seed, **camera_kwargs)


def parse_sensor_size(text: str) -> tuple[int, int]:
    """(width, height) from "WxH" (the --size option of run and capture)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size {text!r} is not WIDTHxHEIGHT, e.g. 648x432") from None
    if not (16 <= width <= 6000 and 16 <= height <= 4000):
        raise ValueError(f"--size {text!r} is out of range (16x16 to 6000x4000)")
    return width, height
