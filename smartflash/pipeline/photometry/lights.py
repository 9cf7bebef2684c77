"""Light directions: reading `lights.txt`, validating, and the conditioning check.

A light direction is the unit vector from the surface toward the light in the photometric frame
(x right, y up, z toward the camera; DESIGN.md). Lengths are discarded: only directions count.
Woodham's least squares needs at least three lights that are not coplanar with the origin; the
condition number of the N x 3 light matrix (ratio of its largest to smallest singular value)
measures how close they come to that, and it amplifies image noise into normal error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from smartflash.core.safe_read import read_regular
from smartflash.pipeline.photometry.errors import SolveInputError

MAX_CONDITION = 100.0
MAX_LIGHTS_BYTES = 1 << 20  # a few thousand lights: far more than any rig


def parse_lights(text: str, source: str) -> np.ndarray:
    """Parse one light per line, three numbers (blank lines and `#` comments skipped).

    A first line holding a single integer (the count, as some tools write) is accepted and
    checked against the number of lights that follow.
    """
    rows: list[list[float]] = []
    declared: int | None = None
    for number, line in enumerate(text.splitlines(), start=1):
        content = line.split("#", 1)[0].replace(",", " ").split()
        if not content:
            continue
        if not rows and declared is None and len(content) == 1 and content[0].isdigit():
            declared = int(content[0])
            continue
        if len(content) != 3:
            raise SolveInputError(f"{source}: line {number}: expected 3 numbers, "
                                  f"got {len(content)}")
        try:
            rows.append([float(v) for v in content])
        except ValueError:
            raise SolveInputError(f"{source}: line {number}: not a number in {line.strip()!r}")\
                from None
    if declared is not None and declared != len(rows):
        raise SolveInputError(f"{source}: declares {declared} lights but lists {len(rows)}")
    if not rows:
        raise SolveInputError(f"{source}: no light directions")
    return np.array(rows, dtype=float)


LP_SUFFIX = ".lp"


def is_lp(path: str | Path | object) -> bool:
    """An RTI light-position file (by its name)."""
    return isinstance(path, str | Path) and Path(path).suffix.lower() == LP_SUFFIX


def parse_lp(text: str, source: str) -> tuple[list[str], np.ndarray]:
    """An RTI .lp file (RTIBuilder, Relight): the image count N on the first line, then N
    lines "file x y z". The last three fields are the direction, so a name may contain
    spaces; blank lines are skipped. Returns the names and the (N, 3) directions."""
    lines = [(number, line.strip()) for number, line in enumerate(text.splitlines(), start=1)
             if line.strip()]
    if not lines or not lines[0][1].isdigit():
        raise SolveInputError(f"{source}: the first line must be the image count")
    declared = int(lines[0][1])
    names, rows = [], []
    for number, line in lines[1:]:
        parts = line.rsplit(None, 3)
        if len(parts) != 4:
            raise SolveInputError(f"{source}: line {number}: expected 'file x y z', got "
                                  f"{line!r}")
        try:
            rows.append([float(v) for v in parts[1:]])
        except ValueError:
            raise SolveInputError(f"{source}: line {number}: not a number in {line!r}") \
                from None
        names.append(parts[0])
    if declared != len(names):
        raise SolveInputError(f"{source}: declares {declared} images but lists {len(names)}")
    return names, np.array(rows, dtype=float).reshape(-1, 3)


def read_lp(path: str | Path) -> tuple[list[str], np.ndarray]:
    """parse_lp of the file at `path` (a regular file of at most MAX_LIGHTS_BYTES)."""
    path = Path(path)
    data = read_regular(path, SolveInputError, "lights file", max_bytes=MAX_LIGHTS_BYTES)
    return parse_lp(_lp_text(data.tobytes()), str(path))


def _lp_text(data: bytes) -> str:
    """The text of an .lp file: UTF-8 (a leading byte-order mark, as Windows editors write,
    dropped), else Windows-1252, the code page Windows RTI tools write names in (the five
    bytes it leaves unmapped become U+FFFD, and such a name then matches no file)."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("cp1252", errors="replace")


def read_lights(path: str | Path) -> np.ndarray:
    """Read a lights file (lights.txt or .lp) into an (N, 3) array (not yet validated)."""
    path = Path(path)
    if is_lp(path):
        return read_lp(path)[1]
    data = read_regular(path, SolveInputError, "lights file", max_bytes=MAX_LIGHTS_BYTES)
    try:
        text = data.tobytes().decode("utf-8-sig")  # a byte-order mark (Windows editors) dropped
    except UnicodeDecodeError as err:
        raise SolveInputError(f"{path}: cannot read lights file ({err})") from None
    return parse_lights(text, str(path))


def condition_number(lights: np.ndarray) -> float:
    """Ratio of the largest to the smallest singular value of the (N, 3) light matrix."""
    s = np.linalg.svd(np.asarray(lights, dtype=float), compute_uv=False)
    return float("inf") if s[-1] <= s[0] * 1e-12 else float(s[0] / s[-1])


def validate_lights(lights: np.ndarray, source: str, count: int | None = None,
                    max_condition: float = MAX_CONDITION) -> np.ndarray:
    """Check finiteness, non-zero length, count and conditioning; return unit directions."""
    lights = np.asarray(lights, dtype=float)
    if lights.ndim != 2 or lights.shape[1] != 3:
        raise SolveInputError(f"{source}: lights must be N x 3, got shape {lights.shape}")
    if count is not None and lights.shape[0] != count:
        raise SolveInputError(f"{source}: {lights.shape[0]} lights for {count} images")
    bad = np.flatnonzero(~np.all(np.isfinite(lights), axis=1))
    if bad.size:
        raise SolveInputError(f"{source}: light {bad[0]} is not finite: {lights[bad[0]].tolist()}")
    # Scaled by each row's largest component first: the length of (1e200, 0, 1e200)
    # overflows to inf, and dividing by it would give (0, 0, 0) (issue 27).
    largest = np.max(np.abs(lights), axis=1)
    scaled = lights / np.where(largest > 0, largest, 1.0)[:, None]
    lengths = np.linalg.norm(scaled, axis=1)
    zero = np.flatnonzero(largest * lengths < 1e-9)
    if zero.size:
        raise SolveInputError(f"{source}: light {zero[0]} is a zero vector")
    if lights.shape[0] < 3:
        raise SolveInputError(f"{source}: need at least 3 lights, got {lights.shape[0]}")
    unit = scaled / lengths[:, None]
    cond = condition_number(unit)
    if not cond <= max_condition:
        raise SolveInputError(f"{source}: light directions are degenerate (coplanar or nearly): "
                              f"condition number {cond:.3g} > {max_condition:g}")
    return unit
