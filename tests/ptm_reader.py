"""A reader of PTM_FORMAT_LRGB files written from the format description alone (HP Labs,
"Polynomial Texture Map (.ptm) File Format", version 1.2; Malzbender et al. 2001), sharing
no code with smartflash's writer, so that a test of the writer checks the file, not itself.

Layout: ASCII lines "PTM_1.2", "PTM_FORMAT_LRGB", width, height, six floats (scale), six
integers (bias); then width x height x 6 coefficient bytes, then width x height x 3 RGB
bytes, both in rows from the bottom of the image to the top. Coefficient = (byte - bias) x
scale; luminance L = a0 u^2 + a1 v^2 + a2 u v + a3 u + a4 v + a5 for a light (u, v) on the
image plane; the pixel is RGB x L / 255.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class PtmFile:
    width: int
    height: int
    scale: np.ndarray
    bias: np.ndarray
    coeff: np.ndarray  # (height, width, 6) float, row 0 at the TOP
    rgb: np.ndarray    # (height, width, 3) uint8, row 0 at the top


def read_ptm(path: str | Path) -> PtmFile:
    data = Path(path).read_bytes()
    pos = 0
    fields: list[str] = []
    while len(fields) < 6:
        end = data.index(b"\n", pos)
        fields.append(data[pos:end].decode("ascii").strip())
        pos = end + 1
    if fields[0] != "PTM_1.2" or fields[1] != "PTM_FORMAT_LRGB":
        raise ValueError(f"{path}: not a PTM 1.2 LRGB file")
    width, height = int(fields[2]), int(fields[3])
    scale = np.array([float(x) for x in fields[4].split()])
    bias = np.array([int(x) for x in fields[5].split()])
    if scale.size != 6 or bias.size != 6:
        raise ValueError(f"{path}: six scales and six biases expected")
    n = width * height
    body = np.frombuffer(data, np.uint8, offset=pos)
    if body.size != n * 9:
        raise ValueError(f"{path}: {body.size} data bytes, {n * 9} expected")
    raw = body[:n * 6].reshape(height, width, 6)[::-1]
    rgb = body[n * 6:].reshape(height, width, 3)[::-1]
    coeff = (raw.astype(np.float64) - bias) * scale
    return PtmFile(width, height, scale, bias, coeff, np.ascontiguousarray(rgb))


def relight(ptm: PtmFile, light: np.ndarray) -> np.ndarray:
    """(height, width, 3) float pixel values (0-255 scale) under the unit direction `light`
    (x right, y up, z toward the viewer)."""
    u, v = float(light[0]), float(light[1])
    a = ptm.coeff
    lum = a[..., 0] * u * u + a[..., 1] * v * v + a[..., 2] * u * v + a[..., 3] * u \
        + a[..., 4] * v + a[..., 5]
    return ptm.rgb.astype(np.float64) * (lum[..., None] / 255.0)
