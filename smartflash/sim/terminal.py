"""The OLED live in a terminal, for the interactive simulation (`smartflash run --simulate`
without --script).

Each 1-bit frame is drawn with Unicode block elements: half blocks (U+2580 upper half, U+2584
lower half, U+2588 full) hold two pixel rows in one character cell, so the 128x64 display takes
128 columns by 32 lines; where the terminal is smaller, Braille patterns (U+2800-U+28FF, one
raised dot per pixel, 2 x 4 pixels a cell) take 64 columns by 16 lines. The display sits at
the top of the terminal in a frame; log lines scroll in the region below it (the VT100
scrolling region, DECSTBM `ESC [ top ; bottom r`), so they never scroll the display away.
Each frame is drawn with the cursor saved and restored (DECSC/DECRC) under one lock shared
with the log handler, so the two never interleave. A resized terminal (SIGWINCH, `resize`)
is cleared and laid out again for its new size, the display redrawn in the mode that fits,
so a narrower window never wraps the drawing into garbage.
"""

from __future__ import annotations

import logging
import shutil
import threading
from typing import TextIO

from PIL import Image

# (upper, lower) pixel -> character
HALF_BLOCKS = {(0, 0): " ", (1, 0): "\u2580", (0, 1): "\u2584", (1, 1): "\u2588"}
# Braille cell dots (Unicode's dot numbering) for the pixel at (column, row) of a 2 x 4 cell
BRAILLE_DOTS = {(0, 0): 0x01, (0, 1): 0x02, (0, 2): 0x04, (1, 0): 0x08, (1, 1): 0x10,
                (1, 2): 0x20, (0, 3): 0x40, (1, 3): 0x80}
BRAILLE_BASE = 0x2800
MODES = ("half", "braille")
ESC = "\x1b"


def frame_lines(image: Image.Image, mode: str = "half") -> list[str]:
    """The picture as lines of block characters (a pixel is lit where it is non-zero)."""
    bits = image.convert("1")
    width, height = bits.size
    lit = [[1 if bits.getpixel((x, y)) else 0 for x in range(width)] for y in range(height)]

    def px(x: int, y: int) -> int:
        return lit[y][x] if y < height and x < width else 0

    if mode == "half":
        return ["".join(HALF_BLOCKS[px(x, y), px(x, y + 1)] for x in range(width))
                for y in range(0, height, 2)]
    if mode == "braille":
        return ["".join(chr(BRAILLE_BASE + sum(dot for (dx, dy), dot in BRAILLE_DOTS.items()
                                               if px(x + dx, y + dy)))
                        for x in range(0, width, 2)) for y in range(0, height, 4)]
    raise ValueError(f"unknown mode {mode!r}; use one of {', '.join(MODES)}")


def fitting_mode(columns: int, lines: int, width: int = 128, height: int = 64) -> str:
    """Half blocks where the framed display and a few log lines fit, else Braille."""
    return "half" if columns >= width + 2 and lines >= height // 2 + 2 + 4 else "braille"


class TerminalOled:
    """Draws each frame it is given at the top of `stream` (a terminal) and keeps the lines
    below it for the log (`handler()`); `close()` gives the whole terminal back."""

    def __init__(self, stream: TextIO, size: tuple[int, int] = (128, 64),
                 mode: str | None = None, columns: int | None = None,
                 lines: int | None = None) -> None:
        self.stream = stream
        self.size = size
        self._fixed_mode = mode
        self._lock = threading.Lock()
        self._last = Image.new("1", size)
        self.resize(columns, lines)

    def resize(self, columns: int | None = None, lines: int | None = None) -> None:
        """Lay the screen out again for a terminal of `columns` x `lines` (default: its size
        now): clear it, set the log's region below the display and redraw the last frame."""
        if columns is None or lines is None:
            found = shutil.get_terminal_size()
            columns, lines = columns or found.columns, lines or found.lines
        size = self.size
        with self._lock:
            self.mode = self._fixed_mode or fitting_mode(columns, lines, *size)
            text_width = size[0] if self.mode == "half" else size[0] // 2
            # display lines plus the frame
            self.height = (size[1] // 2 if self.mode == "half" else size[1] // 4) + 2
            self.lines = max(lines, self.height + 2)
            self.columns = columns
            self._top = "\u250c" + "\u2500" * text_width + "\u2510"
            self._bottom = "\u2514" + "\u2500" * text_width + "\u2518"
            self._write(f"{ESC}[r{ESC}[2J{ESC}[{self.height + 1};{self.lines}r"
                        f"{ESC}[{self.lines};1H")
        self.show(self._last)

    def _write(self, text: str) -> None:
        self.stream.write(text)
        self.stream.flush()

    def show(self, image: Image.Image) -> None:
        """Draw `image` in the display area, leaving the log's cursor where it was."""
        self._last = image
        rows = [self._top, *("\u2502" + line + "\u2502" for line in frame_lines(image, self.mode)),
                self._bottom]
        body = "".join(f"{ESC}[{k + 1};1H{row}" for k, row in enumerate(rows))
        with self._lock:
            self._write(f"{ESC}7{body}{ESC}8")

    def handler(self) -> logging.Handler:
        """A log handler writing in the region below the display."""
        return _BelowDisplay(self)

    def close(self) -> None:
        """Reset the scrolling region and leave the cursor below everything."""
        with self._lock:
            self._write(f"{ESC}[r{ESC}[{self.lines};1H\n")


class _BelowDisplay(logging.Handler):
    def __init__(self, screen: TerminalOled) -> None:
        super().__init__()
        self.screen = screen

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = self.format(record)
            with self.screen._lock:
                self.screen._write(text.replace("\n", "\r\n") + "\r\n")
        except Exception:  # a log line must never stop the appliance
            self.handleError(record)
