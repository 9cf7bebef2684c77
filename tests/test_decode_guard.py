"""Issue 12.3/12.4/12.6: a lying header never allocates, corrupt JPEG data is an error while
harmless camera warnings are not, and only regular files are read."""

from __future__ import annotations

import os
import resource
import struct
import threading
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from smartflash.pipeline import decode_guard
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.images import read_grey8
from smartflash.pipeline.decode_guard import (
    CORRUPT_JPEG_WARNINGS,
    HARMLESS_JPEG_WARNINGS,
    MAX_PIXELS,
    header_size,
    jpeg_warning_is_corrupt,
)
from smartflash.pipeline.photometry import load, stack
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.lights import read_lights
from smartflash.pipeline.photometry.load import decode_image
from smartflash.pipeline.photometry.mask import decode_mask
from smartflash.pipeline.photometry.stack import load_stack

needs_turbo = pytest.mark.skipif(load.turbo_decoder() is None,
                                 reason="libturbojpeg not installed")


def _noise(h: int = 96, w: int = 128, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (5, 5), 0)
    return base


def _jpeg(h: int = 96, w: int = 128, seed: int = 1) -> bytes:
    return cv2.imencode(".jpg", _noise(h, w, seed), [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()


def _lying_jpeg(width: int, height: int) -> bytes:
    data = bytearray(_jpeg())
    at = data.index(b"\xff\xc0")
    data[at + 5:at + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def _png(image: np.ndarray) -> bytes:
    return cv2.imencode(".png", image)[1].tobytes()


def _lying_png(width: int, height: int) -> bytes:
    data = bytearray(_png(np.zeros((8, 8), np.uint8)))
    data[16:24] = struct.pack(">II", width, height)
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))  # a valid IHDR CRC
    return bytes(data)


def _lying_tiff(width: int, height: int, big: bool = False) -> bytes:
    """A little-endian TIFF (or BigTIFF) whose IFD0 states `width` x `height`."""
    if not big:
        entries = [(256, 4, 1, width), (257, 4, 1, height), (258, 3, 1, 8),
                   (259, 3, 1, 1), (262, 3, 1, 1), (273, 4, 1, 8), (277, 3, 1, 1),
                   (278, 4, 1, height), (279, 4, 1, 64)]
        ifd = struct.pack("<H", len(entries)) + b"".join(
            struct.pack("<HHII", *e) for e in entries) + b"\0\0\0\0"
        return b"II*\0" + struct.pack("<I", 8 + 64) + b"\0" * 64 + ifd
    entries = [(256, 16, 1, width), (257, 16, 1, height)]
    ifd = struct.pack("<Q", len(entries)) + b"".join(
        struct.pack("<HHQQ", *e) for e in entries) + b"\0" * 8
    return b"II+\0" + struct.pack("<HHQ", 8, 0, 16) + ifd


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# -- 12.3 lying headers -------------------------------------------------------------------
@pytest.mark.parametrize("scale", [1, 4])
def test_a_6kb_jpeg_claiming_60000x60000_is_refused_before_allocating(tmp_path, scale):
    path = tmp_path / "0.jpg"
    path.write_bytes(_lying_jpeg(60000, 60000))
    assert path.stat().st_size < 20_000
    before = _peak_rss_mb()
    with pytest.raises(SolveInputError, match=r"60000x60000 = 3600 MP, above the 150 MP"):
        decode_image(path, scale)
    assert _peak_rss_mb() - before < 50


def test_a_png_claiming_60000x60000_is_one_error_not_a_cv2_traceback(tmp_path):
    path = tmp_path / "0.png"
    path.write_bytes(_lying_png(60000, 60000))
    with pytest.raises(SolveInputError, match="3600 MP"):
        decode_image(path)
    with pytest.raises(SolveInputError, match="3600 MP"):
        decode_mask(path)


@pytest.mark.parametrize("big", [False, True])
def test_a_tiff_header_is_checked(tmp_path, big):
    path = tmp_path / "0.tif"
    path.write_bytes(_lying_tiff(40000, 40000, big))
    assert header_size(path.read_bytes()) == (40000, 40000)
    with pytest.raises(SolveInputError, match="1600 MP"):
        decode_image(path)


def test_header_sizes_match_what_opencv_decodes(tmp_path):
    image = _noise(37, 53)
    for ext in (".jpg", ".png", ".tif"):
        data = cv2.imencode(ext, image)[1].tobytes()
        assert header_size(data) == (53, 37), ext
    assert header_size(b"GIF89a....") is None
    assert header_size(_lying_jpeg(60000, 100)) == (60000, 100)


def test_calibration_reads_check_the_header_too(tmp_path):
    path = tmp_path / "pose.jpg"
    path.write_bytes(_lying_jpeg(60000, 60000))
    with pytest.raises(CalibrationError, match="3600 MP"):
        read_grey8(path)


def test_a_raw_file_is_checked_on_libraw_sizes_before_demosaicing(tmp_path, monkeypatch):
    import rawpy

    class Sizes:
        raw_width, raw_height = 60000, 60000

    class Raw:
        sizes = Sizes()

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def close(self):
            pass

        def postprocess(self, **kwargs):
            raise AssertionError("demosaiced a 3600 MP raw")

    monkeypatch.setattr(rawpy, "imread", lambda path: Raw())
    path = tmp_path / "0.dng"
    path.write_bytes(b"II*\0fake")
    with pytest.raises(SolveInputError, match="3600 MP"):
        decode_image(path)


def test_eight_16000x16000_pngs_never_allocate_a_stack(tmp_path):
    paths = []
    for k in range(8):
        paths.append(tmp_path / f"{k}.png")
        paths[-1].write_bytes(_lying_png(16000, 16000))
    with pytest.raises(SolveInputError, match="256 MP"):
        load_stack(paths)


def test_the_stack_total_is_checked_before_it_is_allocated(tmp_path, monkeypatch):
    """Images each within the pixel limit, but together more than the memory allows."""
    paths = []
    for k in range(8):
        paths.append(tmp_path / f"{k}.png")
        cv2.imwrite(str(paths[-1]), _noise(300, 400, k))
    monkeypatch.setattr(stack, "memory_bytes", lambda: 2_000_000)  # 1.2 MB allowed
    allocated = []
    monkeypatch.setattr(stack, "_band_array", lambda *a: allocated.append(a))
    with pytest.raises(SolveInputError, match=r"8 images of 400x300 need a 0.0 GB stack"):
        load_stack(paths)
    assert allocated == []
    monkeypatch.undo()
    assert load_stack(paths).shape == (300, 400)


# -- 12.4 corrupt JPEG data ---------------------------------------------------------------
SAMPLE_WARNINGS = {
    "premature end": "Premature end of JPEG file",
    "bad Huffman code": "Corrupt JPEG data: bad Huffman code",
    "premature end of data segment": "Corrupt JPEG data: premature end of data segment",
    "corrupt marker": "Corrupt JPEG data: found marker 0xd3 instead of RST2",
    "bad arithmetic code": "Corrupt JPEG data: bad arithmetic code",
    "bad progression": "Inconsistent progression sequence for component 0 coefficient 1",
    "extraneous bytes": "Corrupt JPEG data: 3 extraneous bytes before marker 0xd9",
    "unknown JFIF revision": "Warning: unknown JFIF revision number 3.01",
    "thumbnail size": "Warning: thumbnail image size does not match data length 10",
    "unknown Adobe transform": "Unknown Adobe color transform code 7",
}


@pytest.mark.parametrize("name", sorted(CORRUPT_JPEG_WARNINGS))
def test_corrupt_data_warnings_are_errors(name):
    assert jpeg_warning_is_corrupt(SAMPLE_WARNINGS[name])


@pytest.mark.parametrize("name", sorted(HARMLESS_JPEG_WARNINGS))
def test_harmless_camera_warnings_are_not(name):
    assert not jpeg_warning_is_corrupt(SAMPLE_WARNINGS[name])


def test_extraneous_bytes_are_judged_by_where_and_how_many():
    """Junk before a header marker is harmless; before EOI, many bytes that are not padding
    are what a decoder thrown out of step by damaged data leaves unread."""
    assert not jpeg_warning_is_corrupt("Corrupt JPEG data: 1200 extraneous bytes before "
                                       "marker 0xdb")
    assert not jpeg_warning_is_corrupt("Corrupt JPEG data: 2 extraneous bytes before marker "
                                       "0xd9")
    assert jpeg_warning_is_corrupt("Corrupt JPEG data: 98 extraneous bytes before marker 0xd9")
    assert jpeg_warning_is_corrupt("Corrupt JPEG data: 9 extraneous bytes before marker 0xd4")
    padded = b"\xff\xd8" + b"x" * 50 + b"\0" * 98 + b"\xff\xd9" + b"\0" * 30
    assert not jpeg_warning_is_corrupt(
        "Corrupt JPEG data: 98 extraneous bytes before marker 0xd9", padded)


def test_an_unknown_warning_counts_as_corrupt():
    assert jpeg_warning_is_corrupt("Some new libjpeg complaint")
    assert set(SAMPLE_WARNINGS) == set(CORRUPT_JPEG_WARNINGS) | set(HARMLESS_JPEG_WARNINGS)


def _scrambled(data: bytes, seed: int) -> bytes:
    """Bytes scrambled in the middle of the entropy-coded data, the end marker kept."""
    rng = np.random.default_rng(seed)
    out = bytearray(data)
    start = data.index(b"\xff\xda") + 20
    for i in range(start + 200, start + 240):
        out[i] = int(rng.integers(0, 255))
    assert out.endswith(b"\xff\xd9")
    return bytes(out)


@needs_turbo
@pytest.mark.parametrize("scale", [1, 2, 4])
@pytest.mark.parametrize("seed", range(4))
def test_scrambled_jpeg_data_is_an_error(tmp_path, seed, scale):
    path = tmp_path / "2.jpg"
    path.write_bytes(_scrambled(_jpeg(256, 320, seed), seed))
    with pytest.raises(SolveInputError, match=r"2\.jpg: corrupt JPEG data \(Corrupt JPEG data"):
        decode_image(path, scale)


@needs_turbo
def test_extraneous_bytes_before_a_marker_are_harmless(tmp_path):
    """Junk between the last scan and EOI (camera firmware, padding) decodes to the same
    pixels, with libjpeg's 'extraneous bytes before marker 0xd9' warning."""
    clean = _jpeg()
    (tmp_path / "a.jpg").write_bytes(clean)
    (tmp_path / "b.jpg").write_bytes(clean[:-2] + b"\x12\x34\x56" + clean[-2:])
    (tmp_path / "c.jpg").write_bytes(clean[:-2] + b"\0" * 300 + clean[-2:])
    at = clean.index(b"\xff\xdb")
    (tmp_path / "d.jpg").write_bytes(clean[:at] + b"junk" * 100 + clean[at:])
    a = decode_image(tmp_path / "a.jpg")
    for name in "bcd":
        b = decode_image(tmp_path / f"{name}.jpg")
        assert np.array_equal(a.grey, b.grey) and np.array_equal(a.colour, b.colour), name


@needs_turbo
def test_the_strict_decoder_is_thread_safe(tmp_path):
    """Two decode workers at once: one file corrupt, one clean; each gets its own outcome."""
    good, bad = tmp_path / "0.jpg", tmp_path / "1.jpg"
    good.write_bytes(_jpeg(256, 320, 5))
    bad.write_bytes(_scrambled(_jpeg(256, 320, 6), 6))
    outcomes: dict[str, list] = {"good": [], "bad": []}

    def run(path: Path, key: str) -> None:
        for _ in range(20):
            try:
                decode_image(path)
                outcomes[key].append("ok")
            except SolveInputError:
                outcomes[key].append("error")

    threads = [threading.Thread(target=run, args=(good, "good")),
               threading.Thread(target=run, args=(bad, "bad"))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert outcomes == {"good": ["ok"] * 20, "bad": ["error"] * 20}


# -- 12.6 only regular files --------------------------------------------------------------
def test_a_fifo_mask_or_lights_file_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "mask.png"
    os.mkfifo(fifo)
    result: list = []

    def read() -> None:
        for call in (lambda: decode_mask(fifo), lambda: read_lights(fifo)):
            try:
                call()
            except SolveInputError as err:
                result.append(str(err))

    worker = threading.Thread(target=read, daemon=True)
    worker.start()
    worker.join(5)
    assert not worker.is_alive(), "reading a FIFO blocked"
    assert result == [f"{fifo}: mask file is not a regular file (a FIFO)",
                      f"{fifo}: lights file is not a regular file (a FIFO)"]


def test_dev_zero_as_lights_file_is_refused():
    with pytest.raises(SolveInputError, match="not a regular file .a character device."):
        read_lights(Path("/dev/zero"))


def test_an_oversized_lights_file_is_refused(tmp_path):
    path = tmp_path / "lights.txt"
    path.write_bytes(b"0 0 1\n" * 400_000)
    with pytest.raises(SolveInputError, match="more than the 1048576"):
        read_lights(path)


def test_limits_are_those_documented():
    assert MAX_PIXELS == 150_000_000 and decode_guard.MAX_PIXELS == MAX_PIXELS
