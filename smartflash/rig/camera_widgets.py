"""Settings applied to a camera's config tree as python-gphoto2 shows it, by widget type.

python-gphoto2 hands out libgphoto2's widgets (gphoto2-widget.h): RADIO and MENU carry a list
of choices, RANGE a number between Bottom and Top (Sony's `f-number`: 0 .. 655.35 in steps
of 0.01), TEXT a string (Sony's "300/10" shutter), TOGGLE an int; any may be read-only. A
widget accepts any string locally (`set_value`), a wrong Python type raises TypeError (a str
for a RANGE), and only the camera refuses a value it does not offer, at `set_single_config`
(GP_ERROR_BAD_PARAMETERS, -2). So each value is chosen from the widget's own offer first, a
RANGE is set by number, and a refusal or an unusable offer comes back as one line naming the
setting: a warning where photometry can live with the camera's own value (ISO, aperture, the
capture target), a `CameraSettingError` saying what to do on the camera where it cannot (no
fine JPEG, no manual exposure, auto white balance, autofocus).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from smartflash.core.exposure import parse_seconds
from smartflash.rig import camera_choices as cc
from smartflash.rig.camera_api import CameraError, CameraSettingError

log = logging.getLogger(__name__)

GP_ERROR_BAD_PARAMETERS = -2
GP_ERROR_NOT_SUPPORTED = -6
_REFUSED = (GP_ERROR_NOT_SUPPORTED, GP_ERROR_BAD_PARAMETERS)

Send = Callable[[str, Any], None]   # set_single_config(name, widget) through the adapter's _call

LOCALE_HINT = (" (are the labels in another language? the adapter reads libgphoto2's English "
               "ones: run it with LC_ALL=C, as the smartflash service does)")
MF_HOW = ("switch the lens to MF (the AF/MF switch on the lens barrel; a lens without one: "
          "the camera's focus-mode menu -> MF)")
DRIVE_HOW = "set continuous drive on the camera (its drive-mode button) for the fast cycle"


@dataclass(frozen=True)
class Setting:
    field: str                                    # CameraSettings attribute
    label: str                                    # for messages
    names: tuple[str, ...]                        # widget names, first found wins
    match: Callable[[str, Sequence[str]], str | None]
    number: Callable[[str], float | None]         # the value for a RANGE widget


SETTINGS = (
    Setting("capture_target", "capture target", ("capturetarget",), cc.match_capture_target,
            lambda _: None),
    Setting("image_format", "image format", ("imageformat", "imagequality"),
            cc.match_image_format, lambda _: None),
    Setting("shutter_speed", "shutter speed", ("shutterspeed", "shutterspeed2"),
            cc.match_shutter_speed, parse_seconds),
    Setting("iso", "ISO", ("iso", "isospeed"), cc.match_iso, cc.aperture_number),
    Setting("aperture", "aperture", ("aperture", "f-number", "fnumber"), cc.match_aperture,
            cc.aperture_number),
)
BY_FIELD = {s.field: s for s in SETTINGS}
WHITE_BALANCE_WIDGETS = ("whitebalance",)
FOCUS_WIDGETS = ("focusmode", "focusmode2")
NIKON_AF_WIDGET = "autofocus"                     # Nikon: On/Off, AF before each capture
DRIVE_WIDGETS = ("drivemode", "capturemode")


def find_widget(gp: Any, config: Any, names: Sequence[str]) -> tuple[str, Any] | None:
    """The first of `names` the tree has (python-gphoto2 raises GPhoto2Error for a missing
    child)."""
    for name in names:
        try:
            return name, config.get_child_by_name(name)
        except gp.GPhoto2Error:
            continue
    return None


def current_value(gp: Any, config: Any, names: Sequence[str]) -> str | None:
    found = find_widget(gp, config, names)
    return None if found is None else str(found[1].get_value())


def value_by_label(config: Any, text: str) -> str | None:
    """The value of the first widget (depth first) whose label contains `text`."""
    wanted = text.lower()
    stack = [config]
    while stack:
        widget = stack.pop(0)
        children = [widget.get_child(i) for i in range(widget.count_children())]
        if not children and wanted in str(widget.get_label()).lower():
            return str(widget.get_value())
        stack[:0] = children
    return None


def choices_of(gp: Any, widget: Any) -> list[str]:
    """A RADIO or MENU widget's choices ([] for other types)."""
    if widget.get_type() not in (gp.GP_WIDGET_RADIO, gp.GP_WIDGET_MENU):
        return []
    return [str(c) for c in widget.get_choices()]


def _set(setting_label: str, name: str, widget: Any, value: Any, send: Send,
         current: str) -> str | None:
    """Set locally (a wrong type is our error, named), then on the camera; its refusal is a
    warning."""
    try:
        widget.set_value(value)
    except (TypeError, ValueError) as err:
        raise CameraSettingError(f"camera's {setting_label} ({name}) takes no {value!r}: "
                                 f"{err}") from err
    try:
        send(name, widget)
    except CameraError as err:
        cause = err.__cause__
        if getattr(cause, "code", None) in _REFUSED:
            return f"camera refused {setting_label} {value!r}: keeps {current!r} ({cause})"
        raise
    log.info("camera %s: %s", setting_label, value)
    return None


def _shutter_error(name: str, offered: Sequence[str]) -> CameraSettingError:
    shown = ", ".join(offered[:6]) or "nothing"
    return CameraSettingError(
        f"camera's shutter speed ({name}) offers no timed speed ({shown}): it is not in "
        "manual exposure: set the mode dial to M", oled="Set camera dial to M")


def _format_error(value: str, choices: Sequence[str], why: str) -> CameraSettingError:
    hint = {"jpeg": "the finest large JPEG (Large Fine JPEG, JPEG Fine, Extra Fine)",
            "raw": "RAW", "raw+jpeg": "RAW + the finest JPEG"}.get(value, value)
    understood = all(cc.read_format(c).kind or c.lower().startswith("unknown value")
                     for c in choices)
    return CameraSettingError(
        f"camera's image format for {value!r}: {why} ({', '.join(choices) or 'no choices'}): "
        f"set the image quality to {hint} on the camera, or change camera.image_format"
        + ("" if understood else LOCALE_HINT), oled="Set image quality on camera")


def apply_setting(gp: Any, config: Any, setting: Setting, value: str, send: Send) -> str | None:
    """Apply `value`; None when applied (or already so), else the warning."""
    found = find_widget(gp, config, setting.names)
    if found is None:
        return (f"camera has no {setting.label} setting ({' / '.join(setting.names)}): "
                f"{value!r} not applied, the camera keeps its own")
    name, widget = found
    kind = widget.get_type()
    current = str(widget.get_value())
    choice: Any
    if kind in (gp.GP_WIDGET_RADIO, gp.GP_WIDGET_MENU):
        choices = choices_of(gp, widget)
        if setting.field == "shutter_speed" and choices and not cc.timed(choices):
            raise _shutter_error(name, choices)
        if setting.field == "image_format":
            return _apply_format(name, widget, value, choices, current, send)
        if not choices:          # a list the camera does not give (Sony A7S): it checks
            choice = value
        else:
            choice = setting.match(value, choices)
            if choice is None:
                return (f"{setting.label} {value!r} is not among the camera's choices "
                        f"({', '.join(choices)}): keeps {current!r}")
    elif kind == gp.GP_WIDGET_RANGE:
        number = setting.number(value)
        low, high, _step = widget.get_range()
        if number is None or not low <= number <= high:
            return (f"{setting.label} {value!r} is outside the camera's range {low:g} .. "
                    f"{high:g}: keeps {current!r}")
        choice = float(number)
        if _same_number(current, choice):
            return None
    elif kind == gp.GP_WIDGET_TEXT:
        choice = value
    else:
        return f"camera's {setting.label} ({name}) is not a setting it lets us choose: keeps " \
               f"{current!r}"
    if str(choice) == current:
        return None
    if widget.get_readonly():
        if setting.field == "shutter_speed" and parse_seconds(current) is None:
            raise _shutter_error(name, [current])
        return f"camera's {setting.label} is read-only: keeps {current!r}, not {value!r}"
    return _set(setting.label, name, widget, choice, send, current)


def _same_number(text: str, number: float) -> bool:
    try:
        return abs(float(text) - number) <= 1e-6 * max(1.0, abs(number))
    except ValueError:
        return False


def _apply_format(name: str, widget: Any, value: str, choices: list[str], current: str,
                  send: Send) -> str | None:
    """The image format: the best choice of its kind, or an error saying what to set."""
    wanted = value.strip().lower().replace(" ", "")
    ranked = cc.rank_formats(wanted, choices)
    choice = cc.match_image_format(value, choices) if not ranked else ranked[0]
    if choice is None:
        raise _format_error(wanted, choices, "the camera offers none of that kind")
    shortfall = cc.format_shortfall(wanted, choice)
    if shortfall:
        raise _format_error(wanted, choices, shortfall)
    if choice == current:
        return None
    if widget.get_readonly():
        raise _format_error(wanted, [current], f"it is read-only at {current!r}")
    warning = _set("image format", name, widget, choice, send, current)
    if warning:
        raise _format_error(wanted, choices, f"the camera refused {choice!r}")
    return None


def fix_white_balance(gp: Any, config: Any, wanted: str, send: Send) -> str | None:
    """A fixed white balance: an Auto one set to `wanted` ("daylight": the Daylight preset);
    a fixed one kept. A warning when the camera does not report it; CameraSettingError when it
    is Auto and cannot be fixed over USB (auto white balance changes the colour gains from
    frame to frame, photometry needs one set of gains)."""
    found = find_widget(gp, config, WHITE_BALANCE_WIDGETS)
    ptp = found is None
    if ptp:
        found = find_widget(gp, config, (cc.PTP_WHITE_BALANCE_WIDGET,))
    if found is None:
        return ("the camera reports no white balance over USB: set it to Daylight on the "
                "camera (auto white balance changes the colour gains from frame to frame)")
    name, widget = found
    current = str(widget.get_value())
    auto = cc.ptp_white_balance_auto(current) if ptp else cc.is_auto_white_balance(current)
    if not auto:
        log.info("camera white balance: %s (fixed)", current)
        return None
    choices = choices_of(gp, widget)
    if ptp:
        target = cc.PTP_DAYLIGHT if cc.PTP_DAYLIGHT in choices else None
    elif wanted.strip().lower() == "daylight":
        target = cc.match_daylight(choices)
    else:
        target = next((c for c in choices if c.lower() == wanted.strip().lower()), None)

    def refused(how: str) -> CameraSettingError:
        return CameraSettingError(
            f"camera's white balance ({name}) is {current!r}, which changes the colour gains "
            f"from frame to frame, and {how}: set it to Daylight on the camera",
            oled="Set white balance to Daylight")

    if widget.get_readonly():
        raise refused("it is read-only over USB")
    if target is None:
        raise refused("the camera offers no Daylight preset over USB")
    if _set("white balance", name, widget, target, send, current) is not None:
        raise refused(f"the camera refused {target!r}")
    return None


def check_focus(gp: Any, config: Any, send: Send) -> str | None:
    """Manual focus: where the camera reports its focus mode, autofocus is set to manual over
    USB or refused (CameraSettingError: "switch the lens to MF"); a warning where it reports
    none it can be read from. Nikon's `autofocus` (AF before each capture) is switched off
    where offered."""
    af = find_widget(gp, config, (NIKON_AF_WIDGET,))
    if af is not None and af[1].get_type() == gp.GP_WIDGET_RADIO and not af[1].get_readonly():
        value = str(af[1].get_value())
        off = next((c for c in choices_of(gp, af[1]) if c.strip().lower() == "off"), None)
        if value.strip().lower() == "on" and off is not None:
            warning = _set("autofocus", af[0], af[1], off, send, value)
            if warning:
                log.warning("%s", warning)
    for name in (*FOCUS_WIDGETS, cc.PTP_FOCUS_WIDGET):
        found = find_widget(gp, config, (name,))
        if found is None:
            continue
        widget = found[1]
        current = str(widget.get_value())
        ptp = name == cc.PTP_FOCUS_WIDGET
        kind = cc.ptp_focus_kind(current) if ptp else cc.focus_kind(current)
        if kind == "manual":
            log.info("camera focus mode: %s", current)
            return None
        if kind is None:
            continue
        offered = choices_of(gp, widget)
        manual = ("1" if "1" in offered else None) if ptp else cc.match_manual_focus(offered)
        if manual is not None and not widget.get_readonly() and \
                _set("focus mode", name, widget, manual, send, current) is None:
            return None
        raise CameraSettingError(
            f"camera's focus mode ({name}) is {current!r}: autofocus refocuses between "
            f"frames and breaks their pixel registration: {MF_HOW}",
            oled="Camera in AF: switch lens to MF")
    return (f"the camera does not report its focus mode over USB ({' / '.join(FOCUS_WIDGETS)}"
            f" / {cc.PTP_FOCUS_WIDGET}): make sure it focuses manually: {MF_HOW}")


def drive_state(gp: Any, config: Any) -> tuple[str, str | None]:
    """("continuous" | "settable" | "single" | "unknown", the drive mode now) for a burst:
    continuous now, settable to continuous over USB, neither (an entry-level EOS lists
    `Current: Single / Choice: 0 Single`: the drive mode is set on the camera's own button),
    or no drive widget."""
    found = find_widget(gp, config, DRIVE_WIDGETS)
    if found is None:
        return "unknown", None
    widget = found[1]
    current = str(widget.get_value())
    if cc.is_continuous(current):
        return "continuous", current
    if not widget.get_readonly() and cc.match_continuous(choices_of(gp, widget)) is not None:
        return "settable", current
    return "single", current
