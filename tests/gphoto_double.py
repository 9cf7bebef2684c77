"""A stand-in for the python-gphoto2 module, its camera built from a real `--list-all-config` dump.

The dumps in tests/data/camera_dumps/ are excerpts of `gphoto2 --list-all-config` output quoted
in public threads (each file's header names its source). `parse_dump` reads one into widgets;
`GPhotoDouble(dump)` is passed to `GPhotoCamera(gphoto=...)` in place of the module.

Behaviour follows python-gphoto2 2.6 over libgphoto2 2.5 (gphoto2-widget.h, gphoto2-result.h):
- `get_config()` returns a fresh copy of the camera's tree: a value set on a widget stays local
  until `set_single_config`/`set_config`;
- `set_value` accepts any str on TEXT, RADIO and MENU widgets (no check against the choices), a
  number on RANGE, an int on TOGGLE; a wrong Python type raises TypeError, as SWIG does;
- the camera refuses a value it does not offer when the widget is sent (GPhoto2Error -2): a
  RADIO/MENU value outside its choices (a RADIO with no choices, as the Sony A7S's shutter,
  takes what it is sent), a RANGE value outside Bottom..Top, any change to a read-only widget;
- `get_child_by_name` of a missing widget raises GPhoto2Error -2.
The shooting is the double's own model, not from the dumps: each exposure makes the files
its image format names (RAW first), named `capt0000.cr2`, `capt0001.jpg` in camera memory and
`IMG_0001.CR2` on the card; "Press Full" on `eosremoterelease` or `press_shutter()` (the
wired release) shoots `burst_frames` frames in a continuous drive mode and one otherwise.
"""

from __future__ import annotations

import copy
import re
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

DUMPS = Path(__file__).parent / "data" / "camera_dumps"

# python-gphoto2 constants (gphoto2-widget.h, gphoto2-camera.h, gphoto2-file.h)
GP_WIDGET_WINDOW, GP_WIDGET_SECTION, GP_WIDGET_TEXT, GP_WIDGET_RANGE = 0, 1, 2, 3
GP_WIDGET_TOGGLE, GP_WIDGET_RADIO, GP_WIDGET_MENU, GP_WIDGET_BUTTON, GP_WIDGET_DATE = (
    4, 5, 6, 7, 8)
GP_EVENT_UNKNOWN, GP_EVENT_TIMEOUT, GP_EVENT_FILE_ADDED, GP_EVENT_FOLDER_ADDED = 0, 1, 2, 3
GP_EVENT_CAPTURE_COMPLETE = 4
GP_CAPTURE_IMAGE = 0
GP_FILE_TYPE_NORMAL = 1
GP_VERSION_SHORT = 0
GP_ERROR_BAD_PARAMETERS = -2
_TYPES = {"TEXT": GP_WIDGET_TEXT, "RANGE": GP_WIDGET_RANGE, "TOGGLE": GP_WIDGET_TOGGLE,
          "RADIO": GP_WIDGET_RADIO, "MENU": GP_WIDGET_MENU, "DATE": GP_WIDGET_DATE,
          "BUTTON": GP_WIDGET_BUTTON}


class GPhoto2Error(Exception):
    """python-gphoto2's exception: `code` (libgphoto2 result) and `string`."""

    def __init__(self, code: int) -> None:
        self.code = code
        self.string = {-2: "Bad parameters", -6: "Unsupported operation"}.get(code, "Error")
        super().__init__(f"[{code}] {self.string}")


class Widget:
    """A CameraWidget: name, label, type, read-only flag, value, choices or range, children."""

    def __init__(self, name: str, label: str, kind: int, value: Any = None, *,
                 readonly: bool = False, choices: list[str] | None = None,
                 limits: tuple[float, float, float] | None = None) -> None:
        self.name, self.label, self.kind, self.value = name, label, kind, value
        self.readonly, self.choices, self.limits = readonly, list(choices or []), limits
        self.children: list[Widget] = []

    def get_name(self) -> str:
        return self.name

    def get_label(self) -> str:
        return self.label

    def get_type(self) -> int:
        return self.kind

    def get_readonly(self) -> int:
        return int(self.readonly)

    def get_value(self) -> Any:
        return self.value

    def set_value(self, value: Any) -> None:
        if self.kind in (GP_WIDGET_TEXT, GP_WIDGET_RADIO, GP_WIDGET_MENU):
            if not isinstance(value, str):
                raise TypeError(f"in method 'CameraWidget_set_value', argument 2 of type "
                                f"'char const *' (got {type(value).__name__})")
        elif self.kind == GP_WIDGET_RANGE:
            if isinstance(value, str) or not isinstance(value, int | float):
                raise TypeError("in method 'CameraWidget_set_value', argument 2 of type "
                                f"'float' (got {type(value).__name__})")
            value = float(value)
        elif self.kind in (GP_WIDGET_TOGGLE, GP_WIDGET_DATE):
            if not isinstance(value, int):
                raise TypeError("in method 'CameraWidget_set_value', argument 2 of type 'int'")
        self.value = value

    def get_choices(self) -> Any:
        return iter(list(self.choices))

    def count_choices(self) -> int:
        return len(self.choices)

    def get_choice(self, index: int) -> str:
        return self.choices[index]

    def get_range(self) -> tuple[float, float, float]:
        if self.limits is None:
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        return self.limits

    def count_children(self) -> int:
        return len(self.children)

    def get_child(self, index: int) -> Widget:
        return self.children[index]

    def get_children(self) -> Any:
        return iter(list(self.children))

    def walk(self) -> Any:
        yield self
        for child in self.children:
            yield from child.walk()

    def get_child_by_name(self, name: str) -> Widget:
        found = next((w for w in self.walk() if w is not self and w.name == name), None)
        if found is None:
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        return found

    def get_child_by_label(self, label: str) -> Widget:
        found = next((w for w in self.walk() if w is not self and w.label == label), None)
        if found is None:
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        return found


@dataclass
class Dump:
    """A parsed dump: its source and camera lines and the config tree."""

    source: str
    camera: str
    tree: Widget


def _number(text: str) -> float:
    return float(text.strip().replace(",", "."))


def parse_dump(text: str) -> Dump:
    """The widget tree of `gphoto2 --list-all-config` output (blocks of a path line, then
    Label / Readonly / Type / Current / Choice / Bottom / Top / Step, then END)."""
    source = camera = ""
    root = Widget("main", "Camera and Driver Configuration", GP_WIDGET_WINDOW)
    sections: dict[str, Widget] = {}
    block: dict[str, Any] | None = None

    def finish() -> None:
        nonlocal block
        if block is None:
            return
        kind = _TYPES[block["type"]]
        value: Any = block.get("current", "")
        limits = None
        if kind == GP_WIDGET_RANGE:
            limits = (_number(block["bottom"]), _number(block["top"]), _number(block["step"]))
            value = _number(value or "0")
        elif kind in (GP_WIDGET_TOGGLE, GP_WIDGET_DATE):
            value = int(value or 0)
        parts = block["path"].strip("/").split("/")
        section_name = parts[-2] if len(parts) > 2 else "main"
        section = sections.get(section_name)
        if section is None:
            section = sections[section_name] = Widget(section_name, section_name,
                                                      GP_WIDGET_SECTION)
            root.children.append(section)
        section.children.append(Widget(parts[-1], block.get("label", parts[-1]), kind, value,
                                       readonly=block.get("readonly") == "1",
                                       choices=block["choices"], limits=limits))
        block = None

    for line in text.splitlines():
        if line.startswith("# source:"):
            source = line.removeprefix("# source:").strip()
            continue
        if line.startswith("# camera:"):
            camera = line.removeprefix("# camera:").strip()
            continue
        if line.startswith("#") or not line.strip():
            continue
        if line.startswith("/"):
            finish()
            block = {"path": line.strip(), "choices": []}
            continue
        if line.strip() == "END":
            finish()
            continue
        if block is None:
            raise ValueError(f"dump line outside a widget block: {line!r}")
        key, _, rest = line.partition(":")
        key = key.strip().lower()
        rest = rest[1:] if rest.startswith(" ") else rest
        if key == "choice":
            block["choices"].append(re.sub(r"^\s*\d+ ", "", rest, count=1))
        else:
            block[key] = rest.rstrip()
    finish()
    if not source:
        raise ValueError("dump has no '# source:' header line")
    return Dump(source, camera, root)


def load_dump(name: str) -> Dump:
    return parse_dump((DUMPS / name).read_text("utf-8"))


def dump_names() -> list[str]:
    return sorted(p.name for p in DUMPS.glob("*.txt"))


@dataclass
class FilePath:
    """What libgphoto2's CameraFilePath carries."""

    folder: str
    name: str


@dataclass
class DoubleCamera:
    """gp.Camera over one dump's tree: config round trips, refusals, captures, bursts."""

    dump: Dump
    burst_frames: int = 3
    events: list[tuple[int, Any]] = field(default_factory=list)
    files: dict[str, bytes] = field(default_factory=dict)
    sent: list[tuple[str, Any]] = field(default_factory=list)
    deleted: list[str] = field(default_factory=list)
    counter: int = 0
    opened: bool = False
    shots: int = 0

    # -- session
    def init(self) -> None:
        self.opened = True

    def exit(self) -> None:
        self.opened = False

    def get_abilities(self) -> Any:
        return types.SimpleNamespace(model=self.dump.camera or "double")

    def get_port_info(self) -> Any:
        return types.SimpleNamespace(get_path=lambda: "usb:001,002")

    # -- config
    def get_config(self) -> Widget:
        return copy.deepcopy(self.dump.tree)

    def _accept(self, widget: Widget) -> None:
        mine = self.dump.tree.get_child_by_name(widget.name)
        if widget.value == mine.value:
            return
        if mine.readonly:
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        if mine.kind in (GP_WIDGET_RADIO, GP_WIDGET_MENU) and mine.choices and \
                widget.value not in mine.choices:
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        if mine.kind == GP_WIDGET_RANGE and mine.limits is not None and \
                not mine.limits[0] <= widget.value <= mine.limits[1]:
            raise GPhoto2Error(GP_ERROR_BAD_PARAMETERS)
        mine.value = widget.value
        self.sent.append((widget.name, widget.value))
        if widget.name == "eosremoterelease" and widget.value == "Press Full":
            self.press_shutter()

    def set_single_config(self, name: str, widget: Widget) -> None:
        self._accept(widget)

    def set_config(self, window: Widget) -> None:
        for widget in window.walk():
            if widget.kind not in (GP_WIDGET_WINDOW, GP_WIDGET_SECTION):
                self._accept(widget)

    def value(self, name: str) -> Any:
        return self.dump.tree.get_child_by_name(name).value

    # -- shooting
    def _current(self, names: tuple[str, ...]) -> str | None:
        for name in names:
            try:
                return str(self.dump.tree.get_child_by_name(name).value)
            except GPhoto2Error:
                continue
        return None

    def _exposure_files(self) -> list[FilePath]:
        fmt = (self._current(("imageformat", "imagequality")) or "jpeg").lower()
        raw = bool(re.search(r"raw|nef|crudo", fmt))
        jpeg = bool(re.search(r"jpe?g|fine|fina|normal|basic|standard|común", fmt)) or not raw
        maker = self.dump.camera.lower()
        raw_ext = "nef" if "nikon" in maker else "arw" if "sony" in maker else "cr2"
        card = "card" in (self._current(("capturetarget",)) or "").lower()
        self.shots += 1
        out = []
        for ext in ([raw_ext] if raw else []) + (["jpg"] if jpeg else []):
            if card:
                folder = "/store_00020001/DCIM/100CANON"
                name = f"IMG_{self.shots:04d}.{ext.upper()}"
            else:
                folder, name = "/", f"capt{self.counter:04d}.{ext}"
                self.counter += 1
            self.files[name] = f"{name} of shot {self.shots}".encode()
            out.append(FilePath(folder, name))
        return out

    def _shoot(self) -> None:
        files = self._exposure_files()
        self.events.extend((GP_EVENT_FILE_ADDED, f) for f in files)
        if not any("store_" in f.folder for f in files):
            self.events.append((GP_EVENT_CAPTURE_COMPLETE, None))

    def trigger_capture(self) -> None:
        self._shoot()

    def capture(self, kind: int) -> FilePath:
        self._shoot()
        first = self.events.pop(0)
        return first[1]

    def press_shutter(self) -> None:
        """The release held down: a burst in continuous drive, one frame otherwise."""
        drive = (self._current(("drivemode", "capturemode")) or "").lower()
        continuous = bool(re.search(r"continu|burst", drive)) and "timer" not in drive
        for _ in range(self.burst_frames if continuous else 1):
            self.events.extend((GP_EVENT_FILE_ADDED, f) for f in self._exposure_files())

    def wait_for_event(self, timeout_ms: int) -> tuple[int, Any]:
        if self.events:
            return self.events.pop(0)
        return GP_EVENT_TIMEOUT, None

    def file_get(self, folder: str, name: str, kind: int) -> Any:
        if name not in self.files:
            raise GPhoto2Error(-108)
        data = self.files[name]
        return types.SimpleNamespace(get_data_and_size=lambda: data)

    def file_delete(self, folder: str, name: str) -> None:
        if name not in self.files:
            raise GPhoto2Error(-108)
        del self.files[name]
        self.deleted.append(name)


class GPhotoDouble(types.SimpleNamespace):
    """The python-gphoto2 module's names that the adapter uses, over one DoubleCamera."""

    def __init__(self, dump: Dump | str, **camera: Any) -> None:
        parsed = load_dump(dump) if isinstance(dump, str) else dump
        cam = DoubleCamera(parsed, **camera)
        super().__init__(
            camera=cam, Camera=lambda: cam, GPhoto2Error=GPhoto2Error,
            gp_library_version=lambda _kind: ["2.5.34 (double)"],
            **{k: v for k, v in globals().items() if k.startswith("GP_")})


class WiredReleaseDouble:
    """The wired remote release across the camera's socket: pressing it holds the shutter."""

    def __init__(self, camera: DoubleCamera) -> None:
        self.camera, self.pressed, self.presses = camera, False, 0

    def press(self) -> None:
        self.pressed, self.presses = True, self.presses + 1
        self.camera.press_shutter()

    def let_go(self) -> None:
        self.pressed = False
