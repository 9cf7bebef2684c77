"""Height-field objects Z = h(X, Y) (object frame, Z toward the camera) with cast shadows.

Camera rays and shadow rays are both marched by sphere tracing for height fields (Hart 1996,
"Sphere tracing"; the height-field form as in Dummer's "cone step mapping"): if |grad h| <= L
near a point, the gap g = Z(s) - h(X(s), Y(s)) along a ray o + s d shrinks at most at the rate
L |d_xy| - d_z there, so a step of g / (L |d_xy| - d_z) can never jump over the surface. Grid
fields add a pyramid of maximum heights (as in quadtree / maximum-mipmap height-field tracing):
a ray above the highest point within a tile's reach can skip that reach. Camera rays finish with
Newton steps on g. A shadow ray from a surface point toward an LED is blocked when its gap
closes (it meets the surface) before it rises above the highest point of the field, leaves the
object's footprint or reaches the LED.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from smartflash.sim.scenes import LocalHit, PosedScene

Field = Callable[[np.ndarray, np.ndarray], np.ndarray]

SHADOW_TOL_MM = 2e-3
SHADOW_LIFT_MM = 1e-2
MAX_STEPS = 400
NEWTON_FROM_MM = 1e-2     # sphere tracing hands over to Newton this close to the surface
NEWTON_STEPS = 2
SLOPE_TILE_CELLS = 4
MAX_TILE_CELLS = (8, 32, 128)


@dataclass
class Probe:
    """What marching needs at points: the height, a slope bound valid within the surface's
    `reach_mm` of each point, and (reach mm, maximum height within that reach) levels."""

    h: np.ndarray
    slope: np.ndarray | float
    tops: list[tuple[float, np.ndarray]] = field(default_factory=list)

    def take(self, which: np.ndarray) -> Probe:
        """The probe of the points `which`."""
        slope = self.slope[which] if isinstance(self.slope, np.ndarray) else self.slope
        return Probe(self.h[which], slope, [(reach, top[which]) for reach, top in self.tops])


@dataclass
class Surface:
    """h(X, Y), its gradient (hx, hy) and albedo (n,) or (n, 3) at object-frame (X, Y); the
    footprint |X| <= half_width, |Y| <= half_height; h_min <= h <= h_max; |grad h| <= slope.
    `prober(x, y)` may give tighter local bounds (a `Probe`), `height_gradient(x, y)` h, hx
    and hy in one pass."""

    height: Field
    gradient: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
    albedo: Field
    half_width: float
    half_height: float
    h_min: float
    h_max: float
    slope: float
    reach_mm: float = np.inf
    prober: Callable[[np.ndarray, np.ndarray], Probe] | None = None
    height_gradient: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, ...]] | None = None

    def probe(self, x: np.ndarray, y: np.ndarray) -> Probe:
        if self.prober is not None:
            return self.prober(x, y)
        return Probe(self.height(x, y), self.slope)

    def sample(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """h, hx, hy at (x, y)."""
        if self.height_gradient is not None:
            h, hx, hy = self.height_gradient(x, y)
            return h, hx, hy
        hx, hy = self.gradient(x, y)
        return self.height(x, y), hx, hy


def _safe_step(f: Surface, pr: Probe, z: np.ndarray, g: np.ndarray, dz: np.ndarray,
               dxy: np.ndarray, inv_dxy: np.ndarray, rise: np.ndarray | None) -> np.ndarray:
    """Largest ray-parameter step that cannot cross the surface: the Lipschitz step, or the
    skip over the max-height levels (`rise`, per horizontal mm, for rising rays; None when all
    rays fall)."""
    rate = pr.slope * dxy - dz
    limit = f.reach_mm * inv_dxy
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.where(rate > 0, np.minimum(np.maximum(g, 0.0) / rate, limit), limit)
        if not pr.tops:
            return step
        if rise is None:            # falling rays: above a top until they drop to it
            best = np.zeros_like(step)
            for reach, top in pr.tops:
                fall = np.minimum(reach * inv_dxy, (z - top) / -dz)
                best = np.where(z > top, np.maximum(best, fall), best)
        else:
            # Rising rays cascade: beyond the horizontal distance already known clear the ray
            # is higher than where it is now, so it may clear the next, larger reach.
            cleared = np.minimum(step * dxy, 1e9)
            alive = np.ones(len(step), bool)
            for reach, top in pr.tops:
                alive &= z + rise * cleared > top
                cleared = np.where(alive, np.maximum(cleared, reach), cleared)
            best = cleared * inv_dxy
    return np.maximum(step, np.nan_to_num(best, posinf=1e9))


@dataclass
class HeightFieldScene(PosedScene):
    """A `Surface` placed by a pose; its normal is (-hx, -hy, 1) normalised (object frame)."""

    surface: Surface | None = None

    def _field(self) -> Surface:
        if self.surface is None:
            raise ValueError(f"height-field scene {self.name!r} has no surface")
        return self.surface

    def _intersect_local(self, origin: np.ndarray, dirs: np.ndarray) -> LocalHit:
        f = self._field()
        n = len(dirs)
        s = np.full(n, np.nan)
        idx = np.flatnonzero(dirs[:, 2] < -1e-12)           # rays going down onto the field
        d = dirs[idx]
        dz = d[:, 2]
        # Enter the slab h_min <= Z <= h_max from above; skip rays whose path through the
        # slab stays off the footprint.
        cur = np.maximum((f.h_max - origin[2]) / dz, 0.0)
        bottom = (f.h_min - origin[2]) / dz + 1e-6
        a, b = origin[:2] + d[:, :2] * cur[:, None], origin[:2] + d[:, :2] * bottom[:, None]
        half = np.array([f.half_width, f.half_height])
        over = np.all((np.minimum(a, b) <= half) & (np.maximum(a, b) >= -half), axis=1)
        idx, d, dz, cur, bottom = idx[over], d[over], dz[over], cur[over], bottom[over]
        dxy = np.hypot(d[:, 0], d[:, 1])
        with np.errstate(divide="ignore"):
            inv_dxy = np.where(dxy > 0, 1.0 / dxy, np.inf)
        for _ in range(MAX_STEPS):
            if idx.size == 0:
                break
            p = origin + d * cur[:, None]
            pr = f.probe(p[:, 0], p[:, 1])
            g = p[:, 2] - pr.h
            done = g < NEWTON_FROM_MM
            s[idx[done]] = cur[done]
            cur = cur + _safe_step(f, pr, p[:, 2], g, dz, dxy, inv_dxy, None)
            keep = ~done & (cur <= bottom)
            idx, cur, d, dz, dxy, inv_dxy, bottom = (a[keep] for a in
                                                     (idx, cur, d, dz, dxy, inv_dxy, bottom))
        hit = np.flatnonzero(np.isfinite(s))
        for _ in range(NEWTON_STEPS):   # Newton on g(s): dg/ds = d_z - grad h . d_xy
            p = origin + dirs[hit] * s[hit, None]
            h, hx, hy = f.sample(p[:, 0], p[:, 1])
            dg = dirs[hit, 2] - hx * dirs[hit, 0] - hy * dirs[hit, 1]
            s[hit] -= (p[:, 2] - h) / np.where(np.abs(dg) > 1e-9, dg, -1e-9)
        p = origin + dirs[hit] * s[hit, None]
        inside = (np.abs(p[:, 0]) <= f.half_width) & (np.abs(p[:, 1]) <= f.half_height)
        s[hit[~inside]] = np.nan
        hit, p = hit[inside], p[inside]
        hx, hy = f.gradient(p[:, 0], p[:, 1])
        normals = np.zeros((n, 3))
        normals[:, 2] = 1.0
        normals[hit] = np.stack([-hx, -hy, np.ones(len(hit))], axis=1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        colour = f.albedo(p[:, 0], p[:, 1])
        albedo = np.zeros((n,) + colour.shape[1:])
        albedo[hit] = colour
        return LocalHit(s, normals, albedo)

    def _prepare_local(self, points: np.ndarray) -> Starts:
        """Shadow rays start a hair above the surface, along its normal; the probe there is
        the same for every LED, so it is taken once."""
        hx, hy = self._field().gradient(points[:, 0], points[:, 1])
        normal = np.stack([-hx, -hy, np.ones(len(points))], axis=1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        lifted = points + normal * SHADOW_LIFT_MM
        return Starts(lifted, self._field().probe(lifted[:, 0], lifted[:, 1]))

    def _occluded_local(self, starts: Starts | np.ndarray, targets: np.ndarray) -> np.ndarray:
        f = self._field()
        if not isinstance(starts, Starts):
            starts = self._prepare_local(starts)
        start = starts.points
        d = targets - start
        # The ray is free once it is above the highest point, off the footprint or at the LED.
        end = np.ones(len(start))
        with np.errstate(divide="ignore", invalid="ignore"):
            up = d[:, 2] > 0
            end[up] = np.minimum(end[up], (f.h_max - start[up, 2]) / d[up, 2])
            for axis, half in ((0, f.half_width), (1, f.half_height)):
                leave = (np.sign(d[:, axis]) * half - start[:, axis]) / d[:, axis]
                end = np.where(np.isfinite(leave) & (d[:, axis] != 0), np.minimum(end, leave),
                               end)
        blocked = np.zeros(len(start), bool)
        dxy_all = np.hypot(d[:, 0], d[:, 1])
        # Rays that rise faster than the steepest slope can never meet the surface again.
        idx = np.flatnonzero((f.slope * dxy_all - d[:, 2] > 0) & (end > 0))
        st, d, end, dxy = start[idx], d[idx], end[idx], dxy_all[idx]
        pr = starts.probe.take(idx)
        dz = d[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_dxy = np.where(dxy > 0, 1.0 / dxy, np.inf)
            rise = np.where(dxy > 0, dz * inv_dxy, np.sign(dz) * 1e9)
        cur = np.zeros(idx.size)
        falling = bool(np.any(dz <= 0))
        for step_no in range(MAX_STEPS):
            if idx.size == 0:
                break
            p = st + d * cur[:, None]
            if step_no:
                pr = f.probe(p[:, 0], p[:, 1])
            g = p[:, 2] - pr.h
            hit = g < SHADOW_TOL_MM
            blocked[idx[hit]] = True
            if falling:             # a ray heading down: plain Lipschitz steps only
                pr.tops = []
            cur = cur + _safe_step(f, pr, p[:, 2], g, dz, dxy, inv_dxy, rise)
            keep = ~hit & (cur < end)
            idx, cur, st, d, end, dz, dxy, inv_dxy, rise = (
                a[keep] for a in (idx, cur, st, d, end, dz, dxy, inv_dxy, rise))
        return blocked


@dataclass
class Starts:
    """Shadow-ray start points (n, 3) and the probe taken there; indexable like an array."""

    points: np.ndarray
    probe: Probe

    def __len__(self) -> int:
        return len(self.points)

    def __getitem__(self, which: np.ndarray) -> Starts:
        return Starts(self.points[which], self.probe.take(which))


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
    maps = []
    for a in (col, row):
        m = np.zeros(rows * _REMAP_COLS, np.float32)
        m[:n] = a.ravel()
        maps.append(m.reshape(rows, _REMAP_COLS))
    out = cv2.remap(grid, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape((-1,) + extra)[:n].astype(float)


def _tiles(per_cell: np.ndarray, tile: int) -> np.ndarray:
    """Maximum of `per_cell` over tiles of `tile` x `tile` cells, then over each tile's 3 x 3
    neighbourhood: a bound valid within one tile's width of any point of the tile."""
    rows, cols = per_cell.shape
    tr, tc = -(-rows // tile), -(-cols // tile)
    padded = np.pad(per_cell, ((0, tr * tile - rows), (0, tc * tile - cols)), mode="edge")
    tiles = padded.reshape(tr, tile, tc, tile).max(axis=(1, 3)).astype(np.float32)
    return cv2.dilate(tiles, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)


class GridField:
    """A height map sampled on a regular grid (bilinear), e.g. an engraving drawn as an image.

    `heights` (rows, cols) covers |X| <= half_width, |Y| <= half_height, row 0 at the top
    (Y = +half_height); outside it the edge values continue.
    """

    def __init__(self, heights: np.ndarray, half_width: float, half_height: float) -> None:
        h = np.asarray(heights, dtype=np.float32)
        if h.ndim != 2 or min(h.shape) < 2:
            raise ValueError(f"height grid must be 2-D with at least 2x2 samples, got {h.shape}")
        self.h = h
        self.half_width, self.half_height = half_width, half_height
        rows, cols = h.shape
        self.cell_x = 2 * half_width / (cols - 1)
        self.cell_y = 2 * half_height / (rows - 1)
        gy, gx = np.gradient(h.astype(float), self.cell_y, self.cell_x)
        self.grad = np.dstack([gx, -gy]).astype(np.float32)        # rows run down
        self.hgrad = np.dstack([h, self.grad])
        # Bilinear interpolation is bounded, cell by cell, by its largest edge difference
        # quotients: a slope bound per tile, and maximum heights per cell for the pyramid.
        sx = np.abs(np.diff(h, axis=1)) / self.cell_x
        sy = np.abs(np.diff(h, axis=0)) / self.cell_y
        cell_slope = np.hypot(np.maximum(sx[:-1], sx[1:]), np.maximum(sy[:, :-1], sy[:, 1:]))
        self.slope = float(cell_slope.max()) * 1.01 + 1e-6
        self.slopes = _tiles(cell_slope, SLOPE_TILE_CELLS) * np.float32(1.01) + np.float32(1e-6)
        cell = min(self.cell_x, self.cell_y)
        self.reach_mm = SLOPE_TILE_CELLS * cell
        corners = np.maximum(np.maximum(h[:-1, :-1], h[:-1, 1:]), np.maximum(h[1:, :-1], h[1:, 1:]))
        self.max_levels = [(t, t * cell, _tiles(corners, t) + np.float32(1e-4))
                           for t in MAX_TILE_CELLS]

    def _colrow(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (x + self.half_width) / self.cell_x, (self.half_height - y) / self.cell_y

    def probe(self, x: np.ndarray, y: np.ndarray) -> Probe:
        col, row = self._colrow(x, y)
        h = sample_bilinear(self.h, col, row)
        rows, cols = self.h.shape
        ci = np.clip(col, 0, cols - 2).astype(np.intp)
        ri = np.clip(row, 0, rows - 2).astype(np.intp)
        slope = self.slopes[ri // SLOPE_TILE_CELLS, ci // SLOPE_TILE_CELLS]
        return Probe(h, slope, [(reach, tiles[ri // t, ci // t])
                                for t, reach, tiles in self.max_levels])

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return sample_bilinear(self.h, *self._colrow(x, y))

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        both = sample_bilinear(self.grad, *self._colrow(x, y))
        return both[:, 0], both[:, 1]

    def height_gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        out = sample_bilinear(self.hgrad, *self._colrow(x, y))
        return out[:, 0], out[:, 1], out[:, 2]

    def surface(self, albedo: Field) -> Surface:
        return Surface(self.height, self.gradient, albedo, self.half_width, self.half_height,
                       float(self.h.min()), float(self.h.max()), self.slope, self.reach_mm,
                       self.probe, self.height_gradient)
