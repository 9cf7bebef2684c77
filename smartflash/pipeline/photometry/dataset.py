"""Solve input folders: the prototype's plain layout and the appliance's session folders.

Plain layout: images named by light index, `0.JPG` ... `N-1.JPG` (any extension case, JPEG,
PNG, TIFF or RAW), `lights.txt` (one direction per line, photometric frame), optional
`mask.png` and optional `ambient.<ext>` (all lights off).

Session folder: `session.json` with `"images": [{"file": ..., "led": k or null}, ...]`; the
entry whose `led` is null is the ambient frame. Directions come from `--lights`, else the
manifest's optional `"lights_file"` (a name inside the folder), else `lights.txt`. Light line k
belongs to LED k. A manifest `"mask_file"` names an optional mask.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.load import IMAGE_SUFFIXES

MANIFEST = "session.json"
LIGHTS_NAME = "lights.txt"
MASK_NAME = "mask.png"
_INDEXED = re.compile(r"^(\d+)$")


@dataclass
class SolveInput:
    """What a folder holds: lit images in light order, their LED numbers, optional ambient
    frame, the lights file (if any) and the mask file (if any)."""

    folder: Path
    images: list[Path]
    leds: list[int]
    ambient: Path | None
    lights_file: Path | None
    mask_file: Path | None
    manifest: dict | None = None


def _existing(path: Path) -> Path | None:
    return path if path.is_file() else None


def _image_files(folder: Path) -> dict[str, list[Path]]:
    found: dict[str, list[Path]] = {}
    for entry in folder.iterdir():
        if entry.is_file() and entry.suffix.lower() in IMAGE_SUFFIXES:
            found.setdefault(entry.stem.lower(), []).append(entry)
    return found


def _plain(folder: Path) -> SolveInput:
    files = _image_files(folder)
    indexed: dict[int, Path] = {}
    for stem, paths in files.items():
        if _INDEXED.match(stem):
            if len(paths) > 1:
                names = ", ".join(sorted(p.name for p in paths))
                raise SolveInputError(f"{folder}: several images for light {int(stem)}: {names}")
            indexed[int(stem)] = paths[0]
    if not indexed:
        raise SolveInputError(f"{folder}: no images named by light index (0.jpg, 1.jpg, ...)")
    missing = sorted(set(range(max(indexed) + 1)) - set(indexed))
    if missing:
        raise SolveInputError(f"{folder}: image for light {missing[0]} is missing "
                              f"(have {len(indexed)} images up to {max(indexed)})")
    ambient = files.get("ambient")
    order = sorted(indexed)
    return SolveInput(folder=folder, images=[indexed[k] for k in order], leds=order,
                      ambient=ambient[0] if ambient else None,
                      lights_file=_existing(folder / LIGHTS_NAME),
                      mask_file=_existing(folder / MASK_NAME))


def _session(folder: Path) -> SolveInput:
    source = folder / MANIFEST
    try:
        manifest = json.loads(source.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise SolveInputError(f"{source}: not readable JSON ({err})") from None
    records = manifest.get("images") if isinstance(manifest, dict) else None
    if not isinstance(records, list):
        raise SolveInputError(f"{source}: manifest lacks an 'images' list")
    lit: dict[int, Path] = {}
    ambient = None
    for i, record in enumerate(records):
        if not isinstance(record, dict) or not isinstance(record.get("file"), str):
            raise SolveInputError(f"{source}: images[{i}] needs a 'file' name")
        path = folder / record["file"]
        led = record.get("led")
        if led is None:
            ambient = path
        elif isinstance(led, int) and led >= 0:
            if led in lit:
                raise SolveInputError(f"{source}: LED {led} has two images")
            lit[led] = path
        else:
            raise SolveInputError(f"{source}: images[{i}].led must be an LED index or null")
    order = sorted(lit)
    lights_name = manifest.get("lights_file")
    mask_name = manifest.get("mask_file")
    return SolveInput(folder=folder, images=[lit[k] for k in order], leds=order, ambient=ambient,
                      lights_file=(folder / lights_name if isinstance(lights_name, str)
                                   else _existing(folder / LIGHTS_NAME)),
                      mask_file=(folder / mask_name if isinstance(mask_name, str)
                                 else _existing(folder / MASK_NAME)),
                      manifest=manifest)


def read_folder(folder: str | Path) -> SolveInput:
    """Describe a solve input folder (session if it has session.json, else the plain layout)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SolveInputError(f"{folder}: not a folder")
    result = _session(folder) if (folder / MANIFEST).is_file() else _plain(folder)
    for path in result.images:
        if not path.is_file():
            raise SolveInputError(f"{path}: image file not found")
    if len(result.images) < 3:
        raise SolveInputError(f"{folder}: need at least 3 lit images, got {len(result.images)}")
    return result
