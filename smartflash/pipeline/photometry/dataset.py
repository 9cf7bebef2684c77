"""Solve input folders: the prototype's plain layout and the appliance's session folders.

Plain layout: images named by light index, `0.JPG` ... `N-1.JPG` (any extension case, JPEG,
PNG, TIFF or RAW), `lights.txt` (one direction per line, photometric frame), optional
`mask.png` and optional `ambient.<ext>` (all lights off). `0.dng` beside `0.jpg` is one frame
in two files (DESIGN.md): one file per role (raw, jpeg, image) and index.

Session folder: `session.json` with `"images": [{"file": ..., "led": k or null, "frame": r,
"role": ...}, ...]` (docs/session-format.md; format 1 without frame and role); the entries
whose `led` is null are the ambient frames. Directions come from `--lights`, else the
manifest's optional `"lights_file"` (a name inside the folder), else `lights.txt`. Light line k
belongs to LED k. A manifest `"mask_file"` names an optional mask.

Of the files of a frame one role is solved, the same for every frame of the folder: the first
of `prefer` that every frame has (RAW first for the solve: DESIGN.md; JPEG first for quick
previews). Several frames of one LED are all listed, to be averaged at load time.
"""

from __future__ import annotations

import os
import re
import stat
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from smartflash.core.atomic import sha256_file
from smartflash.core.documents import load_json
from smartflash.core.imagefiles import IMAGE_SUFFIXES, SOLVE_PREFERENCE, file_role
from smartflash.core.session import Frame, SessionError, check_manifest, frames_of, record_name
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.lights import is_lp, read_lp

MANIFEST = "session.json"
LIGHTS_NAME = "lights.txt"
MASK_NAME = "mask.png"
_INDEXED = re.compile(r"^([0-9]+)$")  # ASCII digits only: int() also reads "٧" and "0_7"


@dataclass
class SolveInput:
    """What a folder holds: lit images in light order (the first frame of each LED), their
    LED numbers, optional ambient frame, the lights file (if any) and the mask file (if any);
    `frames` every frame of each LED and `ambient_frames` every ambient frame (in the chosen
    `role`), to be averaged."""

    folder: Path
    images: list[Path]
    leds: list[int]
    ambient: Path | None
    lights_file: Path | None
    mask_file: Path | None
    manifest: dict | None = None
    frames: list[list[Path]] = field(default_factory=list)
    ambient_frames: list[Path] = field(default_factory=list)
    role: str | None = None
    digests: dict[str, str] = field(default_factory=dict)  # verified sha256 by file name

    def __post_init__(self) -> None:
        if not self.frames:
            self.frames = [[p] for p in self.images]
        if not self.ambient_frames and self.ambient is not None:
            self.ambient_frames = [self.ambient]


def _existing(path: Path) -> Path | None:
    """`path` when it exists; an error when it exists but is no regular file (a FIFO or a
    device named mask.png must not be silently skipped, nor read)."""
    if not os.path.lexists(path):
        return None
    if not path.is_file():
        raise SolveInputError(f"{path}: is not a regular file")
    return path


def _plain_frames(folder: Path) -> list[Frame]:
    """Frames of a plain folder: `k.<ext>` (LED k) and `ambient.<ext>`, one file per role."""
    frames: dict[int | None, Frame] = {}
    for entry in sorted(folder.iterdir()):
        if not entry.is_file() or entry.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        stem = entry.stem.lower()
        if stem != "ambient" and not _INDEXED.match(stem):
            continue
        role = file_role(entry.name)
        led = None if stem == "ambient" else int(stem)
        frame = frames.setdefault(led, Frame(led, 0, {}))
        if role in frame.files:
            what = "the ambient frame" if frame.led is None else f"light {frame.led}"
            raise SolveInputError(f"{folder}: several images for {what}: "
                                  f"{frame.files[role]}, {entry.name}")
        frame.files[role] = entry.name
    return list(frames.values())


def choose_role(frames: list[Frame], prefer: tuple[str, ...], where: Path) -> str:
    """The first role of `prefer` that every frame has."""
    for role in prefer:
        if all(role in f.files for f in frames):
            return role
    kinds = sorted({"+".join(sorted(f.files)) for f in frames})
    raise SolveInputError(f"{where}: the frames share no file type (they hold "
                          f"{', '.join(kinds)}): keep the same files for every frame")


def _from_frames(folder: Path, frames: list[Frame], prefer: tuple[str, ...], where: Path,
                 manifest: dict | None) -> SolveInput:
    """Lit frames by LED (all repetitions) and the ambient ones, in the chosen role."""
    if not frames:
        raise SolveInputError(f"{where}: no images named by light index (0.jpg, 1.jpg, ...)")
    role = choose_role(frames, prefer, where)
    lit: dict[int, list[Path]] = {}
    ambient: list[Path] = []
    for frame in sorted(frames, key=lambda f: f.index):
        path = folder / frame.files[role]
        (ambient if frame.led is None else lit.setdefault(frame.led, [])).append(path)
    order = sorted(lit)
    lists = [lit[k] for k in order]
    return SolveInput(folder=folder, images=[f[0] for f in lists], leds=order,
                      ambient=ambient[0] if ambient else None, lights_file=None,
                      mask_file=None, manifest=manifest, frames=lists,
                      ambient_frames=ambient, role=role)


def _plain(folder: Path, prefer: tuple[str, ...]) -> SolveInput:
    frames = _plain_frames(folder)
    if not any(f.led is not None for f in frames):
        raise SolveInputError(f"{folder}: no images named by light index (0.jpg, 1.jpg, ...)")
    result = _from_frames(folder, frames, prefer, folder, None)
    indexed = result.leds
    missing = sorted(set(range(max(indexed) + 1)) - set(indexed))
    if missing:
        raise SolveInputError(f"{folder}: image for light {missing[0]} is missing "
                              f"(have {len(indexed)} images up to {max(indexed)})")
    result.lights_file = _existing(folder / LIGHTS_NAME)
    result.mask_file = _existing(folder / MASK_NAME)
    return result


def _session(folder: Path, prefer: tuple[str, ...]) -> SolveInput:
    source = folder / MANIFEST
    manifest = check_manifest(load_json(source, SolveInputError, what="manifest"), source,
                              SolveInputError)
    records = manifest["images"]
    try:
        frames = frames_of(manifest)
    except SessionError as err:
        raise SolveInputError(f"{source}: {err}") from None
    if not any(f.led is not None for f in frames):
        raise SolveInputError(f"{source}: no images of lit LEDs")
    named: dict[str, str] = {}
    for frame in frames:
        for name in frame.files.values():
            _inside(folder, name, source, "image")
            first = named.get(record_name(name))
            named[record_name(name)] = name
            if first is not None:
                raise SolveInputError(f"{source}: {first!r} and {name!r} name one file for two "
                                      "frames (each frame needs its own image)")
    result = _from_frames(folder, frames, prefer, source, manifest)
    lights_name = manifest.get("lights_file")
    mask_name = manifest.get("mask_file")
    result.lights_file = (_inside(folder, lights_name, source, "lights_file")
                          if isinstance(lights_name, str) else _existing(folder / LIGHTS_NAME))
    result.mask_file = (_inside(folder, mask_name, source, "mask_file")
                        if isinstance(mask_name, str) else _existing(folder / MASK_NAME))
    _verify_checksums(result, records, source)
    return result


def _inside(folder: Path, name: str, source: Path, what: str) -> Path:
    """`name` from the manifest as a path inside `folder`; refused when it leads out of it
    (absolute, `..`, a symlink pointing elsewhere) or is there but not a regular file (a FIFO
    would hang the solve, /dev/zero fill the memory: issue 12)."""
    path = folder / name
    if not name or Path(name).is_absolute() or ".." in Path(name).parts:
        raise SolveInputError(f"{source}: {what} {name!r} must be a file name inside the "
                              "session folder")
    try:
        real = path.resolve(strict=True)
    except FileNotFoundError:
        return path  # reported as missing where it is needed
    except (OSError, RuntimeError) as err:  # a symlink loop
        raise SolveInputError(f"{source}: {what} {name!r} cannot be resolved ({err})") from None
    if not real.is_relative_to(folder.resolve()):
        raise SolveInputError(f"{source}: {what} {name!r} leads outside the session folder "
                              f"(to {real})")
    if not stat.S_ISREG(os.stat(real).st_mode):
        raise SolveInputError(f"{path}: {what} is not a regular file")
    return path


def _name(folder: Path, path: Path) -> str:
    return record_name(path.relative_to(folder).as_posix())


def _verify_checksums(result: SolveInput, records: list, source: Path) -> None:
    """Every file the solve will read must match the sha256 the capture recorded: a file
    damaged on the card since would otherwise be solved as data. Two threads (hashlib
    releases the GIL); the decode then reads the files from the page cache."""
    expected = {record_name(r["file"]): r["sha256"] for r in records if "sha256" in r}
    paths = [p for p in [*(q for frames in result.frames for q in frames),
                         *result.ambient_frames]
             if _name(result.folder, p) in expected and p.is_file()]
    with ThreadPoolExecutor(max_workers=2) as pool:
        digests = list(pool.map(sha256_file, paths))
    for path, digest in zip(paths, digests, strict=True):
        if digest != expected[_name(result.folder, path)]:
            raise SolveInputError(f"{path}: sha256 does not match {source.name} (damaged or "
                                  "changed since the capture)")
    result.digests = {_name(result.folder, p): d for p, d in zip(paths, digests, strict=True)}


def _from_lp(folder: Path, lp: Path) -> SolveInput:
    """The images an RTI .lp file names, in its order, in `folder` (lp_image; no ambient
    frame: RTI captures have none); the folder's mask.png is used if there."""
    names, _ = read_lp(lp)
    images = [lp_image(folder, name, lp) for name in names]
    seen: dict[Path, int] = {}
    for k, image in enumerate(images):
        first = seen.setdefault(image.resolve(), k)
        if first != k:
            raise SolveInputError(f"{lp}: entries {first + 1} and {k + 1} name the same "
                                  f"image {image.name} (each light needs its own image)")
    return SolveInput(folder=folder, images=images, leds=list(range(len(images))),
                      ambient=None, lights_file=lp, mask_file=_existing(folder / MASK_NAME))


def lp_image(folder: Path, name: str, source: Path) -> Path:
    """The file in `folder` an .lp line names: the longest tail of the name's path that is a
    file below `folder`, the whole name first. Backslashes separate folders too (Windows
    tools). So a relative name is read as given; RTIBuilder's absolute paths of the machine
    that built the project (C:\\RTI\\coin\\jpeg-exports\\IMG_0001.jpg) find
    jpeg-exports/IMG_0001.jpg below a project folder, or IMG_0001.jpg in the image folder;
    and no tail holds "..", so an .lp never reads outside `folder`."""
    parts = [part for part in name.replace("\\", "/").split("/") if part not in ("", ".")]
    tails = [folder.joinpath(*parts[i:]) for i in range(len(parts)) if ".." not in parts[i:]]
    if not tails:
        raise SolveInputError(f"{source}: the image name {name!r} names no file")
    root = folder.resolve()
    for candidate in tails:
        if candidate.is_file():
            real = candidate.resolve()
            if not real.is_relative_to(root):
                raise SolveInputError(f"{source}: the image {name!r} leads outside {folder} "
                                      f"(a link to {real})")
            return candidate
    absolute = name.startswith(("/", "\\")) or ":" in parts[0]  # of another machine
    raise SolveInputError(f"{tails[-1] if absolute else tails[0]}: image file not found "
                          f"({source.name} names {name!r})")


def read_folder(folder: str | Path, prefer: tuple[str, ...] = SOLVE_PREFERENCE,
                lights: object = None) -> SolveInput:
    """Describe a solve input folder (session if it has session.json, else the plain layout),
    taking of each frame the file of the first role in `prefer` that every frame has; with
    `lights` an .lp file, its names pick the images and their order instead."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SolveInputError(f"{folder}: not a folder")
    if is_lp(lights):
        result = _from_lp(folder, Path(lights))  # type: ignore[arg-type]
    else:
        result = (_session(folder, prefer) if (folder / MANIFEST).is_file()
                  else _plain(folder, prefer))
    for path in [p for frames in result.frames for p in frames] + result.ambient_frames:
        if not path.is_file():
            raise SolveInputError(f"{path}: image file not found")
    if len(result.images) < 3:
        raise SolveInputError(f"{folder}: need at least 3 lit images, got {len(result.images)}")
    return result
