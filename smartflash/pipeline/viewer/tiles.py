"""Full-resolution tiles of a result for the viewer's zoom: `viewer/tiles/rRcC.js` files the
page loads on demand with a `<script src>` (a page opened from file:// reads pixels only from
data it embeds: each tile carries its pictures as data-URI JPEGs).

Each tile is TILE_SIZE square (smaller at the right and bottom edges) and holds two JPEGs:
the normals coded (n + 1) / 2 at NORMAL_QUALITY with 4:4:4 sampling (chroma subsampling would
halve the resolution of the normals' x and z), unsolved pixels coded (128, 128, 128) so the
decoded vector is near zero (the page treats a decoded length under 0.5 as unsolved), and
albedo.png's sRGB picture at ALBEDO_QUALITY (4:2:0, for the eye). When the tiles of a large
result exceed BUDGET_BYTES, both are encoded again at the next lower quality of QUALITIES, so a
session stays inside the viewer's size budget; the page states the quality it got.
"""

from __future__ import annotations

import base64
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from smartflash.core.atomic import atomic_write_bytes
from smartflash.pipeline.viewer import maps
from smartflash.pipeline.viewer.reduced import NORMAL_HALF, Stored, _albedo, _inliers, _normals

TILE_DIR = "tiles"
TILE_SIZE = 512
QUALITIES = ((95, 88), (85, 80), (75, 72), (60, 60))   # (normals, albedo) JPEG quality
NORMAL_QUALITY, ALBEDO_QUALITY = QUALITIES[0]
BUDGET_BYTES = 11_000_000    # the tiles' share of the 15 MB session budget (with base64)
UNSOLVED = 128
TILE_NAME = re.compile(r"r\d+c\d+\.js")


@dataclass
class Tiles:
    """What was written: the grid (for data.js), the files and their bytes."""

    info: dict
    files: list[Path]
    bytes: int


def tile_name(row: int, col: int) -> str:
    return f"r{row}c{col}.js"


def normal_codes(normal: Stored, solved: np.ndarray, rows: slice, cols: slice) -> np.ndarray:
    """8-bit BGR codes (n + 1) / 2 of one block of the stored normals (normal.npy: x, y, z
    floats; normal.png: 16-bit codes in OpenCV's BGR order), UNSOLVED where not solved."""
    block = np.asarray(normal.data[rows, cols])
    if normal.bgr:   # 16-bit codes (n + 1) x NORMAL_HALF
        codes = cv2.convertScaleAbs(block, alpha=255.0 / (2 * NORMAL_HALF))
    else:
        codes = cv2.convertScaleAbs(block[..., ::-1].astype(np.float32), alpha=127.5,
                                    beta=127.5)
    codes[~solved[rows, cols]] = UNSOLVED
    return codes


def _jpeg(image: np.ndarray, quality: int, full_chroma: bool) -> bytes:
    params = [cv2.IMWRITE_JPEG_QUALITY, quality]
    if full_chroma:
        params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
    ok, buf = cv2.imencode(".jpg", image, params)
    if not ok:
        raise RuntimeError("OpenCV could not encode a viewer tile")
    return buf.tobytes()


def _script(row: int, col: int, normal: bytes, albedo: bytes) -> bytes:
    uris = [maps.data_uri(normal, "jpg"), maps.data_uri(albedo, "jpg")]
    return (f"smartflashTile({row},{col},\"{uris[0]}\",\"{uris[1]}\");\n").encode("ascii")


def write_tiles(results: Path, folder: Path, full: tuple[int, int],
                tile_size: int = TILE_SIZE, budget: int = BUDGET_BYTES,
                normal: np.ndarray | None = None, inliers: np.ndarray | None = None) -> Tiles:
    """Write `folder/tiles/` for the result files in `results` (full size `full`, w x h):
    one script per tile, JPEG qualities lowered until the total is within `budget`. `normal`
    and `inliers`: the solve's full-size arrays still in memory (photometric unit normals,
    zero where unsolved), else normal.npy/.png and inliers are read."""
    width, height = full
    given = normal is not None and inliers is not None
    normal = Stored(normal) if given else _normals(results)
    inliers = inliers if given else _inliers(results)
    albedo = _albedo(results / "albedo.png", full, full)
    solved = np.asarray(inliers) >= maps.MIN_SOLVED
    cols, rows = -(-width // tile_size), -(-height // tile_size)
    blocks = [(r, c, slice(r * tile_size, min(height, (r + 1) * tile_size)),
               slice(c * tile_size, min(width, (c + 1) * tile_size)))
              for r in range(rows) for c in range(cols)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        codes = list(pool.map(lambda b: normal_codes(normal, solved, b[2], b[3]), blocks))
        for normal_q, albedo_q in QUALITIES:
            encoded = list(pool.map(
                lambda k, nq=normal_q, aq=albedo_q: (
                    _jpeg(codes[k], nq, True),
                    _jpeg(albedo[blocks[k][2], blocks[k][3]], aq, False)),
                range(len(blocks))))
            total = sum(4 * -(-(len(n) + len(a)) // 3) for n, a in encoded)
            if total <= budget:
                break
    out = folder / TILE_DIR
    out.mkdir(parents=True, exist_ok=True)
    files = [atomic_write_bytes(out / tile_name(r, c), _script(r, c, *encoded[k]))
             for k, (r, c, _, _) in enumerate(blocks)]
    for stale in set(out.glob("r*c*.js")) - set(files):   # an earlier, larger grid's
        if TILE_NAME.fullmatch(stale.name) and stale.is_file() and not stale.is_symlink():
            stale.unlink()
    info = {"folder": TILE_DIR, "size": tile_size, "cols": cols, "rows": rows,
            "normal_quality": normal_q, "albedo_quality": albedo_q, "count": len(files)}
    return Tiles(info, files, sum(path.stat().st_size for path in files))


def decode_uri(uri: str) -> np.ndarray:
    """The picture of a data URI (BGR), for tests and benches."""
    data = base64.b64decode(uri.split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
