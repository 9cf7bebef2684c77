"""Which of a camera's own choices means what we ask for: picked by meaning, not by spelling.

A camera lists its settings as libgphoto2 spells them (`gphoto2 --list-all-config`), and the
spellings differ by maker: image quality "Large Fine JPEG" / "RAW + Large Fine JPEG" (Canon),
"JPEG Fine" / "NEF+Fine" (Nikon), "Standard" / "Fine" / "Extra Fine" / "RAW+JPEG (X.Fine)"
(Sony); drive "Continuous" / "Continuous Low Speed" / "Burst"; focus "Manual" / "AF-S" /
"One Shot" / "MF (selection)". Each choice is read into what it means (has RAW, JPEG quality
on one order Basic = Standard < Normal < Fine < Fine* < Extra Fine, image size, reduced RAW),
and the best fitting one is taken; string similarity never decides (it took "Fine" over
"Extra Fine", and "RAW+JPEG (Fine)" over "RAW+JPEG (X.Fine)"). The dumps the rules were
checked against are in tests/data/camera_dumps/ with their sources.

Matching is written for the C locale's English labels, which the service pins (systemd unit,
`camera_locale.pin_c_locale`); a localised label ("Fina", "Crudo") is not understood, and the
caller reports that setting as not offered rather than guessing.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from smartflash.core.exposure import parse_seconds

# JPEG quality order (higher is better). Nikon's "*" marks its optimal-quality variant of a
# level, above the plain one; Sony's "Standard"/"Std" is its lowest, like Nikon's "Basic".
_QUALITY = ((re.compile(r"extra\s*fine|x\.?\s*fine|super\s*fine"), 3.0),
            (re.compile(r"fine\s*\*"), 2.5),
            (re.compile(r"\bfine\b"), 2.0),
            (re.compile(r"normal\s*\*"), 1.5),
            (re.compile(r"\bnormal\b|\bnorm\b"), 1.0),
            (re.compile(r"basic\s*\*"), 0.5),
            (re.compile(r"\bbasic\b|\bstandard\b|\bstd\b"), 0.0))
FINE = 2.0                       # what "jpeg" asks for at least: the JPEG is what is solved
_RAW_WORDS = re.compile(r"raw|\bnef\b|\bcr[23]\b|\barw\b|\bdng\b")
_JPEG_WORDS = re.compile(r"jpe?g")
_REDUCED_RAW = re.compile(r"\b[ms]\s*raw\b|\braw\s*[ms]\b|\b[ms]raw")
_COMPRESSED_RAW = re.compile(r"\bc\s*raw\b|\bcraw\b|compressed")
_SMALL = re.compile(r"\bsmall(er)?\b|\bs[123]\b|\bs\b")
_MEDIUM = re.compile(r"\bmedium\b|\bmiddle\b|\bm[12]?\b")


@dataclass(frozen=True)
class Format:
    """What an image-format choice makes: RAW, JPEG, the JPEG's quality (None: not stated),
    its size rank (0 large .. 2 small) and the RAW's rank (0 full, 1 compressed, 2 reduced)."""

    raw: bool
    jpeg: bool
    quality: float | None
    size: int
    raw_rank: int

    @property
    def kind(self) -> str | None:
        return {(True, True): "raw+jpeg", (True, False): "raw", (False, True): "jpeg"}.get(
            (self.raw, self.jpeg))


def read_format(choice: str) -> Format:
    """The meaning of an image-format choice of Canon, Nikon or Sony spelling."""
    text = choice.lower()
    quality = next((q for pattern, q in _QUALITY if pattern.search(text)), None)
    raw = bool(_RAW_WORDS.search(text))
    jpeg = bool(_JPEG_WORDS.search(text)) or quality is not None
    # the size words describe the JPEG of a pair ("RAW + Small Fine JPEG"): drop the RAW part
    jpeg_text = re.split(r"\+", text, maxsplit=1)[-1] if raw and jpeg else text
    size = 2 if _SMALL.search(jpeg_text) else 1 if _MEDIUM.search(jpeg_text) else 0
    raw_rank = 2 if _REDUCED_RAW.search(text) else 1 if _COMPRESSED_RAW.search(text) else 0
    return Format(raw, jpeg, quality, size, raw_rank)


def files_per_exposure(choice: str) -> int | None:
    """Files one exposure makes in this image format (2 for RAW+JPEG), None if unknown."""
    fmt = read_format(choice)
    return (int(fmt.raw) + int(fmt.jpeg)) or None


def rank_formats(value: str, choices: Sequence[str]) -> list[str]:
    """The choices that make what `value` ("jpeg", "raw", "raw+jpeg") asks for, best first:
    full-size RAW before compressed before reduced, then the finest JPEG, then the largest."""
    wanted = value.strip().lower().replace(" ", "")
    fitting = [c for c in choices if read_format(c).kind == wanted]

    def rank(choice: str) -> tuple[float, ...]:
        fmt = read_format(choice)
        quality = fmt.quality if fmt.quality is not None else FINE   # the camera's own JPEG
        return (fmt.raw_rank if fmt.raw else 0, -quality, fmt.size, len(choice))

    return sorted(fitting, key=rank)


def match_image_format(value: str, choices: Sequence[str]) -> str | None:
    """The best choice for "jpeg", "raw" or "raw+jpeg" (or a choice spelled exactly)."""
    if found := _exact(value, choices):
        return found
    ranked = rank_formats(value, choices)
    return ranked[0] if ranked else None


def format_shortfall(value: str, choice: str) -> str | None:
    """Why the best offered `choice` still falls short of `value`, None when it does not: a
    "jpeg" below fine quality, a "raw" that is only a reduced RAW."""
    fmt = read_format(choice)
    wanted = value.strip().lower().replace(" ", "")
    if wanted == "jpeg" and fmt.quality is not None and fmt.quality < FINE:
        return f"its finest JPEG is {choice!r}, below fine quality"
    if wanted in ("raw", "raw+jpeg") and fmt.raw_rank == 2:
        return f"its only RAW is the reduced {choice!r}"
    return None


# -- exposure values ---------------------------------------------------------------------

def _number(text: str) -> float | None:
    """The first number in `text` ("f/5.6" -> 5.6, "f/5,6" -> 5.6, "ISO 100" -> 100)."""
    match = re.search(r"\d+(?:[.,]\d+)?", text)
    return float(match.group().replace(",", ".")) if match else None


def _exact(value: str, choices: Sequence[str]) -> str | None:
    wanted = value.strip().lower()
    return next((c for c in choices if c.strip().lower() == wanted), None)


def _match_numeric(value: str, choices: Sequence[str], parse: Callable[[str], float | None],
                   rel_tol: float) -> str | None:
    """The choice whose parsed value equals the wanted one within `rel_tol` (1/3 stops differ
    by about 26 %, so a few percent never picks a neighbour)."""
    if found := _exact(value, choices):
        return found
    wanted = parse(value)
    if wanted is None or wanted <= 0:
        return None
    for choice in choices:
        got = parse(choice)
        if got is not None and abs(got - wanted) <= rel_tol * wanted:
            return choice
    return None


def match_shutter_speed(value: str, choices: Sequence[str]) -> str | None:
    """The camera's spelling of exposure time `value` ("1/100" matches "0.0100s")."""
    return _match_numeric(value, choices, parse_seconds, 0.05)


def timed(choices: Sequence[str]) -> list[str]:
    """The choices that are exposure times (not "auto", "Bulb", "Unknown value 0000")."""
    return [c for c in choices if parse_seconds(c) is not None]


def match_aperture(value: str, choices: Sequence[str]) -> str | None:
    """The camera's spelling of f-number `value` ("8" matches "f/8" and "8.0", "5.6" matches
    a decimal comma's "f/5,6")."""
    return _match_numeric(value, choices, _number, 0.01)


def aperture_number(value: str) -> float | None:
    """The f-number of `value` ("f/5.6" -> 5.6), for a RANGE widget set by number."""
    return _number(value)


def match_iso(value: str, choices: Sequence[str]) -> str | None:
    """The camera's spelling of ISO `value` ("100" matches "ISO 100"; "auto" matches "Auto")."""
    return _match_numeric(value, choices, _number, 0.0)


_TARGET_WORDS = {"sdram": ("internal ram", "sdram", "ram"), "card": ("memory card", "card")}


def match_capture_target(value: str, choices: Sequence[str]) -> str | None:
    """The camera's spelling of "sdram" (camera memory) or "card"."""
    if found := _exact(value, choices):
        return found
    for word in _TARGET_WORDS.get(value.strip().lower(), ()):
        found = next((c for c in choices if word in c.lower()), None)
        if found:
            return found
    return None


# -- drive mode ----------------------------------------------------------------------------

_NOT_A_BURST = re.compile(r"timer|bracket|self|interval|mirror|quiet|single")


def is_continuous(choice: str) -> bool:
    """A continuous drive mode ("Continuous", "Continuous Low Speed", Nikon's and Sony's
    "Burst"), not a self-timer, bracketing or single-frame one."""
    text = choice.lower()
    return bool(re.search(r"continu|burst", text)) and not _NOT_A_BURST.search(text)


def match_continuous(choices: Sequence[str]) -> str | None:
    """The drive mode for a burst: plain "Continuous", else the slowest continuous mode
    ("low": most time to switch LEDs between frames), else any continuous one."""
    continuous = [c for c in choices if is_continuous(c)]
    exact = [c for c in continuous if c.strip().lower() == "continuous"]
    low = [c for c in continuous if re.search(r"\blow\b", c.lower())]
    plain = [c for c in continuous if not re.search(r"high|super|\bhi\b|\+", c.lower())]
    return (exact or low or plain or continuous or [None])[0]


# -- white balance and focus -------------------------------------------------------------------

_AUTO_WB = re.compile(r"\bauto|\bawb\b|automatic")
_DAYLIGHT = re.compile(r"daylight|sunny|fine weather|direct sun")


def is_auto_white_balance(choice: str) -> bool:
    """Auto white balance ("Auto", "AWB White", "Automatic", "Auto Underwater"): the camera
    then sets the channel gains per frame, which photometry cannot have."""
    return bool(_AUTO_WB.search(choice.lower()))


def match_daylight(choices: Sequence[str]) -> str | None:
    """The daylight preset (Canon "Daylight", Nikon/Sony "Sunny"/"Daylight"): the fixed
    white balance closest to the white LEDs."""
    return next((c for c in choices if _DAYLIGHT.search(c.lower())
                 and not is_auto_white_balance(c)), None)


# PTP's own WhiteBalance property 0x5005 (PIMA 15740 device property codes): 0x0001 Manual,
# 0x0002 Automatic, 0x0003 One-push Automatic, 0x0004 Daylight, 0x0005 Fluorescent, 0x0006
# Tungsten, 0x0007 Flash; 0x8000 and above are the maker's presets. libgphoto2 lists it
# unnamed as /main/other/5005 with the raw number as its value.
PTP_WHITE_BALANCE_WIDGET = "5005"
PTP_DAYLIGHT = "4"


def ptp_white_balance_auto(value: str) -> bool:
    """PTP WhiteBalance 2 (Automatic) or 3 (One-push Automatic)."""
    return value.strip() in ("2", "3")


_MANUAL_FOCUS = re.compile(r"^\s*manual\b|\bmf\b|^\s*manual focus")
_AUTO_FOCUS = re.compile(r"\baf\b|af-|auto|one ?shot|servo|ai focus|\bdmf\b|continuous|"
                         r"single|tracking")


def focus_kind(value: str) -> str | None:
    """"manual", "auto" or None (cannot tell: "Unknown value 8013", a bare number) for a
    focus-mode value. Sony's DMF (direct manual focus) focuses automatically first: auto."""
    text = value.lower()
    if re.search(r"\bdmf\b", text):
        return "auto"
    if _MANUAL_FOCUS.search(text):
        return "manual"
    if _AUTO_FOCUS.search(text):
        return "auto"
    return None


def match_manual_focus(choices: Sequence[str]) -> str | None:
    """The manual-focus choice of a focus-mode widget."""
    return next((c for c in choices if focus_kind(c) == "manual"), None)


# PTP's own FocusMode property (0x5005 + 5 = 0x500A, PIMA 15740 device property codes):
# 0x0001 Manual, 0x0002 Automatic, 0x0003 Automatic Macro; 0x8000 and above are the maker's.
# libgphoto2 lists it unnamed as /main/other/500a with the raw number as its value.
PTP_FOCUS_WIDGET = "500a"
_PTP_FOCUS = {"1": "manual", "2": "auto", "3": "auto"}


def ptp_focus_kind(value: str) -> str | None:
    """"manual", "auto" or None (a maker's own code) for a PTP FocusMode number."""
    return _PTP_FOCUS.get(value.strip())
