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

Every file a decode reads is first checked to be a regular file (core/safe_read.py), and
decoded through image_read.py, which applies these checks.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path
from typing import TYPE_CHECKING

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
