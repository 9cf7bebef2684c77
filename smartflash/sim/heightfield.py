"""Height-field objects Z = h(X, Y) (object frame, Z toward the camera) with cast shadows.

Camera rays and shadow rays are both marched by sphere tracing for height fields (Hart 1996,
"Sphere tracing"; the height-field form as in Dummer's "cone step mapping"): if |grad h| <= L
everywhere, the gap g = Z(s) - h(X(s), Y(s)) along a ray o + s d shrinks at most at the rate
L |d_xy| - d_z, so a step of g / (L |d_xy| - d_z) can never jump over the surface. Camera rays
finish with Newton steps on g. A shadow ray from a surface point toward an LED is blocked when
its gap closes (it meets the surface) before it rises above the highest point of the field, leaves
the object's footprint or reaches the LED.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from smartflash.sim.scenes import LocalHit, PosedScene

Field = Callable[[np.ndarray, np.ndarray], np.ndarray]

HIT_TOL_MM = 1e-4
SHADOW_TOL_MM = 2e-3
SHADOW_LIFT_MM = 1e-2
MAX_STEPS = 400


@dataclass
class Surface:
    """h(X, Y), its gradient (hx, hy) and albedo (n,) or (n, 3) at object-frame (X, Y); the
    footprint |X| <= half_width, |Y| <= half_height; h_min <= h <= h_max; |grad h| <= slope
    everywhere and, when given, <= local_slope(X, Y) within `reach_mm` of (X, Y)."""

    height: Field
    gradient: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
    albedo: Field
    half_width: float
    half_height: float
    h_min: float
    h_max: float
    slope: float
    local_slope: Field | None = None
    reach_mm: float = np.inf

    def slope_near(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        if self.local_slope is None:
            return np.full(len(x), self.slope)
        return self.local_slope(x, y)


@dataclass
class HeightFieldScene(PosedScene):
    """A `Surface` placed by a pose; its normal is (-hx, -hy, 1) normalised (object frame)."""

    surface: Surface | None = None

    def _field(self) -> Surface:
        if self.surface is None:
            raise ValueError(f"height-field scene {self.name!r} has no surface")
        return self.surface

    def _gap(self, p: np.ndarray) -> np.ndarray:
        return p[:, 2] - self._field().height(p[:, 0], p[:, 1])

    def _safe_step(self, p: np.ndarray, d: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Largest ray-parameter step from points p along d that cannot cross the surface."""
        f = self._field()
        dxy = np.hypot(d[:, 0], d[:, 1])
        rate = f.slope_near(p[:, 0], p[:, 1]) * dxy - d[:, 2]
        with np.errstate(divide="ignore"):
            limit = np.where(dxy > 0, f.reach_mm / dxy, np.inf)
            return np.where(rate > 0, np.minimum(np.maximum(g, 0.0) / rate, limit), limit)

    def _intersect_local(self, origin: np.ndarray, dirs: np.ndarray) -> LocalHit:
        f = self._field()
        n = len(dirs)
        s = np.full(n, np.nan)
        dz = dirs[:, 2]
        down = dz < -1e-12
        safe_dz = np.where(down, dz, -1.0)
        # Enter the slab h_min <= Z <= h_max from above.
        s_top = np.where(down, (f.h_max - origin[2]) / safe_dz, np.nan)
        s_bottom = np.where(down, (f.h_min - origin[2]) / safe_dz, np.nan)
        idx = np.flatnonzero(down)
        cur = np.maximum(s_top[idx], 0.0)
        for _ in range(MAX_STEPS):
            if idx.size == 0:
                break
            p = origin + dirs[idx] * cur[:, None]
            g = self._gap(p)
            done = g < 1e-3
            miss = cur > s_bottom[idx] + 1e-6
            s[idx[done & ~miss]] = cur[done & ~miss]
            keep = ~(done | miss)
            cur = (cur + self._safe_step(p, dirs[idx], g))[keep]
            idx = idx[keep]
        hit = np.flatnonzero(np.isfinite(s))
        for _ in range(3):   # Newton on g(s): dg/ds = d_z - grad h . d_xy
            p = origin + dirs[hit] * s[hit, None]
            g = self._gap(p)
            hx, hy = f.gradient(p[:, 0], p[:, 1])
            dg = dirs[hit, 2] - hx * dirs[hit, 0] - hy * dirs[hit, 1]
            s[hit] -= g / np.where(np.abs(dg) > 1e-9, dg, -1e-9)
        p = origin + dirs * np.nan_to_num(s)[:, None]
        inside = (np.abs(p[:, 0]) <= f.half_width) & (np.abs(p[:, 1]) <= f.half_height)
        s = np.where(inside, s, np.nan)
        hx, hy = f.gradient(p[:, 0], p[:, 1])
        normals = np.stack([-hx, -hy, np.ones(n)], axis=1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        return LocalHit(s, normals, f.albedo(p[:, 0], p[:, 1]))

    def _occluded_local(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        f = self._field()
        hx, hy = f.gradient(points[:, 0], points[:, 1])
        normal = np.stack([-hx, -hy, np.ones(len(points))], axis=1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        start = points + normal * SHADOW_LIFT_MM
        d = targets - start
        blocked = np.zeros(len(points), bool)
        # Rays that rise faster than the steepest slope can never meet the surface again.
        idx = np.flatnonzero(f.slope * np.hypot(d[:, 0], d[:, 1]) - d[:, 2] > 0)
        cur = np.zeros(idx.size)
        for _ in range(MAX_STEPS):
            if idx.size == 0:
                break
            p = start[idx] + d[idx] * cur[:, None]
            g = self._gap(p)
            hit = g < SHADOW_TOL_MM
            away = ((p[:, 2] > f.h_max) | (np.abs(p[:, 0]) > f.half_width)
                    | (np.abs(p[:, 1]) > f.half_height) | (cur >= 1.0))
            blocked[idx[hit & ~away]] = True
            keep = ~(hit | away)
            cur = np.minimum(cur + self._safe_step(p, d[idx], g), 1.0)[keep]
            idx = idx[keep]
        return blocked


_REMAP_COLS = 4096


def sample_bilinear(grid: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image (rows, cols[, C]) at fractional (col, row), edge
    values continued; returns (n[, C]) float. cv2.remap is fast but wants 2-D maps under
    32767 on a side, so the points are laid out in rows of 4096."""
    n = col.size
    extra = grid.shape[2:]
    if n == 0:
        return np.zeros((0,) + extra)
    rows = -(-n // _REMAP_COLS)
    pad = rows * _REMAP_COLS - n
    maps = [np.pad(np.asarray(a, np.float32).ravel(), (0, pad)).reshape(rows, _REMAP_COLS)
            for a in (col, row)]
    out = cv2.remap(grid, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape((-1,) + extra)[:n].astype(float)


class GridField:
    """A height map sampled on a regular grid (bilinear), e.g. an engraving drawn as an image.

    `heights` (rows, cols) covers |X| <= half_width, |Y| <= half_height, row 0 at the top
    (Y = +half_height); outside it the edge values continue.
    """

    def __init__(self, heights: np.ndarray, half_width: float, half_height: float,
                 tile_cells: int = 16) -> None:
        h = np.asarray(heights, dtype=np.float32)
        if h.ndim != 2 or min(h.shape) < 2:
            raise ValueError(f"height grid must be 2-D with at least 2x2 samples, got {h.shape}")
        self.h = h
        self.half_width, self.half_height = half_width, half_height
        rows, cols = h.shape
        self.cell_x = 2 * half_width / (cols - 1)
        self.cell_y = 2 * half_height / (rows - 1)
        gy, gx = np.gradient(h.astype(float), self.cell_y, self.cell_x)
        self.gx, self.gy = gx.astype(np.float32), (-gy).astype(np.float32)  # rows run down
        # Bilinear interpolation is Lipschitz with the largest per-cell difference quotients.
        dx = np.abs(np.diff(h, axis=1)).max() / self.cell_x
        dy = np.abs(np.diff(h, axis=0)).max() / self.cell_y
        self.slope = float(np.hypot(dx, dy)) * 1.01 + 1e-6
        self._tile_slopes(h, tile_cells)

    def _tile_slopes(self, h: np.ndarray, tile: int) -> None:
        """Slope bound per tile of `tile` x `tile` cells, valid one tile around it (3 x 3 max):
        each bilinear cell is bounded by its largest edge difference quotients."""
        sx = np.abs(np.diff(h, axis=1)) / self.cell_x
        sy = np.abs(np.diff(h, axis=0)) / self.cell_y
        cell = np.hypot(np.maximum(sx[:-1], sx[1:]), np.maximum(sy[:, :-1], sy[:, 1:]))
        rows, cols = cell.shape
        tr, tc = -(-rows // tile), -(-cols // tile)
        padded = np.pad(cell, ((0, tr * tile - rows), (0, tc * tile - cols)), mode="edge")
        tiles = padded.reshape(tr, tile, tc, tile).max(axis=(1, 3)).astype(np.float32)
        self.tiles = cv2.dilate(tiles, np.ones((3, 3), np.uint8),
                                borderType=cv2.BORDER_REPLICATE) * np.float32(1.01) + 1e-6
        self.tile_cells = tile
        self.reach_mm = tile * min(self.cell_x, self.cell_y)

    def local_slope(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        tc = np.clip(((x + self.half_width) / (self.cell_x * self.tile_cells)).astype(int), 0,
                     self.tiles.shape[1] - 1)
        tr = np.clip(((self.half_height - y) / (self.cell_y * self.tile_cells)).astype(int), 0,
                     self.tiles.shape[0] - 1)
        return self.tiles[tr, tc].astype(float)

    def _sample(self, grid: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return sample_bilinear(grid, (x + self.half_width) / self.cell_x,
                               (self.half_height - y) / self.cell_y)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self._sample(self.h, x, y)

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._sample(self.gx, x, y), self._sample(self.gy, x, y)

    def surface(self, albedo: Field) -> Surface:
        return Surface(self.height, self.gradient, albedo, self.half_width, self.half_height,
                       float(self.h.min()), float(self.h.max()), self.slope, self.local_slope,
                       self.reach_mm)
