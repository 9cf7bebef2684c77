"""What kind of image a file name holds: its role in a frame (raw, jpeg or another image).

One exposure can leave several files (a DSLR's RAW+JPEG: `IMG_0001.CR2` and `IMG_0001.JPG`);
each is stored with its role so that the solver can take the RAW and the OLED preview the
JPEG (session format 2, docs/session-format.md). The role follows from the extension alone, so
format-1 sessions and plain folders get the same roles as new sessions.
"""

from __future__ import annotations

from pathlib import PurePath

ROLE_RAW = "raw"
ROLE_JPEG = "jpeg"
ROLE_IMAGE = "image"          # PNG / TIFF: 8-bit sRGB or 16-bit / float linear
ROLES = (ROLE_RAW, ROLE_JPEG, ROLE_IMAGE)
# Preferred first: RAW is linear and unclipped by the camera's tone curve (DESIGN.md).
SOLVE_PREFERENCE = (ROLE_RAW, ROLE_IMAGE, ROLE_JPEG)
PREVIEW_PREFERENCE = (ROLE_JPEG, ROLE_IMAGE, ROLE_RAW)

RAW_SUFFIXES = frozenset({".cr2", ".cr3", ".dng", ".nef", ".arw", ".orf", ".rw2", ".raf"})
JPEG_SUFFIXES = frozenset({".jpg", ".jpeg"})
OTHER_SUFFIXES = frozenset({".png", ".tif", ".tiff"})
IMAGE_SUFFIXES = RAW_SUFFIXES | JPEG_SUFFIXES | OTHER_SUFFIXES


def file_role(name: str | PurePath) -> str | None:
    """"raw", "jpeg" or "image" for an image file name (any extension case), else None."""
    suffix = PurePath(name).suffix.lower()
    if suffix in RAW_SUFFIXES:
        return ROLE_RAW
    if suffix in JPEG_SUFFIXES:
        return ROLE_JPEG
    return ROLE_IMAGE if suffix in OTHER_SUFFIXES else None
