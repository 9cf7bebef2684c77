"""OLED pages drawn into 128x64 one-bit PIL images (what luma's `device.display` takes).

Every page is a title bar (inverted) and up to five text rows in the 6x11 bitmap font that
Pillow ships (rendering needs no font files). All text is laid out by `layout` (wrapped by the
font's glyph widths, abbreviated by rule, a "more" marker where rows run out: never a cut
line). A page keeps its text lines, which the logs and tests read, and the box of every text
it drew (`drawn`), which the tests check against the screen. Thumbnails are Floyd-Steinberg
dithered by Pillow's `convert("1")` (Floyd and Steinberg, "An adaptive algorithm for spatial
greyscale", 1976).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from PIL import Image, ImageDraw

from smartflash.appliance import layout
from smartflash.appliance.layout import FONT, HEIGHT, WIDTH

TITLE_H = 11
ROW_H = 10
BODY_Y = 13
ROWS = 5
CHARS = 21                      # 6 px glyphs on 126 px: what a full row holds
BAR = (4, 40, 123, 49)          # progress bar outline: x0, y0, x1, y1
THUMB = (0, TITLE_H + 1, 48, HEIGHT)   # result thumbnail box: x0, y0, x1, y1
TEXT_W = WIDTH - 2


@dataclass
class Page:
    """A rendered page: the image for the display, the text it shows, the box (x0, y0, x1,
    y1) of every text drawn, whether a field lost words (`cut`, kept False by design) and
    how many parts its text has (`parts` > 1: MODE shows the next)."""

    image: Image.Image
    lines: list[str] = field(default_factory=list)
    drawn: list[tuple[int, int, int, int]] = field(default_factory=list)
    cut: bool = False
    parts: int = 1
    toast_row: int = ROWS - 1     # the body row a busy hint may cover

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


def body_row_y(row: int) -> int:
    """Top y of body text row `row` (0-4)."""
    return BODY_Y + row * ROW_H


def _text(page: Page, draw: ImageDraw.ImageDraw, xy: tuple[int, int], text: str,
          fill: int = 1) -> None:
    draw.text(xy, text, font=FONT, fill=fill)
    if text.strip():
        page.drawn.append(tuple(int(v) for v in draw.textbbox(xy, text, font=FONT)))


def _canvas(title: str) -> tuple[Page, ImageDraw.ImageDraw]:
    image = Image.new("1", (WIDTH, HEIGHT), 0)
    draw = ImageDraw.Draw(image)
    draw.rectangle((0, 0, WIDTH - 1, TITLE_H - 1), fill=1)
    title, cut = layout.fit_line(title, TEXT_W)
    page = Page(image, [title], cut=cut)
    _text(page, draw, (1, 0), title, fill=0)
    return page, draw


def _rows(page: Page, draw: ImageDraw.ImageDraw, lines: list[str], start: int = 0,
          x: int = 1) -> None:
    for i, text in enumerate(lines):
        _text(page, draw, (x, body_row_y(start + i)), text)
        page.lines.append(text)


def text_page(title: str, rows: list[str], part: int = 0, room: int = ROWS) -> Page:
    """A title and `rows` laid out on the five body rows (each a paragraph, "" a spacer);
    text beyond them ends in the "more" marker, and `part` k shows the k-th screenful."""
    screens = layout.parts(rows, room, TEXT_W)
    page, draw = _canvas(title)
    _rows(page, draw, screens[min(part, len(screens) - 1)])
    page.parts = len(screens)
    return page


def format_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if abs(n) < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0
    return f"{n:.1f} GB"


def format_age(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 172800:
        return f"{seconds / 3600:.0f} h"
    return f"{seconds / 86400:.0f} d"


def format_eta(seconds: float | None) -> str:
    """A remaining time a person can plan by ("about 40 s left", "about 3 min left"); ""
    where none is known yet or it is under a second (no "ETA 0 s")."""
    if seconds is None or not np.isfinite(seconds) or seconds < 1.0:
        return ""
    if seconds < 90:
        return f"about {seconds:.0f} s left"
    return f"about {seconds / 60:.0f} min left"


@dataclass
class ReadyInfo:
    """What the ready page reports."""

    calibration_age_s: float | None
    sessions: int
    unexported: int
    free_bytes: int | None
    camera: str
    stick: bool
    gains_measured: bool | None = None     # of the calibration; None: no calibration


MODE_TEXT = {"fast": ["4 LEDs at 90 deg,", "short cycle"],
             "full": ["all LEDs,", "one frame each"],
             "fine": ["all LEDs, several", "frames each, averaged"]}


def mode_page(mode: str) -> Page:
    """Idle: the capture mode the next SHUTTER press on the ready page uses."""
    return text_page("CAPTURE MODE", [f"> {mode.upper()}", *MODE_TEXT.get(mode, []),
                                      "SHUTTER: next mode", "MODE: next page"])


def ready_page(info: ReadyInfo, mode: str | None = None) -> Page:
    """Idle: calibration and its age, sessions not yet on a stick, free space, camera,
    stick; the capture mode in the title."""
    calib = ("none" if info.calibration_age_s is None
             else f"{format_age(info.calibration_age_s)} old" if info.gains_measured is not False
             else f"{format_age(info.calibration_age_s).replace(' ', '')} no gains")
    free = "?" if info.free_bytes is None else format_bytes(info.free_bytes)
    stored = (f"To export: {info.unexported}/{info.sessions}" if info.unexported
              else f"Sessions: {info.sessions}, exported" if info.sessions else "Sessions: none")
    rows = [f"Calib: {calib}",
            stored,
            f"Free: {free}",
            f"Camera: {info.camera}",
            f"Stick: {'present' if info.stick else 'none'}"]
    return text_page("READY" if mode is None else f"READY  mode {mode.upper()}", rows)


def progress_page(title: str, fraction: float, rows: list[str]) -> Page:
    """A title, up to two rows of detail and a bar filled to `fraction` (0-1); a third row,
    where given, goes right-aligned beside the percentage under the bar (a capture's
    exposure). A busy hint covers the second detail row, never the bar or the percentage."""
    page, draw = _canvas(title)
    detail = layout.wrap([row for row in rows[:2] if row], 2, TEXT_W)
    _rows(page, draw, detail.lines)
    page.parts = 2 if detail.more else 1
    page.toast_row = 1
    fraction = min(1.0, max(0.0, float(fraction)))
    x0, y0, x1, y1 = BAR
    draw.rectangle(BAR, outline=1, fill=0)
    inner = x1 - x0 - 3
    filled = round(inner * fraction)
    if filled > 0:
        draw.rectangle((x0 + 2, y0 + 2, x0 + 1 + filled, y1 - 2), fill=1)
    percent = f"{fraction * 100:.0f}%"
    line = percent
    if len(rows) > 2 and rows[2]:
        note, cut = layout.fit_line(rows[2], TEXT_W - layout.text_width(percent + " "))
        page.cut = page.cut or cut
        pad = (TEXT_W - layout.text_width(percent) - layout.text_width(note)) // \
            layout.text_width(" ")
        line = percent + " " * max(1, pad) + note
    _text(page, draw, (1, y1 + 2), line)
    page.lines.append(line)
    return page


def shade_normals(normal: np.ndarray) -> np.ndarray:
    """Grey shading (0-1) of a normal map lit from the upper left, zero where n = 0."""
    light = np.array([-0.4, 0.4, 0.82])
    light /= np.linalg.norm(light)
    shade = np.clip(np.asarray(normal, dtype=np.float32) @ light.astype(np.float32), 0.0, 1.0)
    return shade


def thumbnail(normal: np.ndarray, box: tuple[int, int]) -> Image.Image:
    """The shaded normal map scaled to fit `box` (w, h), dithered to one bit."""
    grey = Image.fromarray(np.round(shade_normals(normal) * 255).astype(np.uint8), "L")
    grey.thumbnail(box, Image.Resampling.LANCZOS)
    return grey.convert("1")


def result_page(title: str, normal: np.ndarray | None, rows: list[str]) -> Page:
    """The dithered normal-map thumbnail on the left and the result's rows on the right
    (the trust grade first), laid out in the 13 columns beside it."""
    page, draw = _canvas(title)
    x0, y0, x1, y1 = THUMB
    if normal is not None:
        thumb = thumbnail(normal, (x1 - x0, y1 - y0))
        image = page.image
        image.paste(thumb, (x0 + (x1 - x0 - thumb.width) // 2, y0 + (y1 - y0 - thumb.height) // 2))
    width = WIDTH - x1 - 2
    _rows(page, draw, layout.wrap([r for r in rows if r], ROWS, width, marker="more: viewer").lines,
          x=x1 + 2)
    return page


def guide_page(pose: int, total: int, retake: int | None = None,
               lens_option: bool = False, problem: list[str] | None = None) -> Page:
    """Calibration guide for pose `pose` (1-based) of `total`; `retake` names an LED that
    pose must show this time (a retake after the LED was seen too rarely); `lens_option`
    offers the intrinsics step first; `problem` (what was wrong with this pose's last try
    and what to do, from locate.check_pose) replaces the instructions."""
    if problem:
        return text_page(f"AGAIN pose {pose}/{total}",
                         [*problem, "then press SHUTTER.", "Hold MODE: abandon"])
    if retake is not None:
        return text_page(f"AGAIN pose {pose}/{total}",
                         [f"Tilt so LED {retake}'s spot", "is inside the mirror,",
                          "then press SHUTTER.", "", "Hold MODE: abandon"])
    return text_page(f"CALIBRATE pose {pose}/{total}",
                     ["Tilt the mirror so", "the LED spots show,", "then press SHUTTER.",
                      "MODE: lens first" if lens_option else "", "Hold MODE: abandon"])


# How to hold the board for each view of the intrinsics step: tilts in every direction and the
# board in every part of the frame (Zhang's method needs both; calibrate_intrinsics refuses
# frontal-only views and empty frame regions).
INTRINSICS_PLAN = (
    ("Tilt its top away", "~30 deg, centred"),
    ("Tilt its bottom away", "~30 deg, centred"),
    ("Tilt its left side", "away ~30 deg, centred"),
    ("Tilt its right side", "away ~30 deg, centred"),
    ("Tilt top away ~20 deg", "board in top left"),
    ("Tilt left away ~20", "board in top right"),
    ("Tilt right away ~20", "board in bottom left"),
    ("Tilt bottom away ~20", "board in bottom right"),
    ("Turn it ~45 deg, tilt", "~30, fill the frame"),
    ("Tilt top away ~40 deg", "board farther away"),
)


def intrinsics_guide_page(view: int, total: int) -> Page:
    """Intrinsics step: how to hold the board for view `view` (1-based) of `total`."""
    first, second = INTRINSICS_PLAN[(view - 1) % len(INTRINSICS_PLAN)]
    left = total - view + 1
    return text_page(f"LENS view {view}/{total}",
                     [first, second, "whole board in view,", f"SHUTTER ({left} to go)",
                      "Hold MODE: abandon"])


def gain_guide_page() -> Page:
    """Last calibration step: the white paper lit by each LED gives the LEDs' gains."""
    return text_page("CALIBRATE gains", ["Lay the board flat,", "mirror covered with",
                                         "the white card, then", "press SHUTTER.",
                                         "Hold MODE: skip"])


@dataclass
class BeamInfo:
    """A calibration's LED beams, as the beams pages show them: per LED the axis's offset
    from its nominal aim (deg, toward image right and down), mu and gain; the worst fit
    residual (relative); whether a flat field extends the model; whether they were measured
    (else assumed: aimed as built, the datasheet's mu)."""

    aim_offset_deg: list[tuple[float, float]]
    mu: list[float]
    gains: list[float]
    residual: float | None
    flat_field: bool = False
    measured: bool = True


LEDS_PER_BEAM_PAGE = 4
BEAM_HEADER = "# aim R/D   wide gain"     # aligned over the rows of beam_pages


def _signed(value: float) -> str:
    return f"{value:+4.1f}" if abs(value) < 9.95 else f"{value:+4.0f}"


def _span(values: list[float], fmt: str) -> str:
    return f"{min(values):{fmt}}-{max(values):{fmt}}" if values else "?"


def beam_pages(info: BeamInfo) -> list[Page]:
    """Idle pages of the calibration's beams: a summary (how well the beams fit the card,
    their widths and brightness), then four LEDs a page: the aim off the nominal (deg right,
    down), the beam's width (mu of cos^mu: larger is narrower) and brightness (gain)."""
    if not info.measured:
        mu = info.mu[0] if info.mu else float("nan")
        return [text_page("BEAMS assumed", ["Not measured: LEDs", "aimed as built,",
                                                f"width {mu:.1f} (datasheet)",
                                                "Calibrate with the", "white card to fit."])]
    count = len(info.mu)
    parts = max(1, -(-count // LEDS_PER_BEAM_PAGE))
    fit = "flat field fitted" if info.flat_field else (
        "" if info.residual is None else f"fit error {info.residual * 100:.1f}%")
    out = [text_page("LED BEAMS", [f"{count} LEDs measured", fit,
                                   f"width {_span(info.mu, '.1f')}",
                                   f"brightness {_span(info.gains, '.2f')}",
                                   "MODE: each LED"])]
    for part in range(parts):
        rows = [BEAM_HEADER]
        for k in range(part * LEDS_PER_BEAM_PAGE, min(count, (part + 1) * LEDS_PER_BEAM_PAGE)):
            dx, dy = info.aim_offset_deg[k]
            rows.append(f"{k} {_signed(dx)} {_signed(dy)} {info.mu[k]:4.1f} "
                        f"{info.gains[k]:4.2f}")
        out.append(text_page(f"LED BEAMS {part + 1}/{parts}", rows))
    return out


ACTION_ROWS = 2


def error_page(message: str, action: str, part: int = 0) -> Page:
    """The message wrapped on the top rows and what to do pinned on the bottom one or two; a
    longer message ends in the "more" marker and MODE shows part 1, 2, ... (the action stays
    on every part). An action longer than two rows (a desktop fix) follows the message."""
    pinned = layout.wrap([action], ACTION_ROWS, TEXT_W)
    paragraphs = [message]
    if pinned.more:
        paragraphs, pinned = [message, action], layout.Laid([])
    screens = layout.parts(paragraphs, ROWS - len(pinned.lines), TEXT_W)
    part = min(part, len(screens) - 1)
    page, draw = _canvas("ERROR" if len(screens) == 1 else f"ERROR {part + 1}/{len(screens)}")
    room = ROWS - len(pinned.lines)
    _rows(page, draw, (screens[part] + [""] * room)[:room])
    _rows(page, draw, pinned.lines, start=room)
    page.parts = len(screens)
    return page


def with_toast(page: Page, text: str) -> Page:
    """`page` with `text` in an inverted strip over its `toast_row` (busy feedback): the
    bottom row of a text page, the second detail row of a progress page (never its bar)."""
    image = page.image.copy()
    draw = ImageDraw.Draw(image)
    top = body_row_y(page.toast_row) - 1
    draw.rectangle((0, top, WIDTH - 1, top + ROW_H + 1), fill=1)
    text, cut = layout.fit_line(text, TEXT_W)
    out = Page(image, [*page.lines, text], list(page.drawn), page.cut or cut, page.parts,
               page.toast_row)
    _text(out, draw, (1, top), text, fill=0)
    return out


def with_battery(page: Page, label: str) -> Page:
    """`page` with the battery's charge (`label`, e.g. "87%") at the right of its title bar;
    the title gives up words (abbreviated first) to leave room for it."""
    image = page.image.copy()
    draw = ImageDraw.Draw(image)
    draw.rectangle((0, 0, WIDTH - 1, TITLE_H - 1), fill=1)
    width = layout.text_width(label)
    title, cut = layout.fit_line(page.lines[0] if page.lines else "",
                                 TEXT_W - width - layout.text_width(" "))
    out = Page(image, [f"{title} {label}", *page.lines[1:]],
               [box for box in page.drawn if box[1] >= TITLE_H], page.cut or cut,
               page.parts, page.toast_row)
    _text(out, draw, (1, 0), title, fill=0)
    _text(out, draw, (WIDTH - 1 - width, 0), label, fill=0)
    return out
