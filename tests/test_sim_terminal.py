"""The OLED live in the terminal: a known page drawn as block characters and read back pixel
for pixel, through a terminal emulator (pyte) and from the real interactive simulation run in
a pseudo-terminal, with the log scrolling below the display."""

from __future__ import annotations

import codecs
import fcntl
import io
import os
import pty
import select
import struct
import subprocess
import sys
import termios
import time

import numpy as np
import pytest
from PIL import Image

from smartflash.appliance.pages import result_page, text_page
from smartflash.sim.terminal import (
    BRAILLE_BASE,
    BRAILLE_DOTS,
    HALF_BLOCKS,
    TerminalOled,
    fitting_mode,
    frame_lines,
)

pyte = pytest.importorskip("pyte")


def read_back(lines: list[str], mode: str) -> np.ndarray:
    """The 1-bit picture that block-character `lines` show."""
    if mode == "half":
        table = {c: bits for bits, c in HALF_BLOCKS.items()}
        rows = [[table[c] for c in line] for line in lines]
        top = np.array([[b[0] for b in row] for row in rows])
        bottom = np.array([[b[1] for b in row] for row in rows])
        return np.stack([top, bottom], axis=1).reshape(2 * len(lines), -1)
    out = np.zeros((4 * len(lines), 2 * len(lines[0])), int)
    for row, line in enumerate(lines):
        for col, char in enumerate(line):
            code = ord(char) - BRAILLE_BASE
            assert 0 <= code < 256, char
            for (dx, dy), dot in BRAILLE_DOTS.items():
                out[4 * row + dy, 2 * col + dx] = 1 if code & dot else 0
    return out


def bits(image: Image.Image) -> np.ndarray:
    return (np.array(image.convert("L")) > 0).astype(int)


def known_page() -> Image.Image:
    v, u = np.mgrid[0:40, 0:40]
    normal = np.dstack([(u - 20) / 20, (20 - v) / 20, np.full((40, 40), 0.6)])
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    return result_page("RESULT 123", normal, ["fit 99%", "res 1.2%"]).image


@pytest.mark.parametrize("mode", ["half", "braille"])
def test_a_known_page_reads_back_pixel_for_pixel(mode):
    image = known_page()
    lines = frame_lines(image, mode)
    assert len(lines) == (32 if mode == "half" else 16)
    assert {len(line) for line in lines} == {128 if mode == "half" else 64}
    assert np.array_equal(read_back(lines, mode), bits(image))
    assert bits(image).sum() > 500            # the page is not blank


def test_the_mode_follows_the_terminal_size():
    assert fitting_mode(140, 50) == "half"
    assert fitting_mode(80, 50) == "braille" and fitting_mode(140, 30) == "braille"


def emulated(columns: int, lines: int):
    screen = pyte.Screen(columns, lines)
    stream = pyte.Stream(screen)

    class Feed(io.StringIO):
        def write(self, text: str) -> int:
            stream.feed(text)
            return len(text)

    return screen, Feed()


def display_rows(screen, mode: str) -> list[str]:
    width, lines = (128, 32) if mode == "half" else (64, 16)
    return [row[1:1 + width] for row in screen.display[1:1 + lines]]


@pytest.mark.parametrize("size,mode", [((140, 50), "half"), ((80, 24), "braille")])
def test_log_lines_scroll_below_the_display_and_never_over_it(size, mode):
    import logging

    screen, feed = emulated(*size)
    oled = TerminalOled(feed, columns=size[0], lines=size[1])
    assert oled.mode == mode
    image = known_page()
    oled.show(image)
    logger = logging.getLogger("terminal-test")
    handler = oled.handler()
    logger.addHandler(handler)
    logger.propagate = False
    try:
        for k in range(200):
            logger.warning("log line %d", k)
    finally:
        logger.removeHandler(handler)
    assert np.array_equal(read_back(display_rows(screen, mode), mode), bits(image))
    assert screen.display[size[1] - 2].startswith("log line 199")
    assert screen.display[size[1] - 3].startswith("log line 198")
    second = text_page("SECOND", ["a new page"]).image
    oled.show(second)                       # drawn over the first, the log left alone
    assert np.array_equal(read_back(display_rows(screen, mode), mode), bits(second))
    assert screen.display[size[1] - 2].startswith("log line 199")
    oled.close()


def test_a_resized_terminal_is_laid_out_again_not_wrapped():
    screen, feed = emulated(140, 50)
    oled = TerminalOled(feed, columns=140, lines=50)
    image = known_page()
    oled.show(image)
    assert oled.mode == "half"
    # the window shrinks: a new screen of the new size, as the terminal reflows it
    small, small_feed = emulated(80, 24)
    oled.stream = small_feed
    oled.resize(80, 24)
    assert oled.mode == "braille" and oled.lines == 24
    assert np.array_equal(read_back(display_rows(small, "braille"), "braille"), bits(image))
    assert all(len(row.rstrip()) <= 66 for row in small.display)     # frame + 64 columns
    oled.resize(140, 50)                       # and grows back
    assert oled.mode == "half"
    oled.close()


def _spawn(out, columns: int = 140, lines: int = 50):
    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", lines, columns, 0, 0))
    env = dict(os.environ, COLUMNS=str(columns), LINES=str(lines), TERM="xterm")
    command = "import sys; from smartflash.cli import main; sys.exit(main())"
    proc = subprocess.Popen([sys.executable, "-c", command, "run", "--simulate",
                             "--out", str(out), "--size", "96x64"], stdin=follower,
                            stdout=follower, stderr=follower, env=env, close_fds=True)
    os.close(follower)
    return proc, leader


def _pump(leader: int, stream, until, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    decoder = codecs.getincrementaldecoder("utf-8")("replace")
    while time.monotonic() < deadline:
        chunk = b""
        if select.select([leader], [], [], 0.1)[0]:
            try:
                chunk = os.read(leader, 65536)
            except OSError:   # the child closed the terminal
                time.sleep(0.05)
        if chunk:
            stream.feed(decoder.decode(chunk))
        if until():
            return
    raise AssertionError("timed out waiting for the terminal; it shows:\n"
                         + "\n".join(stream.listener.display))


@pytest.mark.slow
def test_the_interactive_simulation_shows_the_oled_live(tmp_path):
    """`smartflash run --simulate` on a terminal: the screen's top shows the OLED's current
    frame (the same one saved as PNG), keys change it, the log stays below."""
    screen = pyte.Screen(140, 50)
    stream = pyte.Stream(screen)
    proc, leader = _spawn(tmp_path)
    try:
        frames = tmp_path / "oled"

        def shows_last_frame() -> bool:
            saved = sorted(frames.glob("frame-*.png"))
            if not saved:
                return False
            shown = read_back(display_rows(screen, "half"), "half")
            return np.array_equal(shown, bits(Image.open(saved[-1])))

        _pump(leader, stream, shows_last_frame)
        count = len(list(frames.glob("frame-*.png")))
        os.write(leader, b"m")                      # MODE: the next page
        _pump(leader, stream, lambda: len(list(frames.glob("frame-*.png"))) > count
              and shows_last_frame())
        assert any("script: press:mode" in row for row in screen.display[34:])
        assert "keys: s shutter" in (tmp_path / "run.log").read_text()
        os.write(leader, b"q")
        _pump(leader, stream, lambda: proc.poll() is not None)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(leader)
