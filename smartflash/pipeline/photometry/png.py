"""A minimal fast PNG encoder for large 8/16-bit images (ISO/IEC 15948, filter types 0 and 1).

OpenCV's encoder needs 2-4 s for an 18 MP 16-bit RGB normal map. Here row bands are made on
demand (the caller converts them from its float maps), packed
(filter byte + big-endian samples) and deflated independently on worker threads (zlib releases
the GIL); every band but the last ends on a byte boundary with a sync flush, so the raw deflate
pieces concatenate into one zlib stream, written as consecutive IDAT chunks, and the Adler-32
of the whole is combined from the bands' (zlib's adler32_combine). `level` 0 stores the rows
uncompressed, as stored deflate blocks made here without copying the data: for noisy 16-bit
maps deflate saves only 10-30 % and costs seconds per 18 MP. Compressed (`level` >= 1), every
row is Sub-filtered (type 1: each byte minus the byte one pixel to its left, modulo 256), which
turns a smooth map into small differences deflate packs to a third or less at level 1.
"""

from __future__ import annotations

import struct
import zlib
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import BinaryIO

import numpy as np

from smartflash.core.atomic import EarlyWriteback
from smartflash.pipeline.photometry.parallel import cpu_workers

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


STORED_MAX = 65535  # bytes of one stored deflate block (RFC 1951, 3.2.4)
_IDAT_CRC = zlib.crc32(b"IDAT")


def _stored_chunks(raw: memoryview, last: bool) -> list[tuple[bytes, memoryview, int]]:
    """`raw` as stored deflate blocks, one IDAT chunk each: (block header, data, chunk CRC).

    A stored block is a 5-byte header and the bytes themselves, so the data is never copied
    (zlib at level 0 copies it and takes three times as long as the CRC)."""
    chunks = []
    for start in range(0, len(raw), STORED_MAX):
        piece = raw[start:start + STORED_MAX]
        final = last and start + STORED_MAX >= len(raw)
        header = struct.pack("<BHH", int(final), len(piece), len(piece) ^ 0xFFFF)
        chunks.append((header, piece, zlib.crc32(piece, zlib.crc32(header, _IDAT_CRC))))
    return chunks



def write_png_bands(handle: BinaryIO, shape: tuple[int, ...], dtype: np.dtype,
                    band: Callable[[int, int], np.ndarray], level: int = 6,
                    workers: int | None = None) -> None:
    """Write a PNG of `shape` (H, W) or (H, W, C) whose rows r0:r1 `band(r0, r1)` returns
    (RGB order, uint8 or uint16), so the whole image never has to exist at once; bands are
    packed on `workers` threads (None: parallel.cpu_workers())."""
    dtype = np.dtype(dtype)
    if dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG needs uint8 or uint16, got {dtype}")
    channels = 1 if len(shape) == 2 else shape[2]
    if channels not in _COLOUR_TYPE:
        raise ValueError(f"PNG needs 1, 3 or 4 channels, got {channels}")
    h, w = shape[:2]
    big_endian = dtype.newbyteorder(">")
    starts = list(range(0, h, BAND_ROWS))

    def pack(r0: int) -> tuple[list[tuple[bytes, memoryview, int]], int, int]:
        rows_in = band(r0, min(r0 + BAND_ROWS, h))
        rows = np.empty((rows_in.shape[0], 1 + w * channels * dtype.itemsize), np.uint8)
        rows[:, 0] = 0 if level == 0 else 1  # filter type: 0 (none) stored, 1 (Sub) deflated
        # One pass: the byte swap to PNG's big-endian order is the copy into the rows.
        rows[:, 1:].view(big_endian)[...] = rows_in.reshape(rows_in.shape[0], -1)
        if level > 0:
            bpp = channels * dtype.itemsize
            body = rows[:, 1:]
            np.subtract(body[:, bpp:], body[:, :-bpp], out=body[:, bpp:])  # right to left
        raw = memoryview(rows).cast("B")
        last = r0 == starts[-1]
        if level == 0:
            chunks = _stored_chunks(raw, last)
        else:
            comp = zlib.compressobj(level, zlib.DEFLATED, -15, 9)
            data = comp.compress(raw) + comp.flush(zlib.Z_FINISH if last else zlib.Z_SYNC_FLUSH)
            chunks = [(b"", memoryview(data), zlib.crc32(data, _IDAT_CRC))]
        return chunks, zlib.adler32(raw), len(raw)

    handle.write(_SIGNATURE)
    _chunk(handle, b"IHDR", struct.pack(">IIBBBBB", w, h, 8 * dtype.itemsize,
                                        _COLOUR_TYPE[channels], 0, 0, 0))
    _chunk(handle, b"IDAT", b"\x78\x01")  # the zlib header, alone in the first IDAT
    adler = 1
    writeback = EarlyWriteback(handle)
    workers = max(1, workers or cpu_workers())
    window = 2 * workers  # bands in flight: bounds the memory of finished pieces
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending: deque[Future] = deque(pool.submit(pack, r0) for r0 in starts[:window])
        for index in range(len(starts)):
            chunks, band_adler, length = pending.popleft().result()
            if index + window < len(starts):
                pending.append(pool.submit(pack, starts[index + window]))
            adler = adler32_combine(adler, band_adler, length)
            for header, data, crc in chunks:
                handle.write(struct.pack(">I", len(header) + len(data)))
                handle.write(b"IDAT")
                handle.write(header)
                handle.write(data)
                handle.write(struct.pack(">I", crc & 0xFFFFFFFF))
            writeback()
    _chunk(handle, b"IDAT", struct.pack(">I", adler))
    _chunk(handle, b"IEND", b"")


def write_png(handle: BinaryIO, image: np.ndarray, level: int = 6,
              workers: int | None = None) -> None:
    """Write `image` (H x W, H x W x 3 or x 4; uint8 or uint16; RGB order) as PNG."""
    write_png_bands(handle, image.shape, image.dtype, lambda r0, r1: image[r0:r1], level,
                    workers)
