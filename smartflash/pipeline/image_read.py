"""The one guarded read of an image file: what every reader of an untrusted image uses.

`read_image` takes a path: a regular file (core/safe_read.py: no FIFO, device or folder, read
on the open descriptor), its header's pixel count checked before a pixel is allocated
(decode_guard.py), a JPEG complete and free of libjpeg's corrupt-data warnings. `imdecode`
decodes bytes already read and checked, mending what OpenCV gets wrong or says aside:

- libjpeg, libpng and libtiff print their warnings to fd 2 and OpenCV adds its own log lines
  there, so an error of ours would arrive as two or three lines (issue 27). A decode runs with
  fd 2 pointed at a scratch file; the codec lines written meanwhile are handed to the decode
  (which names them in its one line or judges them) and anything else written there (another
  thread's log line) goes on to the real stderr when the last decode ends;
- a TIFF with separate colour planes (PlanarConfiguration 2) OpenCV reads as interleaved, a
  wrong image: tifffile reads it where installed (the desktop extras), else it is refused;
- OpenCV refuses a PNG chunk over about 8 MB ("user chunk data is too large"), so a valid PNG
  with a 9 MB XMP packet read as corrupt: metadata chunks over PNG_CHUNK_KEEP are dropped.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import struct
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from smartflash.core.safe_read import read_regular
from smartflash.pipeline.decode_guard import (
    MAX_PIXELS,
    check_header,
    is_jpeg,
    libjpeg_says_corrupt,
)

if TYPE_CHECKING:
    import numpy as np

# The lines libjpeg, libpng, libtiff and OpenCV print (module docstring).
_CODEC_LINE = re.compile(r"^(\[ ?(WARN|ERROR|INFO|DEBUG)|libpng|libtiff|TIFF|Corrupt JPEG|"
                         r"Premature end|Warning:|Invalid |Unsupported |Bogus |Not a JPEG|"
                         r"Huffman|Inconsistent|Unknown |JPEG|Application transferred|"
                         r"Improper|Quantization|Wrong JPEG|Empty JPEG|Suspension|Corrupt )")
# LibRaw's own complaints ("<file>: Unexpected end of file", "<file>: data corrupted at N"),
# which name a file LibRaw was never told (it reads bytes): found anywhere in the line.
_LIBRAW_LINE = re.compile(r"Unexpected end of file|data corrupted at|[Cc]orrupt data")
_redirect_lock = threading.Lock()


def _is_codec_line(line: str) -> bool:
    return bool(_CODEC_LINE.match(line) or _LIBRAW_LINE.search(line))
_redirect: dict[str, Any] = {"depth": 0}


@contextlib.contextmanager
def codec_messages() -> Iterator[list[str]]:
    """fd 2 captured for the duration; the list receives, at exit, the codec lines written
    meanwhile (libjpeg, libpng, libtiff, OpenCV). Nested and threaded uses share one capture."""
    lines: list[str] = []
    with _redirect_lock:
        if _redirect["depth"] == 0:
            sys.stderr.flush()
            sink = tempfile.TemporaryFile()
            _redirect.update(saved=os.dup(2), sink=sink)
            os.dup2(sink.fileno(), 2)
        _redirect["depth"] += 1
        sink = _redirect["sink"]
        start = os.lseek(sink.fileno(), 0, os.SEEK_END)
    try:
        yield lines
    finally:
        with _redirect_lock:
            end = os.lseek(sink.fileno(), 0, os.SEEK_END)
            text = os.pread(sink.fileno(), end - start, start).decode("utf-8", "replace")
            lines.extend(line.strip() for line in text.splitlines()
                         if _is_codec_line(line.strip()))
            _redirect["depth"] -= 1
            if _redirect["depth"] == 0:
                _release(_redirect.pop("saved"), _redirect.pop("sink"))


def _release(saved: int, sink: Any) -> None:
    """fd 2 back to the real stderr, and the lines that were not a codec's written there."""
    sys.stderr.flush()
    os.dup2(saved, 2)
    size = os.lseek(sink.fileno(), 0, os.SEEK_END)
    text = os.pread(sink.fileno(), size, 0).decode("utf-8", "replace") if size else ""
    others = [line for line in text.splitlines(keepends=True)
              if line.strip() and not _is_codec_line(line.strip())]
    if others:
        os.write(saved, "".join(others).encode("utf-8"))
    os.close(saved)
    sink.close()


# PNG ancillary chunks (lower-case first letter: metadata, safe to drop, PNG spec 5.4) above
# this are dropped before the decode (module docstring).
PNG_CHUNK_KEEP = 1 << 20


def png_without_large_metadata(data: bytes | memoryview) -> bytes | None:
    """The PNG `data` without its ancillary chunks over PNG_CHUNK_KEEP bytes, or None when it
    has none (or is no PNG)."""
    view = memoryview(data)
    if bytes(view[:8]) != b"\x89PNG\r\n\x1a\n":
        return None
    kept, at, dropped = [view[:8]], 8, False
    while at + 12 <= len(view):
        length = struct.unpack(">I", view[at:at + 4])[0]
        kind = bytes(view[at + 4:at + 8])
        end = at + 12 + length
        if kind[:1].islower() and length > PNG_CHUNK_KEEP:
            dropped = True
        else:
            kept.append(view[at:end])
        at = end
        if kind == b"IEND":
            break
    return b"".join(kept) if dropped else None


def tiff_planar(data: bytes | memoryview) -> bool:
    """Whether a TIFF stores its colour planes separately (PlanarConfiguration 2, TIFF 6.0
    section 8): OpenCV reads such a file as interleaved, a wrong image (issue 27)."""
    view = memoryview(data)
    if len(view) < 16 or bytes(view[:2]) not in (b"II", b"MM"):
        return False
    end = "<" if bytes(view[:2]) == b"II" else ">"
    magic = struct.unpack(end + "H", view[2:4])[0]
    if magic != 42:
        return False   # BigTIFF: rare from cameras; tifffile reads it below when planar
    offset = struct.unpack(end + "I", view[4:8])[0]
    if offset + 2 > len(view):
        return False
    count = struct.unpack(end + "H", view[offset:offset + 2])[0]
    for k in range(min(count, 4096)):
        at = offset + 2 + 12 * k
        if at + 12 > len(view):
            break
        tag, kind = struct.unpack(end + "HH", view[at:at + 4])
        if tag == 284 and kind == 3:
            return struct.unpack(end + "H", view[at + 8:at + 10])[0] == 2
    return False


def _planar_tiff(path: Path, data: bytes | memoryview, error: type[Exception]) -> np.ndarray:
    """A planar TIFF as OpenCV would give an interleaved one (H x W x C, BGR), by tifffile
    where it is installed (the desktop extras); refused where it is not."""
    import numpy as np

    try:
        import tifffile
    except ImportError:
        raise error(f"{path}: TIFF with separate colour planes (PlanarConfiguration 2) needs "
                    "tifffile (pip install tifffile), or save it interleaved") from None
    try:
        image = tifffile.imread(io.BytesIO(bytes(data)))
    except Exception as err:  # tifffile raises many kinds on damaged files
        raise error(f"{path}: unreadable planar TIFF ({err})") from None
    if image.ndim == 3 and image.shape[0] in (3, 4) and image.shape[2] not in (3, 4):
        image = np.moveaxis(image, 0, 2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise error(f"{path}: planar TIFF of shape {image.shape} is not an RGB image")
    return np.ascontiguousarray(image[..., 2::-1])


def imdecode(path: Path, data: np.ndarray, flags: int, error: type[Exception],
             what: str = "image") -> tuple[np.ndarray, list[str]]:
    """cv2.imdecode of `data` (a file's bytes, its header already checked) with what OpenCV
    gets wrong made right: a planar TIFF read by tifffile (IMREAD_UNCHANGED, else converted
    as OpenCV would), a PNG's oversized metadata dropped, and the codecs' stderr captured.
    Returns the image and the codec lines; `error` in one line when nothing decodes."""
    import cv2
    import numpy as np

    if tiff_planar(data):
        image = _planar_tiff(path, data, error)
        if flags != cv2.IMREAD_UNCHANGED:
            if image.dtype != np.uint8:
                image = (image >> 8).astype(np.uint8) if image.dtype == np.uint16 else \
                    np.clip(image * 255, 0, 255).astype(np.uint8)
            if (flags & cv2.IMREAD_COLOR) == 0:   # a grey decode was asked for
                image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        return image, []
    stripped = png_without_large_metadata(data)
    if stripped is not None:
        data = np.frombuffer(stripped, np.uint8)
    try:
        with codec_messages() as lines:
            image = cv2.imdecode(data, flags)
    except cv2.error as err:
        raise error(f"{path}: cannot be decoded ({err.err or err})") from None
    if image is None or image.size == 0:
        detail = f" ({lines[0]})" if lines else ""
        raise error(f"{path}: corrupt or unreadable {what}{detail}")
    return image, lines


def read_image(path: Path, flags: int, error: type[Exception], what: str = "image",
               limit: int = MAX_PIXELS) -> np.ndarray:
    """The one guarded read of an image file: a regular file (core/safe_read), its header's
    size checked before a pixel is allocated, a JPEG complete and free of libjpeg's corrupt-
    data warnings, decoded by `imdecode`; `error` in one line otherwise."""
    data = read_regular(path, error, what)
    if data.size == 0:
        raise error(f"{path}: {what} is an empty file")
    check_header(path, data, error, limit)
    if is_jpeg(data):
        tail = bytes(data[-65536:]).rstrip(b"\x00").rstrip(b"\xff")
        if not tail.endswith(b"\xff\xd9"):
            raise error(f"{path}: truncated JPEG (no end-of-image marker)")
    if is_jpeg(data):
        return opencv_jpeg(path, data, flags, error, what)
    return imdecode(path, data, flags, error, what)[0]


_jpeg_lock = threading.Lock()


def opencv_jpeg(path: Path, data: np.ndarray, flags: int, error: type[Exception],
                what: str = "JPEG") -> np.ndarray:
    """A JPEG decoded by OpenCV, refused when libjpeg's stderr warns of corrupt data. One such
    decode at a time: fd 2 is one for the process, and another JPEG's warning in the same
    window would be taken for this one's (TurboJPEG, load.py, reports per call instead)."""
    with _jpeg_lock:
        image, lines = imdecode(path, data, flags, error, what)
    bad = next((line for line in lines if libjpeg_says_corrupt(line, data)), None)
    if bad is not None:
        raise error(f"{path}: corrupt JPEG data ({bad})")
    return image
