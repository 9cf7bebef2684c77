"""Decode a set of images into one bounded-memory stack for the solvers.

The stack keeps per image only the linear luma as uint16 (N x H x W: 287 MB for 8 x 18 MP;
load.py explains why luma), stored in row bands so a solver can release each band once it has
solved it (the outputs then grow into the memory the input gives back); one bit per image in
a per-pixel flag word (saturated or too dark: the solvers skip that sample); and one mean
colour (uint16 linear BGR, half size) from which the albedo's colour is taken: for a
Lambertian surface under white light every channel is albedo_c x shading, so the mean colour
divided by its luma is albedo_c / albedo_Y. The mean is accumulated in the files' code values
and linearised once at the end (for sRGB this keeps the chromaticity for the reason given in
load.py), then the ambient frame's colour is subtracted. Images are decoded by two worker
threads (OpenCV releases the GIL), so the transient memory is one decoded image per worker.

Above FLAG_BITS images (RTI domes: 40-150 lights, the .lp format up to 1000) a flag word per
pixel no longer fits one machine word, and the solvers' grouping by bit pattern no longer
pays: an unusable sample is then stored as 0 in the luma itself (0 is below the dark
threshold anyway), the flag array stays empty (`Stack.sentinel`), and the bands hold fewer
pixels so that a band's N x M working arrays stay cache-sized. The 8-bit colour sum is
accumulated in uint32 past 257 images (257 x 255 overflows uint16).

A light with several frames (capture.frames_per_led) is averaged in linear space, each frame
linearised first (the mean of a tone curve is not the tone curve of the mean), a pixel flagged
saturated where any frame clipped; averaging N frames divides the shot and read noise's
variance by N (EMVA 1288), which is what the fine capture mode is for.
"""

from __future__ import annotations

import mmap
import os
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from smartflash.core.errors import Cancelled
from smartflash.core.imagefiles import ROLE_RAW, file_role
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.load import (
    DEFAULT_OPTIONS,
    FULL_SCALE,
    Decoded,
    DecodeOptions,
    decode_image,
)
from smartflash.pipeline.photometry.parallel import run_parallel
from smartflash.pipeline.photometry.raw import as_shot_white_balance
from smartflash.pipeline.viewer.maps import frame_picture

MAX_IMAGES = 1000
FLAG_BITS = 64  # above this many images invalid samples are 0 in the luma (module docstring)
STACK_MEMORY_SHARE = 0.6  # the maps and the writers need the rest
Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class Thresholds:
    """Per-sample validity: saturated at `saturated` x full code, too dark below `dark` (linear,
    after ambient subtraction)."""

    saturated: float = 0.98
    dark: float = 0.002


@dataclass
class Stack:
    """Decoded input: luminance as row bands (band, N, rows, W) uint16 linear in one anonymous
    memory map; flags (H, W), bit k = sample k invalid; colour (h, w, 3) uint16 linear BGR
    mean over the images (half size); peak, where the loader kept it, the per-pixel maximum
    luminance (what the automatic mask thresholds)."""

    data: np.ndarray
    flags: np.ndarray
    colour: np.ndarray
    paths: list[Path]
    buffer: mmap.mmap | None = None
    released: set[int] = field(default_factory=set)
    peak: np.ndarray | None = None  # (H, W) brightest sample, kept while decoding
    # file name -> small 8-bit sRGB picture (BGR) of each frame decoded from sRGB codes, for
    # the viewer's frames strip (load_stack's picture_side)
    pictures: dict[str, np.ndarray] = field(default_factory=dict)
    linearisation: str = ""  # how the codes were made linear (load.Decoded.linearisation)
    notes: dict[str, str] = field(default_factory=dict)  # file name -> Decoded.note

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.flags.shape[0]), int(self.flags.shape[1])

    @property
    def count(self) -> int:
        return len(self.paths)

    @property
    def sentinel(self) -> bool:
        """Invalid samples are 0 in the luma instead of bits in `flags` (many images)."""
        return self.count > FLAG_BITS

    @property
    def band_rows(self) -> int:
        return int(self.data.shape[2])

    @property
    def band_count(self) -> int:
        return int(self.data.shape[0])

    def rows(self, index: int) -> tuple[int, int]:
        """Image rows r0:r1 of band `index`."""
        r0 = index * self.band_rows
        return r0, min(r0 + self.band_rows, self.shape[0])

    def band(self, index: int) -> np.ndarray:
        """(N, r1 - r0, W) luminance of band `index`."""
        if index in self.released:
            raise RuntimeError(f"stack band {index} was already released")
        r0, r1 = self.rows(index)
        return self.data[index, :, :r1 - r0]

    def release(self, index: int) -> None:
        """Give band `index`'s memory back to the system (a solver is done with it).

        Freed numpy arrays stay in the C heap; dropping the pages of the memory map
        (MADV_DONTNEED) lowers the resident size at once, so the outputs can grow into it.
        """
        self.released.add(index)
        if self.buffer is None or not hasattr(mmap, "MADV_DONTNEED"):
            return
        size = self.data[index].nbytes
        page = mmap.PAGESIZE
        start = -(-(index * size) // page) * page
        end = ((index + 1) * size // page) * page
        if end > start:
            self.buffer.madvise(mmap.MADV_DONTNEED, start, end - start)

    def image(self, k: int) -> np.ndarray:
        """Full (H, W) luminance of image k (for tests and small images)."""
        return np.concatenate([self.band(i)[k] for i in range(self.band_count)])


def _band_array(bands: int, n: int, rows: int, width: int) -> tuple[np.ndarray, mmap.mmap]:
    """A private anonymous map, populated at once where the system can (Linux MAP_POPULATE:
    one kernel call instead of a page fault per 4 KiB; shared anonymous maps cost twice as
    much again, being shared memory)."""
    size = bands * n * rows * width * 2
    flags = mmap.MAP_PRIVATE | getattr(mmap, "MAP_POPULATE", 0)
    buffer = mmap.mmap(-1, max(size, 1), flags=flags)
    data = np.frombuffer(buffer, np.uint16, bands * n * rows * width)
    return data.reshape(bands, n, rows, width), buffer


def band_rows_for(width: int, pixels: int = 1 << 16, count: int = 8) -> int:
    """Rows per band so a band holds about `pixels` pixels (cache-sized tiles) for 8 images,
    proportionally fewer for more images."""
    return max(1, pixels * 8 // max(8, count) // max(1, width))


def memory_bytes() -> int:
    """Physical memory of this machine (sysconf; 0 where it cannot say)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        return 0


def _check_stack_memory(folder: Path, n: int, shape: tuple[int, int], scale: int) -> None:
    """Refuse, before allocating it, a stack larger than STACK_MEMORY_SHARE of the memory:
    each image passed its own pixel limit (decode_guard), but dozens of them still can ask
    for more than the machine has (issue 12: eight 16000x16000 PNGs, a 4 GB stack)."""
    need = n * shape[0] * shape[1] * 2
    limit = int(STACK_MEMORY_SHARE * memory_bytes())
    if limit and need > limit:
        hint = "or " if scale >= 8 else f"with --preview-scale {scale * 2} or "
        raise SolveInputError(f"{folder}: {n} images of {shape[1]}x{shape[0]} need a "
                              f"{need / 1e9:.1f} GB stack, more than the {limit / 1e9:.1f} GB "
                              f"this machine allows; solve {hint}on a bigger machine")


def flag_dtype(count: int) -> type[np.unsignedinteger]:
    """Smallest unsigned type with one bit per image (uint8, unused, above FLAG_BITS)."""
    if FLAG_BITS < count <= MAX_IMAGES:
        return np.uint8
    for dtype in (np.uint8, np.uint16, np.uint32, np.uint64):
        if count <= np.iinfo(dtype).bits:
            return dtype
    raise ValueError(f"at most {MAX_IMAGES} images are supported, got {count}")


def flagged_shares(flags: np.ndarray, mask: np.ndarray, count: int) -> list[float]:
    """Per image, the share of the pixels in `mask` whose sample is flagged (saturated or too
    dark, so no solver uses it): the capture's exposure at a glance (result.json)."""
    inside = cv2.countNonZero(mask.view(np.uint8))
    if count > FLAG_BITS:
        return []  # the flags live in the luma (module docstring): not counted
    if not inside:
        return [0.0] * count
    if flags.dtype.itemsize <= 2:  # what OpenCV's bitwise operations take
        hits, out = [], np.empty_like(flags)
        for k in range(count):
            out.fill(0)
            cv2.bitwise_and(flags, 1 << k, dst=out, mask=mask.view(np.uint8))
            hits.append(cv2.countNonZero(out))
    else:
        hits = [int(np.count_nonzero((flags >> flags.dtype.type(k)) & 1 & mask))
                for k in range(count)]
    return [round(hit / inside, 6) for hit in hits]


def _check_like(decoded: Decoded, first: Decoded, same_kind: bool = True) -> None:
    if decoded.shape != first.shape:
        h, w = decoded.shape
        raise SolveInputError(f"{decoded.path}: size {w}x{h} differs from {first.path.name}'s "
                              f"{first.shape[1]}x{first.shape[0]}")
    if same_kind and decoded.is_srgb != first.is_srgb:
        raise SolveInputError(f"{decoded.path}: mixes 8-bit and 16-bit/RAW images "
                              f"with {first.path.name}")


Frames = Path | Sequence[Path]


def _group(item: Frames | str) -> list[Path]:
    return [Path(item)] if isinstance(item, str | Path) else [Path(p) for p in item]


def average_frames(paths: Sequence[Path], scale: int, saturated: float,
                   decode: Callable[[Path, int], Decoded] = decode_image) -> Decoded:
    """One light's frames decoded and averaged in linear space (a single frame as decoded);
    `saturated` x full code in any frame flags the pixel."""
    first = decode(paths[0], scale)
    if len(paths) == 1:
        return first
    grey_sum = np.zeros(first.grey.shape, np.float32)
    colour_sum = np.zeros(first.colour.shape, np.float32)
    clipped = np.zeros(first.grey.shape, np.uint8)
    for k, path in enumerate(paths):
        frame = first if k == 0 else decode(path, scale)
        _check_like(frame, first)
        cv2.accumulate(frame.linear(frame.grey), grey_sum)
        cv2.accumulate(frame.linear(frame.colour), colour_sum)
        cv2.bitwise_or(clipped, _invalid(frame, saturated, None), dst=clipped)
        del frame
    inverse = 1.0 / len(paths)
    grey = np.rint(cv2.multiply(grey_sum, inverse)).astype(np.uint16)
    colour = np.rint(cv2.multiply(colour_sum, inverse)).astype(np.uint16)
    return Decoded(first.path, grey, colour, is_srgb=False, saturated=clipped,
                   how=f"{first.linearisation}; the linear mean of {len(paths)} frames")


def session_options(first: Path, options: DecodeOptions) -> DecodeOptions:
    """`options` with the white balance fixed for all frames: for RAW without one given, the
    as-shot value of the first lit frame (DESIGN.md: one white balance per session)."""
    if options.white_balance is not None or file_role(first) != ROLE_RAW:
        return options
    return replace(options, white_balance=as_shot_white_balance(first))


def load_stack(paths: Sequence[Frames], ambient: Frames | None = None, scale: int = 1,
               thresholds: Thresholds = Thresholds(), progress: Progress | None = None,
               cancel: threading.Event | None = None, workers: int | None = None,
               keep_peak: bool = True, options: DecodeOptions = DEFAULT_OPTIONS,
               picture_side: int | None = None) -> Stack:
    """Decode `paths` (per light one file, or a list of its frames to average) and optional
    ambient frames into a Stack, linearised as `options` say; with `keep_peak` the per-pixel
    maximum (for the automatic mask) is kept while decoding; with `picture_side` a picture
    of that long side of every frame decoded from sRGB codes (Stack.pictures: the viewer
    shows the frames without decoding them again)."""
    groups = [_group(p) for p in paths]
    if groups and groups[0]:
        options = session_options(groups[0][0], options)

    notes: dict[str, str] = {}

    def decode(path: Path, size: int) -> Decoded:
        decoded = decode_image(path, size, options)
        if decoded.note is not None:
            notes[path.name] = decoded.note
        return decoded

    ambient_group = _group(ambient) if ambient is not None and ambient != [] else None
    paths = [g[0] for g in groups]
    if len(paths) < 3:
        raise SolveInputError(f"{paths[0].parent if paths else '.'}: need at least 3 images, "
                              f"got {len(paths)}")
    if len(paths) > MAX_IMAGES:
        raise SolveInputError(f"{paths[0].parent}: at most {MAX_IMAGES} images, got {len(paths)}")
    n = len(paths)
    lock = threading.Lock()
    ready = threading.Event()
    dark_code = int(round(thresholds.dark * FULL_SCALE))
    done = [0]
    own = threading.local()
    peaks: list[np.ndarray] = []
    pictures: dict[str, np.ndarray] = {}
    st: dict = {}  # what image 0 (and the ambient frame) set up for the others

    def keep_picture(decoded: Decoded) -> None:
        if picture_side is not None and decoded.is_srgb:
            pictures[decoded.path.name] = frame_picture(decoded.colour, picture_side)

    def setup(first: Decoded) -> None:
        """Arrays sized from image 0, the ambient frame subtracted from every image."""
        st["first"] = first
        if ambient_group is not None:
            amb = average_frames(ambient_group, scale, thresholds.saturated, decode)
            _check_like(amb, first, same_kind=False)
            keep_picture(amb)
            st["amb_grey"], st["amb_colour"] = amb.linear(amb.grey), amb.linear(amb.colour)
        shape = first.shape
        _check_stack_memory(paths[0].parent, n, shape, scale)
        st["rows"] = rows = band_rows_for(shape[1], count=n)
        st["data"], st["buffer"] = _band_array(-(-shape[0] // rows), n, rows, shape[1])
        st["flags"] = np.zeros(shape, flag_dtype(n))
        wide = first.is_srgb and n > 257  # 257 x 255 is the most a uint16 sum holds
        st["code_sum"] = np.zeros(first.colour.shape, np.uint32 if wide else np.uint16)

    def convert(k: int, decoded: Decoded) -> None:
        data, rows, flags, code_sum = st["data"], st["rows"], st["flags"], st["code_sum"]
        amb = st.get("amb_grey")
        grey = decoded.grey
        dark = None if amb is None and decoded.is_srgb else np.empty(grey.shape, np.uint8)
        if keep_peak and not hasattr(own, "peak"):  # one maximum per worker: no lock per band
            own.peak = np.zeros(grey.shape, np.uint16)
            with lock:
                peaks.append(own.peak)
        for i in range(data.shape[0]):
            r0 = i * rows
            dst = data[i, k, :min(rows, grey.shape[0] - r0)]
            src = grey[r0:r0 + dst.shape[0]]
            if decoded.is_srgb:
                cv2.LUT(src, decoded.lut, dst=dst)
            else:
                dst[...] = src
            if amb is not None:
                cv2.subtract(dst, amb[r0:r0 + dst.shape[0]], dst=dst)
            if keep_peak:
                top = own.peak[r0:r0 + dst.shape[0]]
                cv2.max(top, dst, dst=top)
            if dark is not None:
                cv2.compare(dst, dark_code, cv2.CMP_LT, dst=dark[r0:r0 + dst.shape[0]])
        bad = _invalid(decoded, thresholds.saturated, None if dark is not None else dark_code)
        if dark is not None:
            cv2.bitwise_or(bad, dark, dst=bad)
        if n > FLAG_BITS:  # the sample itself says it is unusable
            for i in range(data.shape[0]):
                r0 = i * rows
                dst = data[i, k, :min(rows, grey.shape[0] - r0)]
                dst[bad[r0:r0 + dst.shape[0]] != 0] = 0
        with lock:
            if n <= FLAG_BITS and flags.dtype.itemsize <= 2:  # what OpenCV's bitwise takes
                cv2.bitwise_or(flags, 1 << k, dst=flags, mask=bad)
            elif n <= FLAG_BITS:
                np.bitwise_or(flags, flags.dtype.type(1 << k), out=flags, where=bad != 0)
            if decoded.is_srgb:  # numpy's mixed-type add: a quarter of cv2.add's CPU here
                np.add(code_sum, decoded.colour, out=code_sum)
            else:
                cv2.addWeighted(code_sum, 1.0, decoded.colour, 1.0 / n, 0.0, dst=code_sum,
                                dtype=cv2.CV_16U)

    def job(k: int) -> None:
        if cancel is not None and cancel.is_set():
            raise Cancelled("solve cancelled while decoding")
        if k == 0:
            try:
                setup(average_frames(groups[0], scale, thresholds.saturated, decode))
            finally:
                ready.set()  # on failure too: the others stop waiting, image 0's error shows
        decoded = st["first"] if k == 0 else average_frames(groups[k], scale,
                                                             thresholds.saturated, decode)
        ready.wait()
        if "code_sum" not in st:
            return
        _check_like(decoded, st["first"])
        convert(k, decoded)
        keep_picture(decoded)
        with lock:
            done[0] += 1
            if progress is not None:
                progress(done[0] / n, f"decoded {decoded.path.name}")

    # Image 0 sizes the arrays; the other workers decode meanwhile instead of waiting for it.
    run_parallel(job, n, workers)
    first, data, flags, buffer = st["first"], st["data"], st["flags"], st["buffer"]
    code_sum, amb_colour = st["code_sum"], st.get("amb_colour")
    colour = _linear_mean(code_sum, n, first, amb_colour)
    peak = peaks[0] if peaks else None
    for other in peaks[1:]:
        cv2.max(peak, other, dst=peak)
    how = first.linearisation + ("; the ambient frame subtracted" if "amb_grey" in st else "")
    return Stack(data=data, flags=flags, colour=colour, paths=paths, buffer=buffer, peak=peak,
                 pictures=pictures, linearisation=how, notes=notes)


def _invalid(decoded: Decoded, saturated: float, dark_code: int | None) -> np.ndarray:
    """(H, W) uint8, 255 where the sample is unusable: luma or any colour channel at or above
    `saturated` x full code, or (where `dark_code` is given: sRGB, no ambient frame) linear
    luma below it, found by one look-up on the luma codes (the response curve is monotonic).
    Where the decoder marked what the sensor clipped (`decoded.saturated`), that is used."""
    limit = max(1, int(np.ceil(saturated * decoded.full_code)))
    if decoded.saturated is not None:
        bad = decoded.saturated.copy()
        if dark_code is not None:
            cv2.bitwise_or(bad, cv2.compare(decoded.linear(decoded.grey), dark_code,
                                            cv2.CMP_LT), dst=bad)
        return bad
    if dark_code is not None:
        codes = np.arange(256)
        table = np.where((codes >= limit) | (decoded.lut < dark_code), 255, 0).astype(np.uint8)
        bad = cv2.LUT(decoded.grey, table)
    else:
        bad = cv2.compare(decoded.grey, limit, cv2.CMP_GE)
    hot = cv2.bitwise_not(cv2.inRange(decoded.colour, (0, 0, 0), (limit - 1,) * 3))
    if not cv2.hasNonZero(hot):  # the usual case: no saturated colour, skip two full passes
        return bad
    h, w = decoded.shape
    if hot.shape != (h, w):
        hot = cv2.resize(hot, (w, h), interpolation=cv2.INTER_NEAREST)
    return cv2.bitwise_or(bad, hot, dst=bad)


def _linear_mean(code_sum: np.ndarray, n: int, first: Decoded, ambient: np.ndarray | None
                 ) -> np.ndarray:
    """Linear mean colour from the accumulated codes (sum for 8-bit codes, mean otherwise)."""
    if first.is_srgb:
        mean = (np.rint(code_sum / n).astype(np.uint8) if code_sum.dtype == np.uint32
                else cv2.convertScaleAbs(code_sum, alpha=1.0 / n))
        colour = first.linear(mean)
    else:
        colour = code_sum
    if ambient is not None:
        colour = cv2.subtract(colour, ambient)
    return colour


def downsample_stack(stack: Stack, factor: int) -> Stack:
    """A `factor` times smaller copy (area averages; a sample is flagged where any pixel of its
    block is), for the coarse iterations of the near-light solver."""
    h, w = stack.shape
    hc, wc = h // factor, w // factor
    if hc < 1 or wc < 1:
        raise ValueError(f"cannot reduce {w}x{h} by {factor}")
    n = stack.count
    rows = band_rows_for(wc)
    data, buffer = _band_array(-(-hc // rows), n, rows, wc)
    flags = np.zeros((hc, wc), stack.flags.dtype)
    for k in range(n):
        small = cv2.resize(stack.image(k)[:hc * factor, :wc * factor], (wc, hc),
                           interpolation=cv2.INTER_AREA)
        for i in range(data.shape[0]):
            part = small[i * rows:(i + 1) * rows]
            data[i, k, :part.shape[0]] = part
        bit = ((stack.flags[:hc * factor, :wc * factor] >> stack.flags.dtype.type(k)) & 1)
        hit = cv2.resize(bit.astype(np.float32), (wc, hc), interpolation=cv2.INTER_AREA) > 0
        flags |= hit.astype(flags.dtype) << flags.dtype.type(k)
    colour = cv2.resize(stack.colour, (max(1, wc // 2), max(1, hc // 2)),
                        interpolation=cv2.INTER_AREA)
    return Stack(data=data, flags=flags, colour=colour, paths=stack.paths, buffer=buffer,
                 linearisation=stack.linearisation, notes=stack.notes)
