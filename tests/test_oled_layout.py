"""Every OLED page laid out with the longest values it can show: no glyph leaves the 128x64
screen, no field loses words, no line ends in a cut mark, and what does not fit the rows ends
in the "more" marker (and is all there on the next parts)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import numpy as np
import pytest

import smartflash
from smartflash.appliance import layout, pages
from smartflash.appliance.messages import BUSY, describe, plain_progress
from smartflash.appliance.states import ALL_STATES
from smartflash.core.errors import SmartFlashError

LONG_PATH = ("/var/lib/smartflash/data/calibration-sessions/calib-20261225-235959/"
             "pose-11-retake12/ambient.jpg")
LONG_PROBLEM = ("board not found (0 usable corners, need 6): keep the whole board in view, "
                "sharp and evenly lit, then take pose 12 again")
BATTERY = ("100%", "BAT?", "5%")


def error_classes() -> list[type[SmartFlashError]]:
    """Every SmartFlashError subclass of the package (its modules imported first)."""
    for module in pkgutil.walk_packages(smartflash.__path__, "smartflash."):
        if not module.name.endswith("__main__"):
            importlib.import_module(module.name)
    found, todo = set(), [SmartFlashError]
    while todo:
        for sub in todo.pop().__subclasses__():
            if sub not in found:
                found.add(sub)
                todo.append(sub)
    return sorted(found, key=lambda c: (c.__module__, c.__name__))


def build(cls: type[SmartFlashError]) -> SmartFlashError:
    """`cls` raised with the longest message a file and a problem make, whatever extra
    arguments its constructor takes."""
    message = f"{LONG_PATH}: {LONG_PROBLEM}"
    params = list(inspect.signature(cls.__init__).parameters.values())[2:]
    extra = {}
    for param in params:
        if param.kind is param.KEYWORD_ONLY or param.default is not param.empty:
            continue
        hint = str(param.annotation)
        extra[param.name] = (["Board not found:", "move it closer"] if "list[str]" in hint
                             else 12 if "int" in hint and "list" not in hint else
                             [0, 3, 11] if "list" in hint else object())
    return cls(message, **extra)


def check(page: pages.Page) -> None:
    for x0, y0, x1, y1 in page.drawn:
        assert 0 <= x0 and 0 <= y0 and x1 <= pages.WIDTH and y1 <= pages.HEIGHT, (
            page.lines, (x0, y0, x1, y1))
    assert not page.cut, page.lines
    assert not any(line.rstrip().endswith("~") for line in page.lines), page.lines


def every_way(page: pages.Page) -> list[pages.Page]:
    """The page as drawn: bare, under each battery label and with the longest busy hint."""
    hint = max([*BUSY.values(), *(s.hint or "" for s in ALL_STATES)], key=len)
    return [page, *(pages.with_battery(page, label) for label in BATTERY),
            pages.with_toast(pages.with_battery(page, "100%"), hint)]


def squeeze(text: str) -> str:
    return "".join(layout.ascii_text(text).split())


@pytest.mark.parametrize("cls", error_classes(), ids=lambda c: c.__name__)
def test_every_error_message_is_shown_whole_over_its_parts(cls):
    message, action = describe(build(cls))
    first = pages.error_page(message, action)
    shown = []
    for part in range(first.parts):
        page = pages.error_page(message, action, part)
        for drawn in every_way(page):
            check(drawn)
        body = page.lines[1:]
        more = layout.MORE in body
        assert more == (part < first.parts - 1)       # the marker exactly where text follows
        pinned = layout.wrap([action], pages.ACTION_ROWS).lines if layout.text_width(
            action) <= 2 * pages.TEXT_W else []
        if pinned and not layout.wrap([action], pages.ACTION_ROWS).more:
            assert body[-len(pinned):] == pinned      # what to do, on every part
            body = body[:-len(pinned)]
        shown += [line for line in body if line and line != layout.MORE]
    text = squeeze(" ".join(shown))
    whole = [squeeze(message), squeeze(layout.abbreviate(message))]
    assert any(text.startswith(w) for w in whole), (text, whole)
    assert squeeze(action) in squeeze(" ".join(pages.error_page(message, action, 0).lines +
                                               shown)) or squeeze(
        layout.abbreviate(action)) in text


def test_a_long_calibration_name_is_readable_in_full():
    page = pages.text_page("CALIBRATED", ["Saved calib-20261225-235959-retake12.json"])
    check(page)
    assert squeeze("".join(page.lines[1:])) == "Savedcalib-20261225-235959-retake12.json"
    assert page.lines[1] == "Saved calib-20261225-"        # broken after a hyphen


def sphere(h: int = 40, w: int = 60) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    u, v = (x - w / 2) / (h / 2.2), -(y - h / 2) / (h / 2.2)
    inside = u * u + v * v < 1
    normal = np.zeros((h, w, 3), np.float32)
    normal[inside] = np.stack([u, v, np.sqrt(np.clip(1 - u * u - v * v, 0, 1))], -1)[inside]
    return normal


def longest_pages() -> list[pages.Page]:
    """Each page function with the longest values its callers hand it."""
    out = [pages.ready_page(pages.ReadyInfo(86400 * 999, 9999, 9999, 999_900_000_000,
                                            "in use by app", True, gains_measured=False),
                            "fine"),
           pages.ready_page(pages.ReadyInfo(None, 0, 0, None, "not connected", False))]
    out += [pages.mode_page(mode) for mode in ("fast", "full", "fine")]
    for title in ("CAPTURING", "SOLVING", "LENS VIEW", "LENS", "CALIBRATING",
                  "CALIBRATING GAINS", "LOCATING LEDS", "EXPORTING"):
        out.append(pages.progress_page(title, 0.99, [
            "pose 12/12 frame 9/9", plain_progress("near pass 17: distance 301.2 mm"),
            "cal 1/4000 s"]))
        out.append(pages.progress_page(title, 0.5, ["9999.9 of 9999.9 MB",
                                                    pages.format_eta(5999)]))
    out.append(pages.result_page("RESULT 23:59:59", sphere(), [
        "trust: poor", "uncalibrated", "calib. 999 d old", "100% solved", "fit err 99.9%",
        "18000x12000 px", "no LED gains", "room 0.1x"]))
    out.append(pages.result_page("PREVIEW", sphere(), ["full size 100%", "100% solved",
                                                       "fit err 99.9%", "1296x864 px"]))
    out += [pages.guide_page(12, 12), pages.guide_page(1, 12, lens_option=True),
            pages.guide_page(12, 12, retake=7),
            pages.guide_page(12, 12, problem=["LED 7 not in the mirror:", "tilt it left"]),
            pages.guide_page(12, 12, problem=["Board not found", "(5 corners): move closer"])]
    out += [pages.intrinsics_guide_page(view, 10) for view in range(1, 11)]
    out += [pages.intrinsics_guide_page(99, 99), pages.gain_guide_page()]
    info = pages.BeamInfo([(-99.0, 99.0)] * 12, [99.9] * 12, [9.99] * 12, 0.999)
    out += pages.beam_pages(info)
    out += pages.beam_pages(pages.BeamInfo([(0.0, 0.0)] * 8, [4.8] * 8, [1.0] * 8, None,
                                           measured=False))
    return out


def test_every_page_fits_with_its_longest_values():
    laid = longest_pages()
    assert len(laid) > 40
    for page in laid:
        assert page.parts == 1, page.lines             # written to fit: no marker needed
        for drawn in every_way(page):
            check(drawn)


def test_a_busy_hint_never_covers_the_progress_bar_or_percentage():
    page = pages.progress_page("CAPTURING", 0.42, ["full frame 4/9", "LED 3", "AE 1/30 s"])
    hinted = pages.with_toast(page, BUSY["capturing"])
    before, after = np.asarray(page.image), np.asarray(hinted.image)
    below = pages.BAR[1] - 1
    assert (before[below:] == after[below:]).all()     # bar and "42%" row untouched
    assert (before[:below] != after[:below]).any()      # the hint is on a detail row
    assert "42%" in hinted.lines[-2] and hinted.lines[-1] == BUSY["capturing"]


@pytest.mark.parametrize(("internal", "plain"), [
    ("decoded 7-0.jpg", "reading the photos"),
    ("near solve rows 0-108", "computing the shape"),
    ("near pass 17: distance 301.2 mm", "finding the distance"),
    ("pose 2/6: finding spots", "pose 2/6: LED spots"),
    ("frame 3/9", "frame 3/9")])
def test_progress_speaks_plain_words(internal, plain):
    assert plain_progress(internal) == plain


def test_eta_is_real_or_absent():
    assert pages.format_eta(None) == "" and pages.format_eta(0.4) == ""
    assert pages.format_eta(42) == "about 42 s left"
    assert pages.format_eta(600) == "about 10 min left"


def test_mode_pages_through_a_long_error_and_the_hold_still_acknowledges(tmp_path,
                                                                         mock_factory):
    from test_appliance_helpers import make_rig, pump

    from smartflash.pipeline.calibration.errors import CalibrationError

    world, appliance = make_rig(tmp_path, mock_factory)
    ctl = appliance.controller
    try:
        ctl.start()
        pump(ctl)
        ctl._fail(CalibrationError(f"{LONG_PATH}: {LONG_PROBLEM}"))
        pump(ctl)
        first = ctl.last_page
        assert ctl.state == "error" and first.parts > 1
        assert first.lines[0] == f"ERROR 1/{first.parts}" and layout.MORE in first.lines
        ctl.post("mode_press")
        pump(ctl)
        assert ctl.state == "error" and ctl.last_page.lines[0] == f"ERROR 2/{first.parts}"
        assert "pose12:" in squeeze(first.text)             # the pose its file names
        ctl.post("mode_hold")
        pump(ctl)
        assert ctl.state == "idle"
    finally:
        ctl.shutdown()
        appliance.close()
