"""A minimal fast PNG encoder for large 8/16-bit images (ISO/IEC 15948, filter type 0).

OpenCV's encoder needs 2-4 s for an 18 MP 16-bit RGB normal map. Here row bands are packed
(filter byte + big-endian samples) and deflated independently on worker threads (zlib releases
the GIL); every band but the last ends on a byte boundary with a sync flush, so the raw deflate
pieces concatenate into one zlib stream, written as consecutive IDAT chunks, and the Adler-32
of the whole is combined from the bands' (zlib's adler32_combine). `level` 0 stores the rows
uncompressed: for noisy 16-bit maps deflate saves only 10-30 % and costs seconds per 18 MP.
"""

from __future__ import annotations

import struct
import zlib
from concurrent.futures import ThreadPoolExecutor
from typing import BinaryIO

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_COLOUR_TYPE = {1: 0, 3: 2, 4: 6}
_ADLER_BASE = 65521
BAND_ROWS = 128


def adler32_combine(adler1: int, adler2: int, length2: int) -> int:
    """Adler-32 of A + B from adler32(A), adler32(B) and len(B) (zlib's adler32_combine)."""
    rem = length2 % _ADLER_BASE
    sum1 = adler1 & 0xFFFF
    sum2 = (rem * sum1) % _ADLER_BASE
    sum1 = (sum1 + (adler2 & 0xFFFF) + _ADLER_BASE - 1) % _ADLER_BASE
    sum2 = (sum2 + (adler1 >> 16) + (adler2 >> 16) + _ADLER_BASE - rem) % _ADLER_BASE
    return sum1 | (sum2 << 16)


def _chunk(handle: BinaryIO, tag: bytes, data: bytes | memoryview) -> None:
    handle.write(struct.pack(">I", len(data)))
    handle.write(tag)
    handle.write(data)
    handle.write(struct.pack(">I", zlib.crc32(data, zlib.crc32(tag)) & 0xFFFFFFFF))


def write_png(handle: BinaryIO, image: np.ndarray, level: int = 6, workers: int = 2) -> None:
    """Write `image` (H x W, H x W x 3 or x 4; uint8 or uint16; RGB order) as PNG."""
    if image.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG needs uint8 or uint16, got {image.dtype}")
    channels = 1 if image.ndim == 2 else image.shape[2]
    if channels not in _COLOUR_TYPE:
        raise ValueError(f"PNG needs 1, 3 or 4 channels, got {channels}")
    h, w = image.shape[:2]
    big_endian = image.dtype.newbyteorder(">")
    starts = list(range(0, h, BAND_ROWS))

    def pack(r0: int) -> tuple[bytes, int, int]:
        band = image[r0:r0 + BAND_ROWS]
        rows = np.zeros((band.shape[0], 1 + w * channels * image.dtype.itemsize), np.uint8)
        rows[:, 1:] = band.astype(big_endian).reshape(band.shape[0], -1).view(np.uint8)
        comp = zlib.compressobj(level, zlib.DEFLATED, -15, 9)
        last = r0 == starts[-1]
        data = comp.compress(rows) + comp.flush(zlib.Z_FINISH if last else zlib.Z_SYNC_FLUSH)
        return data, zlib.adler32(rows), rows.size

    handle.write(_SIGNATURE)
    _chunk(handle, b"IHDR", struct.pack(">IIBBBBB", w, h, 8 * image.dtype.itemsize,
                                        _COLOUR_TYPE[channels], 0, 0, 0))
    adler = 1
    first = True
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        for data, band_adler, length in pool.map(pack, starts):
            adler = adler32_combine(adler, band_adler, length)
            _chunk(handle, b"IDAT", (b"\x78\x01" + data) if first else data)
            first = False
    _chunk(handle, b"IDAT", struct.pack(">I", adler))
    _chunk(handle, b"IEND", b"")
