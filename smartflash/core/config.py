"""The one TOML configuration: shipped defaults, user overrides, validation on load.

Precedence: an explicit `--config PATH`, else `SMARTFLASH_CONFIG`, else
`/etc/smartflash/config.toml` when it exists; whatever file is chosen overrides the shipped
defaults key by key. Every problem is reported as one `ConfigError` naming the file, the key and
the fix, because a mistyped pin on a device with no screen but a 128x64 OLED is hard to debug.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, fields, is_dataclass
from importlib import resources
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from smartflash.core.documents import load_toml
from smartflash.core.errors import CoreError

SYSTEM_CONFIG = Path("/etc/smartflash/config.toml")
ENV_VAR = "SMARTFLASH_CONFIG"
I2C_PINS = (2, 3)   # BCM 2/3 are SDA/SCL with fixed pull-ups: the OLED's bus.
BCM_MAX = 27


class ConfigError(CoreError, ValueError):
    """A configuration file is unreadable or holds a bad value (the message says the fix)."""


@dataclass(frozen=True)
class LedConfig:
    pins: tuple[int, ...]
    active_high: bool
    settle_s: float
    intensity_cd: float
    pulse_max_s: float
    on_margin_s: float
    max_on_s: float
    max_simultaneous: int
    min_led_to_room: float
    part: str
    viewing_angle_deg: float


@dataclass(frozen=True)
class ButtonConfig:
    shutter_pin: int
    mode_pin: int
    hold_s: float
    bounce_s: float


@dataclass(frozen=True)
class OledConfig:
    driver: str
    i2c_port: int
    i2c_address: int
    rotate: int


@dataclass(frozen=True)
class CameraConfig:
    capture_target: str
    image_format: str
    shutter_speed: str
    iso: str
    aperture: str
    delete_after_download: bool
    capture_timeout_s: float


@dataclass(frozen=True)
class CaptureConfig:
    trigger: str
    xsync_pin: int
    release_pin: int
    burst_frame_rate: float
    sync_margin_s: float
    sync_jitter_s: float
    cross_polarised: bool
    mode: str
    frames_per_led: int
    fine_frames_per_led: int
    auto_exposure: str
    exposure_target: float


@dataclass(frozen=True)
class RigConfig:
    ring_radius_mm: float
    ring_offset_mm: float
    working_distance_mm: float


@dataclass(frozen=True)
class StorageConfig:
    data_root: str

    @property
    def root(self) -> Path:
        """`data_root` with `~` expanded."""
        return Path(self.data_root).expanduser()


@dataclass(frozen=True)
class SolveConfig:
    method: str
    near_method: str
    full_maps: bool
    preview_scale: int
    viewer: bool
    viewer_long_side_px: int
    stick_formats: bool


@dataclass(frozen=True)
class ExportConfig:
    delete_after_export: bool


@dataclass(frozen=True)
class BoardConfig:
    """The printed ChArUco board; the fields of pipeline.calibration.board.BoardSpec."""

    squares_x: int
    squares_y: int
    square_mm: float
    marker_mm: float
    dictionary: str
    legacy_pattern: bool
    window_squares_x: int
    window_squares_y: int
    mirror_thickness_mm: float
    mirror_index: float


@dataclass(frozen=True)
class CalibrationConfig:
    poses: int
    intrinsics_views: int
    led_radius_mm: float
    response_bracket: bool
    board: BoardConfig
    max_age_days: float = 90.0


@dataclass(frozen=True)
class BatteryConfig:
    """The battery's fuel gauge (rig.battery) and what the appliance does as it runs down."""

    chip: str
    i2c_port: int
    i2c_address: int
    cells: int
    shunt_ohm: float
    internal_ohm: float
    poll_s: float
    low_percent: float
    critical_percent: float


@dataclass(frozen=True)
class Config:
    leds: LedConfig
    buttons: ButtonConfig
    oled: OledConfig
    camera: CameraConfig
    capture: CaptureConfig
    rig: RigConfig
    storage: StorageConfig
    solve: SolveConfig
    export: ExportConfig
    calibration: CalibrationConfig
    battery: BatteryConfig
    source: str = "<defaults>"

    def to_dict(self) -> dict[str, Any]:
        """Plain values, as recorded in session manifests."""
        out: dict[str, Any] = {}
        for section in fields(self):
            if section.name == "source":
                continue
            out[section.name] = _plain(getattr(self, section.name))
        return out


def _plain(value: Any) -> Any:
    if is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
    return list(value) if isinstance(value, tuple) else value


# (minimum, maximum) for numbers, allowed values for strings; checked after the type.
_RANGES: dict[str, tuple[float, float]] = {
    "leds.settle_s": (0.0, 5.0), "leds.max_on_s": (0.1, 30.0), "leds.max_simultaneous": (1, 8),
    "leds.intensity_cd": (0.01, 100000.0), "leds.pulse_max_s": (0.01, 3600.0),
    "leds.on_margin_s": (0.0, 30.0), "leds.min_led_to_room": (0.0, 1000.0),
    "leds.viewing_angle_deg": (5.0, 170.0),
    "buttons.shutter_pin": (0, BCM_MAX), "buttons.mode_pin": (0, BCM_MAX),
    "buttons.hold_s": (0.3, 10.0), "buttons.bounce_s": (0.0, 1.0),
    "oled.i2c_port": (0, 10), "oled.i2c_address": (0x03, 0x77), "oled.rotate": (0, 3),
    "camera.capture_timeout_s": (0.5, 3600.0),
    "capture.xsync_pin": (0, BCM_MAX), "capture.release_pin": (-1, BCM_MAX),
    "capture.burst_frame_rate": (0.2, 30.0),
    "capture.sync_margin_s": (0.0, 1.0), "capture.sync_jitter_s": (0.0, 1.0),
    "capture.frames_per_led": (1, 16), "capture.fine_frames_per_led": (1, 16),
    "capture.exposure_target": (0.1, 0.95),
    "rig.ring_radius_mm": (1.0, 500.0), "rig.ring_offset_mm": (-200.0, 500.0),
    "rig.working_distance_mm": (20.0, 5000.0), "solve.viewer_long_side_px": (64, 8192),
    "calibration.poses": (2, 20), "calibration.led_radius_mm": (0.1, 20.0),
    "calibration.intrinsics_views": (6, 30),
    "calibration.board.squares_x": (3, 100), "calibration.board.squares_y": (3, 100),
    "calibration.board.square_mm": (1.0, 500.0), "calibration.board.marker_mm": (0.5, 500.0),
    "calibration.board.window_squares_x": (0, 98), "calibration.board.window_squares_y": (0, 98),
    "calibration.board.mirror_thickness_mm": (0.0, 50.0),
    "calibration.board.mirror_index": (1.0, 3.0),
    "battery.i2c_port": (0, 10), "battery.i2c_address": (0x03, 0x77), "battery.cells": (1, 8),
    "battery.shunt_ohm": (0.0001, 10.0), "battery.internal_ohm": (0.0, 1.0),
    "battery.poll_s": (0.5, 600.0), "battery.low_percent": (0.0, 100.0),
    "battery.critical_percent": (0.0, 100.0),
}
_CHOICES: dict[str, tuple[Any, ...]] = {
    "oled.driver": ("ssd1306", "sh1106"),
    "camera.capture_target": ("sdram", "card"),
    "camera.image_format": ("jpeg", "raw", "raw+jpeg"),
    "capture.trigger": ("auto", "single", "burst"),
    "capture.mode": ("fast", "full", "fine"),
    "capture.auto_exposure": ("off", "fine", "always", "calibration"),
    "solve.method": ("ls", "robust", "materials"),
    "solve.near_method": ("ls", "robust", "materials"),
    "solve.preview_scale": (1, 2, 4, 8),
    "battery.chip": ("none", "max17048", "ina219"),
}


def _default_text() -> str:
    return resources.files("smartflash.core").joinpath("default_config.toml").read_text("utf-8")


def _read_toml(path: Path) -> dict[str, Any]:
    return load_toml(path, ConfigError, what="config file")


def _merge(defaults: dict[str, Any], user: dict[str, Any], source: str,
           prefix: str = "") -> dict[str, Any]:
    """`defaults` overridden by `user`, key by key and table by table; unknown keys refused."""
    merged = dict(defaults)
    for key, value in user.items():
        name = f"{prefix}{key}"
        if key not in defaults:
            known = ", ".join(sorted(defaults))
            if prefix:
                raise ConfigError(f"{source}: unknown key {name}; keys of [{prefix[:-1]}] "
                                  f"are: {known}")
            raise ConfigError(f"{source}: unknown section [{name}]; known sections: {known}")
        if isinstance(defaults[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: '{name}' must be a table ([{name}])")
            merged[key] = _merge(defaults[key], value, source, f"{name}.")
        elif isinstance(value, dict):
            raise ConfigError(f"{source}: {name} must be a value, not a table")
        else:
            merged[key] = value
    return merged


def _coerce(value: Any, hint: Any, key: str, source: str) -> Any:
    """Check `value` against the dataclass type `hint`; ints are accepted for floats."""
    def wrong(expected: str) -> ConfigError:
        return ConfigError(f"{source}: {key} must be {expected}, got {value!r}")

    if get_origin(hint) is tuple:
        (item,) = {a for a in get_args(hint) if a is not Ellipsis}
        if not isinstance(value, list):
            raise wrong("a list")
        return tuple(_coerce(v, item, key, source) for v in value)
    if hint is bool:
        if not isinstance(value, bool):
            raise wrong("true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise wrong("a whole number")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise wrong("a number")
        return float(value)
    if not isinstance(value, str):
        raise wrong("a string in quotes")
    return value


def _check_value(key: str, value: Any, source: str) -> None:
    if key in _RANGES:
        low, high = _RANGES[key]
        items = value if isinstance(value, tuple) else (value,)
        for item in items:
            if not low <= item <= high:
                raise ConfigError(f"{source}: {key} = {value!r} is out of range; "
                                  f"use a value from {low} to {high}")
    if key in _CHOICES and value not in _CHOICES[key]:
        options = ", ".join(repr(c) for c in _CHOICES[key])
        raise ConfigError(f"{source}: {key} = {value!r} is not allowed; use one of {options}")


def _check_pins(config: Config, source: str) -> None:
    """No pin used twice, none on the I2C bus, every LED pin a real BCM number."""
    used: dict[int, str] = {}
    named = [(f"leds.pins[{i}]", pin) for i, pin in enumerate(config.leds.pins)]
    named += [("buttons.shutter_pin", config.buttons.shutter_pin),
              ("buttons.mode_pin", config.buttons.mode_pin),
              ("capture.xsync_pin", config.capture.xsync_pin)]
    if config.capture.release_pin >= 0:
        named.append(("capture.release_pin", config.capture.release_pin))
    if not config.leds.pins:
        raise ConfigError(f"{source}: leds.pins is empty; list the BCM pin of each LED")
    for key, pin in named:
        if not 0 <= pin <= BCM_MAX:
            raise ConfigError(f"{source}: {key} = {pin} is not a BCM GPIO (0-{BCM_MAX})")
        if pin in I2C_PINS:
            raise ConfigError(f"{source}: {key} = {pin} clashes with I2C (BCM 2/3 drive the "
                              "OLED); move it to a free pin such as BCM 24, 25 or 26")
        if pin in used:
            raise ConfigError(f"{source}: {key} = {pin} is already used by {used[pin]}; "
                              "give every LED and button its own pin")
        used[pin] = key


def _section(cls: type, table: dict[str, Any], prefix: str, source: str) -> Any:
    """Instantiate dataclass `cls` from `table`, checking each value (nested tables too)."""
    values = {}
    for name, hint in get_type_hints(cls).items():
        key = f"{prefix}{name}"
        if is_dataclass(hint):
            values[name] = _section(hint, table[name], f"{key}.", source)
            continue
        value = _coerce(table[name], hint, key, source)
        _check_value(key, value, source)
        values[name] = value
    return cls(**values)


def _build(merged: dict[str, Any], source: str) -> Config:
    sections = {name: _section(hint, merged[name], f"{name}.", source)
                for name, hint in get_type_hints(Config).items() if name != "source"}
    config = Config(**sections, source=source)
    _check_pins(config, source)
    _check_battery(config, source)
    return config


def _check_battery(config: Config, source: str) -> None:
    """The critical level below the low one; the gauge not at the OLED's I2C address."""
    battery = config.battery
    if battery.critical_percent >= battery.low_percent:
        raise ConfigError(f"{source}: battery.critical_percent = {battery.critical_percent:g} "
                          f"must be below battery.low_percent = {battery.low_percent:g}")
    if (battery.chip != "none" and battery.i2c_port == config.oled.i2c_port
            and battery.i2c_address == config.oled.i2c_address):
        raise ConfigError(f"{source}: battery.i2c_address = {battery.i2c_address:#04x} is the "
                          "OLED's address; MAX17048 gauges answer at 0x36, INA219s at 0x40-0x4F")


def config_path(explicit: str | os.PathLike[str] | None = None) -> Path | None:
    """The file that overrides the defaults, by precedence; None means defaults only."""
    if explicit:
        return Path(explicit)
    if os.environ.get(ENV_VAR):
        return Path(os.environ[ENV_VAR])
    return SYSTEM_CONFIG if SYSTEM_CONFIG.is_file() else None


def load_config(path: str | os.PathLike[str] | None = None) -> Config:
    """Load and validate the configuration (see module docstring for precedence)."""
    defaults = tomllib.loads(_default_text())
    chosen = config_path(path)
    if chosen is None:
        return _build(defaults, "<defaults>")
    source = str(chosen)
    return _build(_merge(defaults, _read_toml(chosen), source), source)


def default_config_text() -> str:
    """The documented default file, for `smartflash config --defaults` and the docs."""
    return _default_text()
