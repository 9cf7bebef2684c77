"""A printable page of the board at exact physical scale, with a scale bar and its parameters.

Pillow writes PDF pages whose physical size is pixels / dpi, so a board drawn at dpi / 25.4
pixels per mm prints at true size when the printer is set to 100 % (no "fit to page").
"""

from __future__ import annotations

import os
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

from smartflash.core.atomic import atomic_write_with
from smartflash.pipeline.calibration.board import BoardSpec, board_image
from smartflash.pipeline.calibration.errors import CalibrationError

PAPER_MM: dict[str, tuple[float, float]] = {"A4": (297.0, 210.0), "A3": (420.0, 297.0),
                                            "letter": (279.4, 215.9)}
SCALE_BAR_MM = 100.0


def _font(size_px: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=max(8, size_px))


def printable_page(spec: BoardSpec, paper: str = "A4", dpi: int = 300) -> Image.Image:
    """Landscape page: the board centred, a 100 mm scale bar, the parameters in the margin."""
    if paper not in PAPER_MM:
        raise CalibrationError(f"board: unknown paper {paper!r} (choose {', '.join(PAPER_MM)})")
    if not 72 <= dpi <= 1200:
        raise CalibrationError(f"board: dpi {dpi} outside 72..1200")
    page_w_mm, page_h_mm = PAPER_MM[paper]
    board_w_mm, board_h_mm = spec.size_mm
    margin_mm = 12.0
    if board_w_mm > page_w_mm - 2 * 5 or board_h_mm > page_h_mm - 2 * margin_mm:
        raise CalibrationError(f"board: {board_w_mm:g} x {board_h_mm:g} mm does not fit on "
                               f"{paper} ({page_w_mm:g} x {page_h_mm:g} mm) with margins")
    ppm = dpi / 25.4
    page = Image.new("L", (int(round(page_w_mm * ppm)), int(round(page_h_mm * ppm))), 255)
    pattern = board_image(spec, ppm)
    left = int(round((page_w_mm - board_w_mm) / 2 * ppm))
    top = int(round((page_h_mm - board_h_mm) / 2 * ppm))
    page.paste(Image.fromarray(pattern), (left, top))
    draw = ImageDraw.Draw(page)
    x0, y0, x1, y1 = (v * ppm for v in spec.window_mm)
    draw.rectangle([left + x0, top + y0, left + x1, top + y1], outline=160,
                   width=max(1, int(0.3 * ppm)))
    font = _font(int(2.6 * ppm))
    draw.text((left + (x0 + x1) / 2, top + (y0 + y1) / 2),
              "cut out: mirror window\n"
              f"{spec.window_mm[2] - spec.window_mm[0]:g} x "
              f"{spec.window_mm[3] - spec.window_mm[1]:g} mm",
              fill=120, font=font, anchor="mm", align="center")
    _scale_bar(draw, left, top + board_h_mm * ppm + 2.5 * ppm, ppm, font)
    legacy = "yes" if spec.legacy_pattern else "no"
    mirror = ("first-surface" if spec.mirror_thickness_mm == 0 else
              f"second-surface {spec.mirror_thickness_mm:g} mm, n = {spec.mirror_index:g}")
    text = (f"ChArUco {spec.squares_x} x {spec.squares_y} squares, square {spec.square_mm:g} mm, "
            f"marker {spec.marker_mm:g} mm, {spec.dictionary}, legacy pattern {legacy}, "
            f"mirror {mirror}.  Print at 100 % ({paper}, {dpi} dpi) and check the scale bar.")
    draw.text((left, top - 2.5 * ppm), text, fill=0, font=font, anchor="ld")
    return page


def _scale_bar(draw: ImageDraw.ImageDraw, x: float, y: float, ppm: float, font) -> None:
    """A 100 mm bar with 10 mm ticks: measure it to confirm the print scale."""
    length = SCALE_BAR_MM * ppm
    thick = max(1, int(0.4 * ppm))
    draw.line([x, y, x + length, y], fill=0, width=thick)
    for k in range(int(SCALE_BAR_MM // 10) + 1):
        tick = 2.0 * ppm if k % 5 == 0 else 1.2 * ppm
        draw.line([x + k * 10 * ppm, y, x + k * 10 * ppm, y + tick], fill=0, width=thick)
    draw.text((x + length + 2 * ppm, y), f"{SCALE_BAR_MM:g} mm", fill=0, font=font, anchor="lm")


def save_printable(path: str | os.PathLike[str], spec: BoardSpec, paper: str = "A4",
                   dpi: int = 300) -> Path:
    """Write the page as PDF or PNG (by extension), atomically, tagged with its dpi."""
    target = Path(path)
    kind = {".pdf": "PDF", ".png": "PNG"}.get(target.suffix.lower())
    if kind is None:
        raise CalibrationError(f"{target}: output must end in .pdf or .png")
    page = printable_page(spec, paper, dpi)
    return atomic_write_with(target, lambda fh: page.save(fh, format=kind, resolution=float(dpi),
                                                           dpi=(dpi, dpi)))

