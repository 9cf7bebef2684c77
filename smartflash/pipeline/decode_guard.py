"""Checks made before an image is decoded: its header's pixel count against a limit, and which
of libjpeg's warnings mean corrupt data.

A file's header states its size, and a decoder allocates what the header says: a 6 KB JPEG
whose frame header claims 60000 x 60000 makes OpenCV allocate 3.6 GB (issue 12). So every
decode first reads the size from the header alone (JPEG SOFn, ITU-T T.81 B.2.2; PNG IHDR, PNG
spec 11.2.2; TIFF IFD0 ImageWidth/ImageLength, TIFF 6.0 section 8, and BigTIFF) and refuses
more than MAX_PIXELS before a byte of pixels is allocated. RAW files are checked on LibRaw's
own header fields (rawpy `sizes`) before demosaicing (load.py).

libjpeg (and libjpeg-turbo) decodes damaged entropy-coded data with only a warning and fills
the rest with grey; a solve must not treat that as data. The warnings (jerror.h's JWRN_*
texts) are sorted here into those that mean the pixels are wrong and those that real cameras
and editors trigger on files whose pixels are fine. A warning not listed counts as corrupt.
Limits: libjpeg reports only its first warning, so a corrupt-data warning after a harmless one
goes unseen. The warnings reach us through libjpeg-turbo's TurboJPEG API (load.py), or, where
OpenCV decodes, from its stderr, which `imdecode` captures (issue 27).

Every file a decode reads is first checked to be a regular file (core/safe_read.py).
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

if TYPE_CHECKING:
    import numpy as np

# The largest still cameras: 102 MP (medium format), 61 MP (full frame); 150 MP leaves room.
MAX_PIXELS = 150_000_000

# libjpeg warnings whose pixels are wrong: the entropy-coded data or the markers are damaged.
CORRUPT_JPEG_WARNINGS = {
    "premature end": r"Premature end of JPEG file",                      # JWRN_JPEG_EOF
    "bad Huffman code": r"Corrupt JPEG data: bad Huffman code",          # JWRN_HUFF_BAD_CODE
    "premature end of data segment":
        r"Corrupt JPEG data: premature end of data segment",             # JWRN_HIT_MARKER
    "corrupt marker":
        r"Corrupt JPEG data: found marker 0x[0-9a-f]+ instead of RST",  # JWRN_MUST_RESYNC
    "bad arithmetic code": r"Corrupt JPEG data: bad arithmetic code",    # JWRN_ARITH_BAD_CODE
    "bad progression": r"Inconsistent progression sequence",             # JWRN_BOGUS_PROGRESSION
}
# Warnings that real files trigger harmlessly: the pixels decode correctly.
HARMLESS_JPEG_WARNINGS = {
    # JWRN_EXTRANEOUS_DATA before a header marker (firmware junk after its maker notes), or
    # a few stray or padding bytes before EOI; see jpeg_warning_is_corrupt for the rest
    "extraneous bytes": r"Corrupt JPEG data: \d+ extraneous bytes before marker",
    "unknown JFIF revision": r"Warning: unknown JFIF revision number",   # JWRN_JFIF_MAJOR
    "thumbnail size": r"Warning: thumbnail image size does not match",  # JWRN_JFIF_BADTHUMBNAILSIZE
    "unknown Adobe transform": r"Unknown Adobe color transform code",     # JWRN_ADOBE_XFORM
}


_EXTRANEOUS = re.compile(r"(\d+) extraneous bytes before marker 0x([0-9a-f]{2})", re.IGNORECASE)
STRAY_BYTES = 4  # a few stray bytes before EOI: what camera firmware is known to leave


def jpeg_warning_is_corrupt(message: str, data: bytes | memoryview | None = None) -> bool:
    """True when libjpeg's warning `message` on the file `data` means the decoded pixels are
    wrong (any warning not known to be harmless).

    "Extraneous bytes before marker" is libjpeg skipping bytes to the next marker. Before a
    header marker that is junk between segments, harmless. Before EOI (or a restart marker)
    it is also what a decoder thrown out of step by damaged entropy data says when it runs
    out of MCUs early, leaving the rest of the data unread (issue 12: bytes scrambled inside
    a JPEG give only "98 extraneous bytes before marker 0xd9"). So there it is harmless only
    for at most STRAY_BYTES bytes, or when the skipped bytes are padding (all 0x00 or 0xFF).
    """
    if any(re.search(p, message, re.IGNORECASE) for p in CORRUPT_JPEG_WARNINGS.values()):
        return True
    extra = _EXTRANEOUS.search(message)
    if extra is not None:
        count, marker = int(extra.group(1)), int(extra.group(2), 16)
        if marker != 0xD9 and not 0xD0 <= marker <= 0xD7:
            return False
        if count <= STRAY_BYTES:
            return False
        return data is None or not _padding_before_eoi(data, count)
    return not any(re.search(p, message, re.IGNORECASE)
                   for p in HARMLESS_JPEG_WARNINGS.values())


def libjpeg_says_corrupt(line: str, data: bytes | memoryview | np.ndarray) -> bool:
    """Whether a line a decode printed is libjpeg's warning of corrupt data (OpenCV's own
    "[ WARN" log lines, e.g. about EXIF, and libpng's or libtiff's lines of a decode running
    meanwhile are not libjpeg's)."""
    return (not line.startswith(("[", "libpng", "libtiff", "TIFF"))
            and jpeg_warning_is_corrupt(line, data))


def _padding_before_eoi(data: bytes | memoryview, count: int) -> bool:
    """True when the `count` bytes before the file's EOI marker are all 0x00 or all 0xFF."""
    tail = bytes(data[-(count + 65536):]).rstrip(b"\x00").rstrip(b"\xff")
    if not tail.endswith(b"\xff\xd9"):
        return False
    skipped = set(tail[-2 - count:-2])
    return skipped <= {0x00} or skipped <= {0xFF}


# SOF0..SOF15 without DHT (C4), JPG (C8) and DAC (CC).
_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_STANDALONE = frozenset(range(0xD0, 0xD9)) | {0x01}  # RSTn, SOI, TEM: no length field


def jpeg_size(data: bytes | memoryview) -> tuple[int, int] | None:
    """(width, height) from the JPEG's frame header, or None when no frame header comes
    before the first scan."""
    view = memoryview(data)
    if len(view) < 4 or view[0] != 0xFF or view[1] != 0xD8:
        return None
    i = 2
    while i + 4 <= len(view):
        if view[i] != 0xFF:     # junk between segments: libjpeg skips to the next marker
            i += 1
            continue
        marker = view[i + 1]
        if marker == 0xFF:          # fill byte
            i += 1
            continue
        if marker in _STANDALONE:
            i += 2
            continue
        length = (view[i + 2] << 8) | view[i + 3]
        if marker in _SOF and i + 9 <= len(view):
            height, width = struct.unpack(">HH", view[i + 5:i + 9])
            return width, height
        if marker in (0xDA, 0xD9) or length < 2:   # a scan or the end before any frame
            return None
        i += 2 + length
    return None


def png_size(data: bytes | memoryview) -> tuple[int, int] | None:
    """(width, height) from the IHDR chunk, or None."""
    view = bytes(data[:24])
    if len(view) < 24 or view[:8] != b"\x89PNG\r\n\x1a\n" or view[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", view[16:24])
    return width, height


def tiff_size(data: bytes | memoryview) -> tuple[int, int] | None:
    """(width, height) from the first IFD of a TIFF or BigTIFF, or None."""
    view = memoryview(data)
    if len(view) < 16 or bytes(view[:2]) not in (b"II", b"MM"):
        return None
    end = "<" if bytes(view[:2]) == b"II" else ">"
    magic = struct.unpack(end + "H", view[2:4])[0]
    if magic == 42:
        offset, count_fmt, entry, head = struct.unpack(end + "I", view[4:8])[0], "H", 12, 2
    elif magic == 43:
        offset, count_fmt, entry, head = struct.unpack(end + "Q", view[8:16])[0], "Q", 20, 8
    else:
        return None
    if offset + head > len(view):
        return None
    count = struct.unpack(end + count_fmt, view[offset:offset + head])[0]
    found: dict[int, int] = {}
    types = {3: "H", 4: "I", 16: "Q"}
    for k in range(min(count, 4096)):
        at = offset + head + k * entry
        if at + entry > len(view):
            break
        tag, kind = struct.unpack(end + "HH", view[at:at + 4])
        if tag in (256, 257) and kind in types:
            value_at = at + (8 if magic == 42 else 12)
            found[tag] = struct.unpack(end + types[kind],
                                       view[value_at:value_at + struct.calcsize(types[kind])])[0]
    if 256 in found and 257 in found:
        return found[256], found[257]
    return None


JPEG_SOI = b"\xff\xd8"  # the start-of-image marker every JPEG opens with (T.81 B.2.1)


def is_jpeg(data: bytes | memoryview | np.ndarray) -> bool:
    """Whether `data` (a file's bytes) is a JPEG, by its magic bytes."""
    return bytes(data[:2]) == JPEG_SOI


def header_size(data: bytes | memoryview) -> tuple[int, int] | None:
    """(width, height) of a JPEG, PNG or TIFF from its header alone, by its magic bytes."""
    head = bytes(data[:4])
    if is_jpeg(head):
        return jpeg_size(data)
    if head == b"\x89PNG":
        return png_size(data)
    if head[:2] in (b"II", b"MM"):
        return tiff_size(data)
    return None


def check_pixels(path: Path, width: int, height: int, error: type[Exception],
                 limit: int = MAX_PIXELS) -> None:
    """Raise `error` naming `path` when the stated size is empty or above `limit` pixels."""
    if width <= 0 or height <= 0:
        raise error(f"{path}: header states an empty image ({width}x{height})")
    if width * height > limit:
        raise error(f"{path}: header states {width}x{height} = {width * height / 1e6:.0f} MP, "
                    f"above the {limit / 1e6:.0f} MP limit (damaged or not a camera image)")


def check_header(path: Path, data: bytes | memoryview, error: type[Exception],
                 limit: int = MAX_PIXELS) -> tuple[int, int]:
    """(width, height) from the header, checked against `limit`; `error` when there is no
    readable header or it states too many pixels."""
    size = header_size(data)
    if size is None:
        raise error(f"{path}: no readable image header (not a JPEG, PNG or TIFF, or damaged)")
    check_pixels(path, *size, error, limit)
    return size



# -- the one guarded decode ---------------------------------------------------------------
# libjpeg, libpng and libtiff print their warnings to fd 2 and OpenCV adds its own log lines
# there, so an error of ours would arrive as two or three lines (issue 27). A decode runs with
# fd 2 pointed at a scratch file; the codec lines written during it are handed to the decode
# (which names them in its one line or judges them) and anything else written there meanwhile
# (another thread's log line) goes on to the real stderr when the last decode ends.
_CODEC_LINE = re.compile(r"^(\[ ?(WARN|ERROR|INFO|DEBUG)|libpng|libtiff|TIFF|Corrupt JPEG|"
                         r"Premature end|Warning:|Invalid |Unsupported |Bogus |Not a JPEG|"
                         r"Huffman|Inconsistent|Unknown |JPEG|Application transferred|"
                         r"Improper|Quantization|Wrong JPEG|Empty JPEG|Suspension|Corrupt )")
_redirect_lock = threading.Lock()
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
                         if _CODEC_LINE.match(line.strip()))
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
              if line.strip() and not _CODEC_LINE.match(line.strip())]
    if others:
        os.write(saved, "".join(others).encode("utf-8"))
    os.close(saved)
    sink.close()


# PNG ancillary chunks (lower-case first letter: metadata, safe to drop, PNG spec 5.4) above
# this are dropped before the decode: OpenCV refuses a chunk over about 8 MB ("user chunk
# data is too large") and a valid PNG with a 9 MB XMP packet would read as corrupt.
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
    from smartflash.core.safe_read import read_regular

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


# -- damage libjpeg does not report ------------------------------------------------------
# A changed bit in a JPEG's entropy-coded data often decodes without any warning: a changed
# DC difference shifts the brightness of every later 8x8 block (DC is coded as differences,
# T.81 F.1.2.1), a desynchronised Huffman stream fills blocks with garbage. Either leaves steps
# exactly on the 8-pixel block grid with flat blocks on both sides, which a camera's JPEG of
# a real scene rarely has along a large share of one grid line. On the twin's sphere renders
# (q 80 to 97, 1 % noise) no clean frame had more than 0.15 of a grid line so; of 80 one-byte
# hits in the scan data of 8 renders (256 px, q 95), libjpeg's warnings refused 44, 6 went
# through with visible damage (over 0.1 % of the pixels off by more than 8 codes) and this
# check flagged 3 of those, no clean frame. A session's checksums find every change; for a
# plain folder this check is the only one, so it warns and does not refuse.
SCAN_DAMAGE_SHARE = 0.25
_STEP_CODES = 3


def grid_step_share(grey: np.ndarray, every: int = 4) -> float:
    """The largest share of one 8-pixel block-grid line (a row or a column) of an 8-bit
    decoded JPEG along which the luma steps by at least _STEP_CODES codes and by more than 3
    times its step either side: the trace of damaged entropy-coded data. Each line is sampled
    at every `every`-th pixel (damage runs over many blocks): about 20 ms for 18 MP."""
    import numpy as np

    best = 0.0
    for axis in (0, 1):
        size = grey.shape[axis]
        count = (size - 2) // 8       # lines with two pixels each side: 8k-2 .. 8k+1 < size
        if count < 1:
            continue

        def line(first: int, axis: int = axis, count: int = count) -> np.ndarray:
            across = slice(first, first + 8 * count, 8)
            along = slice(None, None, every)
            return grey[across, along] if axis == 0 else grey[along, across]

        before, at, after, next_ = (line(f).astype(np.int16) for f in (6, 7, 8, 9))
        step = np.abs(after - at)
        side = np.maximum(np.abs(at - before), np.abs(next_ - after))
        hit = (step >= _STEP_CODES) & (step > 3 * np.maximum(side, 1))
        best = max(best, float(hit.mean(axis=1 - axis).max()))
    return best


def scan_damage_note(path: Path, grey: np.ndarray) -> str | None:
    """A warning's text when a full-size JPEG's luma shows damaged scan data, else None."""
    share = grid_step_share(grey)
    if share <= SCAN_DAMAGE_SHARE:
        return None
    return (f"{path}: {100 * share:.0f} % of one 8-pixel block line steps between flat blocks: "
            "the JPEG's data may be damaged (no checksum to tell)")
