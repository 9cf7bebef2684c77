"""The one layout rule of the OLED: text that fits the 128x64 screen or says there is more.

Every page's text goes through `wrap` (body paragraphs) or `fit_line` (a title, a label):
lines are measured in pixels with the font's own glyph widths (`FONT.getlength`), never by
counting characters, so a page that fits here fits on the screen. What does not fit is
handled by rule, in this order:

1. wrap at spaces (a word wider than the line breaks after a "-", "_", "/" or "." inside it,
   else between two letters, and goes on in the next line: a calibration's name or a file
   stays readable in full);
2. where the lines do not fit the rows, shorten the words of `ABBREVIATIONS` (whole words,
   the same short form everywhere) and drop blank spacer rows;
3. where they still do not fit, the words are kept whole (no abbreviation: the text goes on
   in the next part) and the last row says there is more (`MORE`): nothing is dropped
   without that marker, and never is a line cut with a trailing "~".

A `Laid` keeps what was laid out and what was left for the next part, so a page that can
page (the error page: MODE shows the rest) asks for part 1, 2, ... of the same text.
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Sequence
from dataclasses import dataclass, field

from PIL import ImageFont

WIDTH, HEIGHT = 128, 64
FONT = ImageFont.load_default_imagefont()
MORE = "more: press MODE"
BREAK_AFTER = "-_/.,:"

# Whole-word short forms (rule 2), applied only where the long text does not fit.
ABBREVIATIONS: dict[str, str] = {
    "calibration": "calib.", "Calibration": "Calib.", "calibrated": "calib.",
    "uncalibrated": "uncalib.", "exposure": "exp.", "Exposure": "Exp.",
    "seconds": "s", "minutes": "min", "millimetres": "mm", "degrees": "deg",
    "position": "pos.", "positions": "pos.", "camera": "cam.", "Camera": "Cam.",
    "please": "", "the": "", "The": "", "and": "&", "with": "w/",
    "maximum": "max", "minimum": "min", "number": "no.", "frames": "frm",
    "session": "sess.", "sessions": "sess.", "because": "as",
    "CALIBRATE": "CALIB", "CALIBRATING": "CALIB", "EXPORTING": "EXPORT",
    "CAPTURING": "CAPTURE", "LOCATING": "FINDING",
}


def ascii_text(text: str) -> str:
    """`text` in the characters the bitmap font draws (it has glyphs for ASCII only)."""
    folded = unicodedata.normalize("NFKD", text.replace("\u00b0", " deg"))
    return "".join(c for c in folded if 32 <= ord(c) < 127)


def text_width(text: str) -> int:
    """Width of `text` in pixels in the page font."""
    return int(FONT.getlength(text))


def _split_word(word: str, width: int) -> list[str]:
    """A word wider than `width` in pieces that fit, broken after a separator where one is
    near the end of a piece, else between two characters."""
    pieces = []
    while text_width(word) > width:
        cut = len(word)
        while cut > 1 and text_width(word[:cut]) > width:
            cut -= 1
        separator = max(word.rfind(c, 0, cut) for c in BREAK_AFTER)
        if separator >= cut // 2:
            cut = separator + 1
        pieces.append(word[:cut])
        word = word[cut:]
    return [*pieces, word] if word else pieces


def wrap_paragraph(text: str, width: int) -> list[str]:
    """One paragraph in lines no wider than `width` px (rule 1); "" stays one blank line."""
    text = ascii_text(text)
    if text_width(text.rstrip()) <= width:
        return [text.rstrip()]                 # fits as written (columns keep their spaces)
    words = text.split()
    if not words:
        return [""]
    lines: list[str] = []
    line = ""
    for word in words:
        for piece in _split_word(word, width):
            candidate = f"{line} {piece}" if line else piece
            if text_width(candidate) <= width:
                line = candidate
            else:
                lines.append(line)
                line = piece
    lines.append(line)
    return lines


def abbreviate(text: str) -> str:
    """`text` with the words of ABBREVIATIONS in their short forms (rule 2)."""
    def short(match: re.Match[str]) -> str:
        return ABBREVIATIONS.get(match.group(0), match.group(0))

    return " ".join(re.sub(r"[A-Za-z]+", short, ascii_text(text)).split())


@dataclass
class Laid:
    """Lines laid out for `rows` rows: what shows, whether the marker ends them, and the
    lines left over for the next part."""

    lines: list[str]
    more: bool = False
    rest: list[str] = field(default_factory=list)
    abbreviated: bool = False


def _wrap_all(paragraphs: Sequence[str], width: int) -> list[str]:
    return [line for text in paragraphs for line in wrap_paragraph(text, width)]


def wrap(paragraphs: Sequence[str], rows: int, width: int = WIDTH - 2,
         marker: str = MORE) -> Laid:
    """Lay `paragraphs` (one string each; "" a blank spacer row) out on `rows` rows of
    `width` px by the rules above."""
    lines = _wrap_all(paragraphs, width)
    if len(lines) > rows:
        lines = [line for line in lines if line]            # spacers go first
    if len(lines) <= rows:
        return Laid(lines)
    short = [line for line in _wrap_all([abbreviate(p) for p in paragraphs], width) if line]
    if len(short) <= rows:                  # shortened only where that makes it fit
        return Laid(short, abbreviated=True)
    keep = max(0, rows - 1)
    return Laid(lines[:keep] + [marker], more=True, rest=lines[keep:])


def parts(paragraphs: Sequence[str], rows: int, width: int = WIDTH - 2,
          marker: str = MORE) -> list[list[str]]:
    """Every part of `paragraphs` on `rows` rows (the last without the marker): the error
    page shows part k after k MODE presses."""
    if rows < 2:
        raise ValueError("paging needs at least two rows (one of text, one for the marker)")
    laid = wrap(paragraphs, rows, width, marker)
    out = [laid.lines]
    while laid.more:
        laid = wrap(laid.rest, rows, width, marker)
        out.append(laid.lines)
    return out


def fit_line(text: str, width: int = WIDTH - 2) -> tuple[str, bool]:
    """A one-line field (a title, a label beside a bar) in `width` px: as it is, else
    abbreviated, else cut after its last whole word that fits; (line, whether words were
    left out). Pages are written so that the second value is False (the tests check it)."""
    text = ascii_text(text).strip()
    if text_width(text) <= width:
        return text, False
    text = " ".join(text.split())
    short = abbreviate(text)
    if text_width(short) <= width:
        return short, False
    words, line = short.split(), ""
    for word in words:
        if text_width(f"{line} {word}".strip()) > width:
            break
        line = f"{line} {word}".strip()
    return line, True
