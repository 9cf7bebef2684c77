"""Sanity checks: inputs that would solve to nonsense are refused, doubtful ones warned about.

Woodham's least squares solves whatever it is given: a light row copied twice, lights that all
point away from the camera, images of other LEDs than the session fired, frames that are all
clipped or black give normals 5-99 deg wrong with exit 0 (issue 27). These checks stand
between the inputs and the solve:

- refused (SolveInputError, one line): two lights in the same direction (within
  DUPLICATE_DEG: a copied row, each image needs its own light; 300 random dome lights come
  within 0.5 deg of each other, so only a copy counts), every light at or below the surface
  plane (z <= 0 in the photometric frame: z is toward the camera, DESIGN.md; a flipped
  axis), images of LEDs the manifest's `capture.leds` or `capture.mode` does not fire, every
  frame clipped or too dark over the mask, images under MIN_SIDE pixels a side;
- warned (`warnings` in result.json, a list of {"code", "message"}, and one stderr line each;
  the field workflow's trust grade reads them): some lights below the surface, a frame mostly
  clipped or dark, a plain folder's JPEG whose data looks damaged (decode_guard.py's
  grid_step_share; a session's checksums catch every change), and a solve that solved under
  MIN_SOLVED_SHARE of the mask, which also makes `smartflash solve` exit 1 (`too_few_solved`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from smartflash.pipeline.photometry.errors import SolveInputError

DUPLICATE_DEG = 0.001        # closer than this: one light listed twice (not a dense dome)
MIN_SOLVED_SHARE = 0.01      # under this share of the mask solved, the solve failed
FLAGGED_WARN = 0.5           # a frame with more of the mask clipped or dark is warned about
FLAGGED_ALL = 0.99           # every frame at least this flagged: nothing to solve
MIN_SIDE = 4                 # px: the smallest image the mask, solve and depth can use


@dataclass(frozen=True)
class SanityWarning:
    """One warning of result.json's `warnings`: a stable `code` and a one-line message."""

    code: str
    message: str

    def to_json(self) -> dict[str, str]:
        return {"code": self.code, "message": self.message}


def check_lights(unit: np.ndarray, source: str) -> list[SanityWarning]:
    """Refuse duplicate lights and lights all below the surface; warn about some below."""
    unit = np.asarray(unit, dtype=float)
    cos = math.cos(math.radians(DUPLICATE_DEG))
    dots = unit @ unit.T
    np.fill_diagonal(dots, -1.0)
    i, j = np.unravel_index(int(np.argmax(dots)), dots.shape)
    if dots[i, j] > cos:
        first, second = sorted((int(i), int(j)))
        raise SolveInputError(f"{source}: lights {first} and {second} have the same direction "
                              f"{np.round(unit[first], 4).tolist()} (a row listed twice? each "
                              "image needs its own light)")
    below = np.flatnonzero(unit[:, 2] <= 0)
    if below.size == len(unit):
        raise SolveInputError(f"{source}: every light is at or below the surface (z <= 0); "
                              "light directions point from the surface toward the light, z "
                              "toward the camera (DESIGN.md): is z flipped?")
    if below.size:
        return [SanityWarning("lights_below_surface",
                              f"{source}: light(s) {', '.join(map(str, below.tolist()))} at or "
                              "below the surface plane (z <= 0) light only steep slopes")]
    return []


def check_session_leds(manifest: dict[str, Any] | None, leds: Sequence[int],
                       source: str) -> None:
    """The LEDs of a session's images must be those its capture planned: `capture.leds`, or
    for the mode on a ring of `config.leds.pins`, all of them ("full", "fine") or 4 at 90
    deg ("fast", rig/capture.mode_leds: 0, 2, 4, 6 of 8); of an incomplete session (a cycle
    that stopped) some of them."""
    capture = (manifest or {}).get("capture")
    if not isinstance(capture, dict):
        return
    have = sorted(set(leds))
    complete = (manifest or {}).get("status") != "incomplete"

    def disagrees(planned: list[int]) -> bool:
        return have != planned if complete else not set(have) <= set(planned)

    fired = capture.get("leds")
    if isinstance(fired, list) and fired and disagrees(sorted(set(fired))):
        raise SolveInputError(f"{source}: the images are of LEDs {have} but capture.leds "
                              f"says {sorted(set(fired))} were fired")
    mode = capture.get("mode")
    pins = _key(manifest, "config", "leds", "pins")
    if not isinstance(pins, list) or not pins or mode not in ("fast", "full", "fine"):
        return
    count = len(pins)
    if mode == "fast" and count > 4:
        expected = sorted({round(k * count / 4) % count for k in range(4)})
    else:
        expected = list(range(count))
    if disagrees(expected):
        raise SolveInputError(f"{source}: a {mode!r} capture on {count} LEDs fires LEDs "
                              f"{expected}, but the images are of LEDs {have}")


def _key(data: Any, *keys: str) -> Any:
    """data[k0][k1]... where each level is an object, else None."""
    for key in keys:
        if not isinstance(data, dict):
            return None
        data = data.get(key)
    return data


def check_size(shape: tuple[int, int], where: str) -> None:
    """Refuse images (as decoded, after any preview reduction) under MIN_SIDE a side."""
    h, w = shape
    if h < MIN_SIDE or w < MIN_SIDE:
        raise SolveInputError(f"{where}: the images are {w}x{h} pixels as decoded; the solve "
                              f"needs at least {MIN_SIDE}x{MIN_SIDE} (a smaller --preview, or "
                              "larger images)")


def check_exposure(flagged: Sequence[float], names: Sequence[str],
                   where: str) -> list[SanityWarning]:
    """Refuse when every frame is clipped or too dark over the mask (nothing to solve from);
    warn about each frame mostly so."""
    if not flagged:
        return []
    if min(flagged) >= FLAGGED_ALL:
        raise SolveInputError(f"{where}: every frame is clipped or too dark over the mask "
                              f"(at least {100 * min(flagged):.0f} % of its pixels): nothing "
                              "to solve from; change the exposure")
    return [SanityWarning("frame_clipped_or_dark",
                          f"{name}: {100 * share:.0f} % of the mask clipped or too dark")
            for name, share in zip(names, flagged, strict=False) if share > FLAGGED_WARN]


def solved_warning(solved: int, mask: int) -> list[SanityWarning]:
    """A warning when under MIN_SOLVED_SHARE of the mask's pixels were solved."""
    if mask and solved / mask >= MIN_SOLVED_SHARE:
        return []
    share = solved / mask if mask else 0.0
    return [SanityWarning("few_pixels_solved",
                          f"solved {solved} of the mask's {mask} pixels ({100 * share:.2g} %), "
                          f"under {100 * MIN_SOLVED_SHARE:g} %")]


def too_few_solved(meta: dict[str, Any]) -> str | None:
    """The warning's message when a result solved under MIN_SOLVED_SHARE of its mask (the
    solve command then exits 1), else None."""
    for item in meta.get("warnings", []):
        if item.get("code") == "few_pixels_solved":
            return str(item.get("message"))
    return None
