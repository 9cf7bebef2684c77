"""Calibration scenes of the twin: a ChArUco board on a planar mirror, board views, a chrome ball.

Every pixel is ray cast (several sub-pixel samples, the lens's vignetting, then a small
Gaussian lens blur): the viewing ray is intersected with the board plane; on the paper it
samples OpenCV's own board image (cv2.aruco.CharucoBoard.generateImage) under the room light
(and, for the white-card scene, each LED's beam); inside the window it is
reflected by the mirror (Snell refraction through the front surface of a second-surface
mirror, reflection at its back, refraction out; Hecht, "Optics", ch. 4) and then sees whatever
the reflected ray meets: the lit LED (a disc of finite radius facing along its axis, radiance
falling as cos^(mu-1) off-axis for a cos^mu intensity pattern), the ring's PLA housing (glowing
near the lit LED), the camera body, a ceiling lamp, or the dim room. Nothing here uses the
calibration solver's equations; the pose generator only checks that spots land in the window.

Board frame: origin at the outer top-left corner of the printed grid, x along columns, y along
rows, z into the board; X_camera = R @ X_board + t (mm). The mirror's front surface is the
board plane; a second-surface mirror reflects at z = thickness.

Units: scenes render luminance (cd/m^2) for the exposure they are built for. The set-up's own
light (room, lamp, the lit LED seen in the mirror, at the calibration drive) is given in `Look`
as fractions of that exposure's full scale, as a person sets up a calibration to suit the
camera; the LEDs' light on the paper (the gain card) is physical: their candela, inverse-square
and Lambert's law, as in the object renderer.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from smartflash.core.atomic import atomic_write_bytes
from smartflash.core.exposure import saturation_luminance
from smartflash.sim.camera_model import (
    CameraModel,
    Exposure,
    Sensor,
    ShutterTiming,
    encode_image,
    file_extension,
)
from smartflash.sim.simrig import SimRig

DEFAULT_SIZE = (640, 426)
BAND_ROWS = 48


@dataclass(frozen=True)
class PrintedBoard:
    """The physical board: OpenCV ChArUco layout with a centred unprinted window."""

    squares_x: int = 13
    squares_y: int = 9
    square_mm: float = 20.0
    marker_mm: float = 15.0
    dictionary: str = "DICT_5X5_100"
    legacy_pattern: bool = False
    window_squares_x: int = 5
    window_squares_y: int = 5

    @property
    def size_mm(self) -> tuple[float, float]:
        return self.squares_x * self.square_mm, self.squares_y * self.square_mm

    @property
    def window_mm(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the window in board mm."""
        c0 = (self.squares_x - self.window_squares_x) // 2
        r0 = (self.squares_y - self.window_squares_y) // 2
        s = self.square_mm
        return (c0 * s, r0 * s, (c0 + self.window_squares_x) * s,
                (r0 + self.window_squares_y) * s)

    @property
    def window_centre_mm(self) -> np.ndarray:
        x0, y0, x1, y1 = self.window_mm
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])

    def in_window(self, b: np.ndarray, inset_mm: float = 0.0) -> np.ndarray:
        x0, y0, x1, y1 = self.window_mm
        return ((b[..., 0] > x0 + inset_mm) & (b[..., 0] < x1 - inset_mm)
                & (b[..., 1] > y0 + inset_mm) & (b[..., 1] < y1 - inset_mm))

    def texture(self, px_per_mm: float) -> np.ndarray:
        """The print as float32 in [0, 1] (1 = paper), window blank, pixel (i, j) covering
        board mm [j, j+1) / px_per_mm x [i, i+1) / px_per_mm."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        board = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_mm,
                                       self.marker_mm, dictionary)
        board.setLegacyPattern(self.legacy_pattern)
        w_mm, h_mm = self.size_mm
        image = board.generateImage((int(round(w_mm * px_per_mm)), int(round(h_mm * px_per_mm))),
                                    marginSize=0, borderBits=1)
        x0, y0, x1, y1 = (int(round(v * px_per_mm)) for v in self.window_mm)
        image[y0:y1, x0:x1] = 255
        return image.astype(np.float32) / 255.0

    def inner_corners_mm(self) -> np.ndarray:
        """Board-frame chessboard corners (N, 3) away from the window (what a detector can use)."""
        s = self.square_mm
        x0, y0, x1, y1 = self.window_mm
        pts = [(c * s, r * s, 0.0) for r in range(1, self.squares_y)
               for c in range(1, self.squares_x)
               if not (x0 - s < c * s < x1 + s and y0 - s < r * s < y1 + s)]
        return np.array(pts)


@dataclass(frozen=True)
class Mirror:
    """Planar mirror under the window: first-surface (thickness 0) or second-surface."""

    thickness_mm: float = 0.0
    index: float = 1.49
    reflectance: float = 0.9


@dataclass(frozen=True)
class BoardPose:
    """Board-to-camera rigid motion: X_camera = R @ X_board + t (mm)."""

    R: np.ndarray
    t: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        """Board z axis (into the board, away from the camera) in the camera frame."""
        return self.R[:, 2]

    def to_json(self) -> dict[str, Any]:
        rvec, _ = cv2.Rodrigues(self.R)
        return {"R": self.R.tolist(), "t_mm": self.t.tolist(),
                "rvec": rvec.ravel().tolist(), "normal": self.normal.tolist()}


@dataclass(frozen=True)
class Lamp:
    """A ceiling lamp (a bright ball) somewhere behind the camera, seen in the mirror."""

    position_mm: np.ndarray
    radius_mm: float = 40.0
    value: float = 0.5


@dataclass(frozen=True)
class Look:
    """Radiometry of the calibration set-up, as fractions of full scale at the scene's exposure
    (the LEDs' light on the paper is not here: it comes from their candela)."""

    ambient: float = 0.6          # room light on the paper (a white patch reads albedo * this)
    paper: float = 0.85
    ink: float = 0.05
    table: float = 0.3
    room: float = 0.06            # the room seen in the mirror
    housing: float = 0.04         # the unlit ring housing and the LEDs' dark lenses
    body: float = 0.01            # camera body and lens front
    body_radius_mm: float = 32.0
    housing_width_mm: float = 14.0
    led_radius_mm: float = 2.5
    led_value: float = 0.75       # the lit LED seen on its axis (calibration drive level)
    glow: float = 0.0             # PLA glow next to the lit LED, fraction of led_value
    glow_sigma_mm: float = 7.0
    flicker: float = 0.0          # per-frame relative spread of the room light (mains flicker)
    supersample: int = 3
    blur_px: float = 0.5
    paper_lit: bool = False       # the lit LED also lights the paper (full drive: gain scenes)


def _normalise(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _disc_hit(origins: np.ndarray, dirs: np.ndarray, centre: np.ndarray, normal: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Ray/plane intersection: (distance along ray, hit points); distance <= 0 means a miss."""
    denom = dirs @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((centre - origins) @ normal) / denom
    s = np.where(np.isfinite(s), s, -1.0)
    return s, origins + s[:, None] * dirs


def _bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of `image` at pixel coordinates (x, y), edges clamped (cv2.remap, fed
    in rows of at most 32000 samples, its limit)."""
    n = len(x)
    width = 32000
    rows = -(-n // width)
    pad = rows * width - n
    mx = np.pad(x.astype(np.float32), (0, pad)).reshape(rows, width)
    my = np.pad(y.astype(np.float32), (0, pad)).reshape(rows, width)
    out = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.ravel()[:n]


def _image(camera: CameraModel, look: Look, values: np.ndarray) -> np.ndarray:
    """The pixel image (float32) of sub-pixel scene values: the lens's vignetting on the
    average over each pixel's samples, then the lens blur."""
    s = look.supersample
    out = values.reshape(camera.height, s, camera.width, s).mean(axis=(1, 3))
    out *= camera.relative_illumination()
    if look.blur_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), look.blur_px, borderType=cv2.BORDER_REFLECT)
    return out.astype(np.float32)


class _Surroundings:
    """What a ray leaving a mirror (or the chrome ball) meets near the rig: the lit LED (a
    disc of finite radius facing along its axis), the ring's PLA housing (glowing next to the
    lit LED), the camera body, a ceiling lamp, or the dim room."""

    def __init__(self, rig: SimRig, look: Look, lamp: Lamp | None) -> None:
        self.rig, self.look, self.lamp = rig, look, lamp
        self._ring_z = float(np.mean(rig.positions_mm[:, 2]))
        radii = np.linalg.norm(rig.positions_mm[:, :2], axis=1)
        self._ring_r = (float(radii.min()), float(radii.max()))
        self._ring: tuple[np.ndarray, np.ndarray] | None = None

    def _ring_hits(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which rays hit the ring housing (an annulus in the LEDs' plane), and where."""
        s, ring = _disc_hit(origins, dirs, np.array([0.0, 0.0, self._ring_z]),
                            np.array([0.0, 0.0, 1.0]))
        radius = np.hypot(ring[:, 0], ring[:, 1])
        half = self.look.housing_width_mm / 2
        return (s > 0) & (radius > self._ring_r[0] - half) & (radius < self._ring_r[1] + half), ring

    def environment(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """What reflected rays see with all LEDs off: room, lamp, camera body, ring housing."""
        look = self.look
        values = np.full(len(dirs), look.room, np.float32)
        if self.lamp is not None:
            to_lamp = self.lamp.position_mm - origins
            along = np.einsum("ij,ij->i", to_lamp, dirs)
            miss2 = np.einsum("ij,ij->i", to_lamp, to_lamp) - along ** 2
            values[(along > 0) & (miss2 < self.lamp.radius_mm ** 2)] = self.lamp.value
        s, body = _disc_hit(origins, dirs, np.zeros(3), np.array([0.0, 0.0, 1.0]))
        values[(s > 0) & (np.hypot(body[:, 0], body[:, 1]) < look.body_radius_mm)] = look.body
        values[self._ring_hits(origins, dirs)[0]] = look.housing
        return values

    def led_light(self, origins: np.ndarray, dirs: np.ndarray, led: int,
                   unlit: np.ndarray) -> np.ndarray:
        """Values seen along reflected rays with LED `led` lit, given the unlit values.

        Only rays passing the LED's plane near it are traced exactly (the rest cannot reach
        the LED disc or its glow)."""
        look, rig = self.look, self.rig
        values = unlit.copy()
        gain, centre, axis = float(rig.gains[led]), rig.positions_mm[led], rig.axes[led]
        housing, ring = self._ring_cache(origins, dirs)
        reach = look.led_radius_mm + 6.0 + (4.0 * look.glow_sigma_mm if look.glow > 0 else 0.0)
        near = np.flatnonzero(np.sum((ring - centre) ** 2, axis=1) < reach ** 2)
        if look.glow > 0:
            glowing = near[housing[near]]
            d2 = np.sum((ring[glowing] - centre) ** 2, axis=1)
            values[glowing] += (look.glow * look.led_value * gain
                                * np.exp(-d2 / (2 * look.glow_sigma_mm ** 2))).astype(np.float32)
        o, d = origins[near], dirs[near]
        s, disc = _disc_hit(o, d, centre, axis)
        lit = (s > 0) & (np.sum((disc - centre) ** 2, axis=1) < look.led_radius_mm ** 2)
        cos_e = np.clip(-(d[lit] @ axis), 0.0, 1.0)
        values[near[lit]] = look.led_value * gain * cos_e ** (rig.mu[led] - 1.0)
        return values

    def _ring_cache(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Housing hits, traced once: a scene always asks about the same reflected rays."""
        if self._ring is None:
            housing, ring = self._ring_hits(origins, dirs)
            self._ring = housing, ring.astype(np.float32)
        return self._ring


CACHED_RAYS_MAX = 12_000_000


def _ray_bands(camera: CameraModel, supersample: int, chunk_rows: int = 64):
    """Unit rays, float32, through s x s sub-pixel samples, in bands of `chunk_rows` image
    rows: yields (first flat index, rays (n, 3)) in the (H, s, W, s) order. Small images reuse
    one cached ray array; large ones compute each band afresh (full 18 MP stays in memory)."""
    per_row = camera.width * supersample ** 2
    if camera.height * per_row <= CACHED_RAYS_MAX:
        rays = _subpixel_rays(camera, supersample).reshape(-1, 3)
        for top in range(0, camera.height, chunk_rows):
            yield top * per_row, rays[top * per_row:(top + chunk_rows) * per_row]
        return
    for top in range(0, camera.height, chunk_rows):
        rows = np.arange(top, min(top + chunk_rows, camera.height))
        yield top * per_row, _rays_for_rows(camera, supersample, rows)


def _rays_for_rows(camera: CameraModel, supersample: int, rows: np.ndarray) -> np.ndarray:
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    v = (rows[:, None] + offsets[None, :]).ravel()
    u = (np.arange(camera.width)[:, None] + offsets[None, :]).ravel()
    vv, uu = np.meshgrid(v, u, indexing="ij")
    return camera.rays(uu, vv).reshape(-1, 3).astype(np.float32)


@lru_cache(maxsize=2)
def _subpixel_rays(camera: CameraModel, supersample: int) -> np.ndarray:
    """Unit rays (H, s, W, s, 3) float32 through s x s sub-pixel samples of every pixel."""
    rays = np.concatenate([_rays_for_rows(camera, supersample, np.arange(top, min(
        top + BAND_ROWS, camera.height))) for top in range(0, camera.height, BAND_ROWS)])
    return rays.reshape(camera.height, supersample, camera.width, supersample, 3)


class CalibrationScene:
    """The board (optionally on a mirror) at one pose in front of the rig.

    The geometry (where every sub-pixel ray lands, what the mirror sends it to) is traced once;
    each frame then only re-shades the rays leaving the mirror for the LED that is lit.
    """

    def __init__(self, camera: CameraModel, board: PrintedBoard, pose: BoardPose, rig: SimRig,
                 mirror: Mirror | None = None, lamp: Lamp | None = None,
                 look: Look | None = None, exposure: Exposure | None = None) -> None:
        self.camera, self.board, self.pose, self.rig = camera, board, pose, rig
        self.mirror, self.lamp, self.look = mirror, lamp, look or Look()
        self._full_scale = _full_scale_cd_m2(exposure)
        mm_per_px = float(np.linalg.norm(pose.t)) / camera.fx
        ppm = float(np.clip(1.5 * self.look.supersample / mm_per_px, 4.0, 24.0))
        self._ppm = max(1, round(ppm * board.square_mm)) / board.square_mm
        self._texture = board.texture(self._ppm)
        self._world = _Surroundings(rig, self.look, lamp)
        self._traced: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._paper: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _trace(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(room-lit values of all sub-pixel rays, indices of the rays leaving the mirror,
        their origins, their directions)."""
        if self._traced is None:
            cam, ss = self.camera, self.look.supersample
            base = np.empty(cam.width * cam.height * ss * ss, np.float32)
            index, origins, dirs, paper = [], [], [], []
            for start, band in _ray_bands(cam, ss):
                values, sel, o, d, lit = self._shade_room(band.astype(float))
                base[start:start + len(band)] = values
                index.append(sel + start)
                origins.append(o.astype(np.float32))
                dirs.append(d.astype(np.float32))
                paper.append((lit[0] + start, lit[1].astype(np.float32), lit[2]))
            self._traced = (base, np.concatenate(index), np.concatenate(origins),
                            np.concatenate(dirs))
            self._paper = tuple(np.concatenate([p[i] for p in paper]) for i in range(3))
        return self._traced

    def render(self, led: int | None = None, room_scale: float = 1.0) -> np.ndarray:
        """Noise-free luminance (cd/m^2, float32, H x W) with LED `led` lit (None: all off);
        `room_scale` scales the room light (flicker between frames)."""
        if led is not None and not 0 <= led < self.rig.count:
            raise ValueError(f"LED index {led} outside 0..{self.rig.count - 1}")
        base, index, origins, dirs = self._trace()
        values = base * np.float32(room_scale)
        if led is not None and len(index):
            reflectance = self.mirror.reflectance if self.mirror is not None else 0.0
            lit = self._world.led_light(origins, dirs, led, values[index] / reflectance)
            values[index] = reflectance * lit
        if led is not None and self.look.paper_lit:
            self._light_paper(values, led)
        return _image(self.camera, self.look, values) * np.float32(self._full_scale)

    def _light_paper(self, values: np.ndarray, led: int) -> None:
        """Add LED `led`'s light on the matte paper: the luminance rho * I * gain *
        cos^mu(off-axis) * cos(incidence) / (pi r^2) (inverse-square and Lambert's cosine law,
        I in cd, r in m), as a fraction of the scene's full-scale luminance."""
        assert self._paper is not None
        index, points, albedo = self._paper
        rig = self.rig
        to_led = rig.positions_mm[led] - points
        r2 = np.sum(to_led ** 2, axis=1)
        ldir = to_led / np.sqrt(r2)[:, None]
        cos_in = np.clip(-(ldir @ self.pose.R[:, 2]), 0.0, None)
        emission = rig.emission(led, -ldir)
        luminance = (albedo * rig.intensity_cd * rig.gains[led] * emission * cos_in
                     / (np.pi * r2 * 1e-6))
        values[index] += (luminance / self._full_scale).astype(np.float32)

    def _shade_room(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                     np.ndarray, tuple[np.ndarray, ...]]:
        look, R, t = self.look, self.pose.R, self.pose.t
        n = R[:, 2]
        values = np.full(len(rays), look.table * look.ambient, np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (t @ n) / (rays @ n)
        lam = np.where(np.isfinite(lam), lam, -1.0)
        hits = rays * lam[:, None]
        b = (hits - t) @ R
        w_mm, h_mm = self.board.size_mm
        on_board = (lam > 0) & (b[:, 0] >= 0) & (b[:, 0] < w_mm) & (b[:, 1] >= 0) & (b[:, 1] < h_mm)
        window = on_board & self.board.in_window(b) if self.mirror is not None else on_board & False
        paper = on_board & ~window
        if paper.any():
            tex = _bilinear(self._texture, b[paper, 0] * self._ppm - 0.5,
                            b[paper, 1] * self._ppm - 0.5)
            albedo = look.ink + (look.paper - look.ink) * tex
            values[paper] = albedo * look.ambient
        lit_paper: tuple[np.ndarray, ...] = (np.zeros(0, np.intp), np.zeros((0, 3)), np.zeros(0))
        if look.paper_lit and paper.any():
            lit_paper = (np.flatnonzero(paper), hits[paper], albedo)
        sel = np.flatnonzero(window)
        origins, dirs = np.zeros((0, 3)), np.zeros((0, 3))
        if len(sel):
            keep, origins, dirs = self._mirror(rays[sel], hits[sel])
            values[sel] = 0.0
            sel, origins, dirs = sel[keep], origins[keep], dirs[keep]
            values[sel] = self.mirror.reflectance * self._world.environment(origins, dirs)
        return values, sel, origins, dirs, lit_paper

    def _mirror(self, rays: np.ndarray, front: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For camera rays hitting the mirror's front surface: which leave it through the window
        (not under the paper), where they leave, and their reflected direction."""
        mirror, n, R, t = self.mirror, self.pose.R[:, 2], self.pose.R, self.pose.t
        assert mirror is not None
        cos_i = rays @ n
        reflected = rays - 2.0 * cos_i[:, None] * n
        if mirror.thickness_mm == 0:
            return np.ones(len(rays), bool), front, reflected
        eta = 1.0 / mirror.index
        cos_t = np.sqrt(1.0 - eta ** 2 * (1.0 - cos_i ** 2))
        inside = eta * rays + (cos_t - eta * cos_i)[:, None] * n     # refracted, unit length
        depth = mirror.thickness_mm / (inside @ n)
        lateral = inside - (inside @ n)[:, None] * n
        exit_points = front + 2.0 * depth[:, None] * lateral
        return self.board.in_window((exit_points - t) @ R), exit_points, reflected


def _full_scale_cd_m2(exposure: Exposure | None) -> float:
    """The luminance that fills full scale at `exposure` (default: the shipped config's)."""
    e = exposure or Exposure.shipped()
    return saturation_luminance(e.aperture, e.iso, e.shutter_s)


def _mirrored(rig: SimRig, pose: BoardPose) -> np.ndarray:
    """The LEDs' virtual images (N, 3) in the board plane as a first-surface mirror."""
    n, t = pose.normal, pose.t
    return rig.positions_mm - 2.0 * ((rig.positions_mm - t) @ n)[:, None] * n


def reflections_on_board(rig: SimRig, pose: BoardPose) -> np.ndarray:
    """Board-frame points (N, 3) where the camera's rays to the virtual images cross the plane."""
    mirrored = _mirrored(rig, pose)
    on_plane = mirrored * ((pose.t @ pose.normal) / (mirrored @ pose.normal))[:, None]
    return (on_plane - pose.t) @ pose.R


def mirrored_led_pixels(camera: CameraModel, rig: SimRig, pose: BoardPose) -> np.ndarray:
    """Where each LED's image in a first-surface mirror projects (pose checks, tests)."""
    return camera.project(_mirrored(rig, pose))


def slide_board(rig: SimRig, pose: BoardPose, led: int, board_xy: tuple[float, float]
                ) -> BoardPose:
    """The same mirror plane with the board slid within it so that LED `led`'s reflection falls
    at board (x, y) mm: on the paper (the user's thumb or the print covering it) or across the
    window edge. The other reflections move with it."""
    shift = reflections_on_board(rig, pose)[led, :2] - np.asarray(board_xy, float)
    return BoardPose(pose.R, pose.t + pose.R @ np.array([*shift, 0.0]))


def _pose_facing(axis_z: np.ndarray, roll: float, anchor_board: np.ndarray,
                 anchor_cam: np.ndarray) -> BoardPose:
    z = _normalise(axis_z)
    x = _normalise(np.array([1.0, 0.0, 0.0]) - z[0] * z)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    R = np.stack([x, y, z], axis=1)
    return BoardPose(R, anchor_cam - R @ anchor_board)


def _in_image(camera: CameraModel, px: np.ndarray, margin: float) -> np.ndarray:
    return ((px[..., 0] > margin) & (px[..., 0] < camera.width - 1 - margin)
            & (px[..., 1] > margin) & (px[..., 1] < camera.height - 1 - margin))


def _visible_fraction(camera: CameraModel, board: PrintedBoard, pose: BoardPose) -> float:
    pts = board.inner_corners_mm() @ pose.R.T + pose.t
    return float(np.mean(_in_image(camera, camera.project(pts), 4.0)))


def mirror_poses(camera: CameraModel, rig: SimRig, board: PrintedBoard, count: int, seed: int = 0,
                 distance_mm: tuple[float, float] = (380.0, 520.0),
                 tilt_deg: tuple[float, float] = (5.0, 15.0)) -> list[BoardPose]:
    """`count` mirror poses tilted within `tilt_deg` in varied directions, every LED's
    reflection at least 8 mm inside the window and in the image."""
    rng = np.random.default_rng(seed)
    poses: list[BoardPose] = []
    for k in range(count):
        for _attempt in range(500):
            phi = 2 * np.pi * (k + rng.uniform(-0.3, 0.3)) / max(count, 1)
            alpha = np.radians(rng.uniform(*tilt_deg))
            away = np.array([np.sin(alpha) * np.cos(phi), np.sin(alpha) * np.sin(phi),
                             np.cos(alpha)])
            foot = rng.uniform(*distance_mm) * away
            pose = _pose_facing(away, rng.uniform(-0.4, 0.4), board.window_centre_mm, foot)
            offset = pose.R @ np.array([*rng.uniform(-8.0, 8.0, 2), 0.0])
            pose = BoardPose(pose.R, pose.t + offset)
            if _mirror_pose_ok(camera, rig, board, pose):
                poses.append(pose)
                break
        else:
            raise ValueError(f"no mirror pose {k} found with every LED spot in the window; "
                             "the window is too small for the ring or the view too narrow")
    return poses


def _mirror_pose_ok(camera: CameraModel, rig: SimRig, board: PrintedBoard,
                    pose: BoardPose) -> bool:
    t = pose.t
    b = reflections_on_board(rig, pose)
    corners = np.array([[x, y, 0.0] for x in board.window_mm[::2] for y in board.window_mm[1::2]])
    window_px = camera.project(corners @ pose.R.T + t)
    return bool(np.all(board.in_window(b, 8.0))
                and np.all(_in_image(camera, mirrored_led_pixels(camera, rig, pose), 10.0))
                and np.all(_in_image(camera, window_px, 2.0))
                and _visible_fraction(camera, board, pose) > 0.5)


def view_poses(camera: CameraModel, board: PrintedBoard, count: int, seed: int = 0,
               distance_mm: tuple[float, float] = (450.0, 700.0),
               tilt_deg: tuple[float, float] = (15.0, 40.0)) -> list[BoardPose]:
    """Board views for intrinsics: tilted `tilt_deg` in varied directions, centres spread over
    the frame, at least 60 % of the usable corners in the image."""
    rng = np.random.default_rng(seed)
    centre = np.array([*np.array(board.size_mm) / 2, 0.0])
    poses: list[BoardPose] = []
    for k in range(count):
        for _attempt in range(500):
            target = rng.uniform([0.2, 0.2], [0.8, 0.8]) * camera.size
            ray = camera.rays(np.array(target[0]), np.array(target[1]))
            phi = 2 * np.pi * (k + rng.uniform(-0.3, 0.3)) / max(count, 1)
            alpha = np.radians(rng.uniform(*tilt_deg))
            tilt = np.array([np.sin(alpha) * np.cos(phi), np.sin(alpha) * np.sin(phi),
                             np.cos(alpha)])
            pose = _pose_facing(tilt, rng.uniform(-0.5, 0.5), centre,
                                rng.uniform(*distance_mm) * ray)
            if _visible_fraction(camera, board, pose) > 0.6:
                poses.append(pose)
                break
        else:
            raise ValueError(f"no board view {k} found with most of the board in the image")
    return poses


@dataclass
class SessionSpec:
    """Everything `render_mirror_session` draws from (defaults: the twin's rig and camera)."""

    camera: CameraModel
    rig: SimRig
    board: PrintedBoard = field(default_factory=PrintedBoard)
    mirror: Mirror = field(default_factory=Mirror)
    look: Look = field(default_factory=Look)
    sensor: Sensor = field(default_factory=Sensor)
    exposure: Exposure = field(default_factory=Exposure.shipped)
    lamp: bool = False
    noise: bool = True


def _lamp_for(camera: CameraModel, spec: SessionSpec, pose: BoardPose) -> Lamp:
    """A lamp whose reflection falls in a window corner, away from the LED spots."""
    x0, y0, x1, y1 = spec.board.window_mm
    corner = np.array([x0 + 0.22 * (x1 - x0), y0 + 0.2 * (y1 - y0), 0.0])
    point = pose.R @ corner + pose.t
    d = _normalise(point)
    r = d - 2.0 * (d @ pose.normal) * pose.normal
    return Lamp(position_mm=point + 1500.0 * r)


def _write(path: Path, linear: np.ndarray, image_format: str) -> None:
    atomic_write_bytes(path, encode_image(linear, image_format))


def render_mirror_session(out_dir: str | os.PathLike[str], poses: int = 6,
                          size: tuple[int, int] = DEFAULT_SIZE, image_format: str = "jpeg",
                          seed: int = 0, views: int = 12, spec: SessionSpec | None = None,
                          lamp: bool | None = None, glow: float | None = None,
                          mirror_thickness_mm: float | None = None,
                          mirror_list: list[BoardPose] | None = None) -> Path:
    """Write a full calibration session: DIR/views/view-NN.*, DIR/pose-K/{ambient,0..N-1}.*
    and DIR/rig.json (true K, dist, LEDs, board and mirror poses).

    Defaults: the 1200D with a 35 mm lens scaled to `size`, mild barrel distortion, the twin's
    default LED ring, a first-surface mirror; `lamp`, `glow` and `mirror_thickness_mm` switch
    on the distractors and a second-surface mirror. `mirror_list` replaces the generated
    mirror poses (e.g. with `slide_board` to hide a reflection or cut it at the window edge).
    """
    out = Path(out_dir)
    ext = file_extension(image_format)
    if spec is None:
        camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(*size)
        spec = SessionSpec(camera=camera, rig=SimRig.ring(seed=seed))
    if lamp is not None:
        spec = replace(spec, lamp=lamp)
    if glow is not None:
        spec = replace(spec, look=replace(spec.look, glow=glow, flicker=0.03 if glow else 0.0))
    if mirror_thickness_mm is not None:
        spec = replace(spec, mirror=replace(spec.mirror, thickness_mm=mirror_thickness_mm))
    camera, rng = spec.camera, np.random.default_rng(seed + 1)
    noise_rng = rng if spec.noise else None
    view_list = view_poses(camera, spec.board, views, seed) if views else []
    for k, pose in enumerate(view_list):
        image = CalibrationScene(camera, spec.board, pose, spec.rig, spec.mirror,
                                 look=spec.look, exposure=spec.exposure).render()
        _write(out / "views" / f"view-{k:02d}.{ext}",
               spec.sensor.expose(image, spec.exposure, rng=noise_rng), image_format)
    if mirror_list is None:
        mirror_list = mirror_poses(camera, spec.rig, spec.board, poses, seed)
    records = []
    for k, pose in enumerate(mirror_list):
        lamp_obj = _lamp_for(camera, spec, pose) if spec.lamp else None
        scene = CalibrationScene(camera, spec.board, pose, spec.rig, spec.mirror, lamp_obj,
                                 spec.look, spec.exposure)
        folder = out / f"pose-{k}"
        for led in [None, *range(spec.rig.count)]:
            scale = 1.0 + spec.look.flicker * rng.uniform(-1.0, 1.0)
            image = spec.sensor.expose(scene.render(led, scale), spec.exposure, rng=noise_rng)
            _write(folder / f"{'ambient' if led is None else led}.{ext}", image, image_format)
        records.append({"folder": folder.name, "board_to_camera": pose.to_json(),
                        "spots_px_first_surface": mirrored_led_pixels(camera, spec.rig,
                                                                      pose).tolist(),
                        "lamp_mm": None if lamp_obj is None else lamp_obj.position_mm.tolist()})
    spec.rig.save(out / "rig.json", camera, board=asdict(spec.board),
                  mirror=asdict(spec.mirror), image_size=list(camera.size),
                  mirror_poses=records,
                  views=[{"file": f"views/view-{k:02d}.{ext}", "board_to_camera": p.to_json()}
                         for k, p in enumerate(view_list)])
    return out


def _card_scene(spec: SessionSpec | None, size: tuple[int, int], seed: int,
                distance_mm: float) -> tuple[SessionSpec, CalibrationScene, np.random.Generator]:
    """The board with a white card in its window, nearly frontal at `distance_mm`."""
    if spec is None:
        camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(*size)
        spec = SessionSpec(camera=camera, rig=SimRig.ring(seed=seed))
    look = replace(spec.look, paper_lit=True, ambient=0.15, supersample=2)
    rng = np.random.default_rng(seed + 2)
    tilt = np.radians(rng.uniform(3.0, 8.0))
    phi = rng.uniform(0.0, 2 * np.pi)
    axis = np.array([np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), np.cos(tilt)])
    centre = np.array([*np.array(spec.board.size_mm) / 2, 0.0])
    pose = _pose_facing(axis, rng.uniform(-0.1, 0.1), centre, np.array([0, 0, distance_mm]))
    return spec, CalibrationScene(spec.camera, spec.board, pose, spec.rig, look=look,
                                  exposure=spec.exposure), rng


def render_response_bracket(out_dir: str | os.PathLike[str], profile: str = "standard",
                            size: tuple[int, int] = DEFAULT_SIZE, seed: int = 0,
                            spec: SessionSpec | None = None, led: int = 0,
                            distance_mm: float = 320.0, step_stops: float | None = None,
                            speeds: Sequence[str] | None = None, nominal: bool = False,
                            timing: ShutterTiming | None = None,
                            grade: float = 0.0) -> Path:
    """The gain step's white card lit by LED `led`, exposed at the bracket of shutter speeds
    the appliance takes (rig.bracket_plan over `speeds`, default the EOS 1200D's list, in
    steps of `step_stops`) and developed as the camera's JPEG under tone `profile`:
    DIR/bracket-NN.jpg and DIR/bracket.json.

    Each frame lasts the APEX time behind its label plus the shutter's error (`timing`,
    seeded); bracket.json records the label and, as the appliance does, its APEX time
    (`nominal`: the label's face value instead, as a tool that parses labels would write).
    `grade` > 0 lights the card over a wider range: its irradiance falls by `grade` stops
    from one side of the frame to the other (a card lit from the side)."""
    from smartflash.core.shutter import grid_of
    from smartflash.rig.bracket_plan import BRACKET_STEP_STOPS, bracket_speeds
    from smartflash.sim.camera import CANON_SHUTTER_SPEEDS
    from smartflash.sim.camera_model import encode_samples
    from smartflash.sim.dng import RawFormat
    from smartflash.sim.engine import develop_frame

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec, scene, rng = _card_scene(spec, size, seed, distance_mm)
    luminance = scene.render(led)
    if grade:
        ramp = np.linspace(0.0, -grade, luminance.shape[1], dtype=np.float32)
        factor = np.exp2(ramp).reshape(1, -1, *([1] * (luminance.ndim - 2)))
        luminance = luminance * factor
    short = replace(spec.exposure, shutter_s=1e-4)
    level = float(np.median(spec.sensor.expose(luminance, short)))
    timing = ShutterTiming() if timing is None else timing
    shutter_rng = np.random.default_rng(seed + 7919)
    records = []
    speeds = CANON_SHUTTER_SPEEDS if speeds is None else speeds
    plan = bracket_speeds(speeds, 1e-4 / level, grid=grid_of(speeds),
                          step=BRACKET_STEP_STOPS if step_stops is None else step_stops)
    for k, speed in enumerate(plan):
        actual = timing.actual(speed.seconds, shutter_rng)
        (_, data), = develop_frame(luminance, spec.sensor,
                                   replace(spec.exposure, shutter_s=actual),
                                   rng if spec.noise else None, "jpeg", profile, RawFormat(),
                                   encode_samples)
        name = f"bracket-{k:02d}.jpg"
        atomic_write_bytes(out / name, data)
        recorded = speed.nominal_s if nominal else speed.seconds
        records.append({"file": name, "shutter_speed": speed.label, "shutter_s": recorded,
                        "true_s": actual})
    atomic_write_bytes(out / "bracket.json", json.dumps(
        {"led": led, "profile": profile, "shutter_grid": grid_of(speeds), "frames": records},
        indent=1).encode("ascii"))
    return out


def render_gain_session(out_dir: str | os.PathLike[str], size: tuple[int, int] = DEFAULT_SIZE,
                        image_format: str = "jpeg", seed: int = 0,
                        spec: SessionSpec | None = None, distance_mm: float = 320.0) -> Path:
    """The board with a white card in its window (a matte white plane) nearly frontal at
    `distance_mm`, lit by each LED at full drive: DIR/ambient.*, DIR/0.* ... and DIR/rig.json
    (true gains and board pose)."""
    out = Path(out_dir)
    spec, scene, rng = _card_scene(spec, size, seed, distance_mm)
    pose, look = scene.pose, scene.look
    ext = file_extension(image_format)
    noise_rng = rng if spec.noise else None
    for led in [None, *range(spec.rig.count)]:
        image = spec.sensor.expose(scene.render(led), spec.exposure, rng=noise_rng)
        _write(out / f"{'ambient' if led is None else led}.{ext}", image, image_format)
    spec.rig.save(out / "rig.json", spec.camera, board=asdict(spec.board),
                  board_to_camera=pose.to_json(), paper_albedo=look.paper)
    return out


@dataclass(frozen=True)
class ChromeBall:
    """A polished steel ball (specular, reflectance ~0.6) in front of a matte backdrop."""

    centre_mm: np.ndarray
    radius_mm: float = 25.0
    reflectance: float = 0.6
    backdrop_mm: float = 150.0       # backdrop plane this far behind the ball's centre


class ChromeSphereScene:
    """The rig seen in a chrome ball: each LED's highlight where the ball mirrors it."""

    def __init__(self, camera: CameraModel, rig: SimRig, ball: ChromeBall,
                 look: Look | None = None, lamp: Lamp | None = None,
                 exposure: Exposure | None = None) -> None:
        self.camera, self.rig, self.ball, self.look = camera, rig, ball, look or Look()
        self._full_scale = _full_scale_cd_m2(exposure)
        self._world = _Surroundings(rig, self.look, lamp)
        rays = _subpixel_rays(camera, self.look.supersample).reshape(-1, 3).astype(float)
        c, r = np.asarray(ball.centre_mm, float), ball.radius_mm
        along = rays @ c
        miss2 = c @ c - along ** 2
        hit = (along > 0) & (miss2 < r * r)
        self._index = np.flatnonzero(hit)
        dist = along[hit] - np.sqrt(r * r - miss2[hit])
        points = rays[hit] * dist[:, None]
        normals = (points - c) / r
        d = rays[hit]
        self._origins = points
        self._dirs = d - 2.0 * np.sum(d * normals, axis=1, keepdims=True) * normals
        self._base = np.full(len(rays), self.look.table * self.look.ambient, np.float32)
        self._base[self._index] = ball.reflectance * self._world.environment(self._origins,
                                                                             self._dirs)

    def render(self, led: int | None = None, room_scale: float = 1.0) -> np.ndarray:
        """Noise-free luminance (cd/m^2, float32, H x W) with LED `led` lit (None: all off)."""
        values = self._base * np.float32(room_scale)
        if led is not None:
            unlit = values[self._index] / self.ball.reflectance
            values[self._index] = self.ball.reflectance * self._world.led_light(
                self._origins, self._dirs, led, unlit)
        return _image(self.camera, self.look, values) * np.float32(self._full_scale)


def render_sphere_session(out_dir: str | os.PathLike[str], poses: int = 1,
                          size: tuple[int, int] = DEFAULT_SIZE, image_format: str = "jpeg",
                          seed: int = 0, spec: SessionSpec | None = None,
                          radius_mm: float = 25.0) -> Path:
    """A chrome ball at `poses` places around the working distance: DIR/pose-K/{ambient,0..}.*
    and DIR/rig.json (true K, dist, LEDs and every ball's centre and radius)."""
    out = Path(out_dir)
    if spec is None:
        camera = CameraModel.canon_1200d(k1=-0.05, k2=0.05).scaled(*size)
        spec = SessionSpec(camera=camera, rig=SimRig.ring(seed=seed))
    rng = np.random.default_rng(seed + 3)
    noise_rng = rng if spec.noise else None
    ext = file_extension(image_format)
    balls = []
    for k in range(poses):
        centre = np.array([*rng.uniform(-40.0, 40.0, 2), rng.uniform(260.0, 340.0)])
        ball = ChromeBall(centre, radius_mm)
        scene = ChromeSphereScene(spec.camera, spec.rig, ball, spec.look, exposure=spec.exposure)
        for led in [None, *range(spec.rig.count)]:
            image = spec.sensor.expose(scene.render(led), spec.exposure, rng=noise_rng)
            _write(out / f"pose-{k}" / f"{'ambient' if led is None else led}.{ext}", image,
                   image_format)
        balls.append({"folder": f"pose-{k}", "centre_mm": centre.tolist(),
                      "radius_mm": radius_mm})
    spec.rig.save(out / "rig.json", spec.camera, spheres=balls, image_size=list(spec.camera.size))
    return out
