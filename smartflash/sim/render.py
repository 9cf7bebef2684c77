"""Forward radiometric model of the rig: what each pixel sees when given LEDs are on.

Written from first principles, independently of any solver, in photometric units. A near point
light of luminous intensity I * gain * cos^mu(angle off its axis) candela at distance r metres
produces the illuminance E = I * gain * cos^mu / r^2 lux on a surface patch facing it (inverse-
square law) and E * cos(theta) on a patch whose normal makes the angle theta with the direction
to the light (Lambert's cosine law); a Lambertian surface of albedo rho then has the luminance
rho * E * cos(theta) / pi cd/m^2, and a glossy surface adds its microfacet lobe f_s E
cos(theta) (GGX, Smith, Schlick: sim/brdf.py). A light blocked by the geometry (a cast shadow,
tested by marching from the surface point toward the light) contributes nothing. The room
light, an illuminance of `room_lux` reaching every surface alike, adds rho * room_lux / pi
everywhere on the object, in every frame. The camera (camera_model.Sensor) turns luminance into
a signal. A rig with a cross-polarised kit (sim/brdf.py `Polariser`) passes transmission^2 of
the diffuse light, the depolarised fraction of that of the specular light, and transmission of
the room light.

The camera's lens vignettes (camera_model.Vignetting): every image, room light included, is
multiplied by its relative illumination, the same for every LED.

Light contributions add linearly, so the image of any LED drive pattern is the weighted sum of
one image per LED: the renderer keeps those per-LED images for sizes up to a few megapixels and
otherwise renders in row bands (full 18 MP frames stay well below 2 GB).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from smartflash.core.frames import cv_to_photometric
from smartflash.sim.camera_model import CameraModel
from smartflash.sim.scenes import Hit, Scene
from smartflash.sim.simrig import SimRig

LIGHT_MODELS = ("near", "distant")
BASIS_MAX_PIXELS = 4_000_000
DEFAULT_BAND_ROWS = 256
DISTANT_RANGE_MM = 1e5
MM2_TO_M2 = 1e-6


@dataclass
class GroundTruth:
    """Exact per-pixel truth of the object (a backdrop is left out): mask (H, W), points
    (H, W, 3) mm camera frame, normal (H, W, 3) photometric frame, depth (H, W) mm (z), albedo
    (H, W) or (H, W, 3); zero outside the mask."""

    mask: np.ndarray
    points: np.ndarray
    normal: np.ndarray
    depth: np.ndarray
    albedo: np.ndarray


def trace(scene: Scene, camera: CameraModel, rows: slice | None = None) -> Hit:
    """Cast one ray per pixel centre of `rows` and return the flat hit record."""
    rays = camera.pixel_rays(rows).reshape(-1, 3)
    return scene.intersect(rays)


def ground_truth(scene: Scene, camera: CameraModel) -> GroundTruth:
    """Ground truth of `scene` seen by `camera` (exact, from the geometry itself)."""
    h, w = camera.height, camera.width
    hit = trace(scene, camera)
    albedo_shape = (h, w, 3) if hit.albedo.ndim == 2 else (h, w)
    normal = cv_to_photometric(hit.normals).reshape(h, w, 3)
    m = hit.object_mask
    return GroundTruth(mask=m.reshape(h, w), points=(hit.points * m[:, None]).reshape(h, w, 3),
                       normal=(normal * m.reshape(h, w, 1)).astype(np.float32),
                       depth=(hit.points[:, 2] * m).reshape(h, w).astype(np.float32),
                       albedo=(hit.albedo * (m[:, None] if hit.albedo.ndim == 2 else m)
                               ).reshape(albedo_shape).astype(np.float32))


def light_vectors(points: np.ndarray, rig: SimRig, mask: np.ndarray | None = None,
                  light_model: str = "near", centre_mm: np.ndarray | None = None) -> np.ndarray:
    """Unit light vectors (N, ..., 3), photometric frame, from `points` toward each LED.

    For "distant" lights every point gets the direction from `centre_mm` to the LED.
    """
    pts = np.asarray(points, dtype=float)
    if light_model == "distant":
        if centre_mm is None:
            raise ValueError("distant lights need the scene centre")
        pts = np.broadcast_to(np.asarray(centre_mm, dtype=float), pts.shape)
    v = rig.positions_mm.reshape((-1,) + (1,) * (pts.ndim - 1) + (3,)) - pts[None]
    out = cv_to_photometric(v / np.linalg.norm(v, axis=-1, keepdims=True))
    if mask is not None:
        out = out * mask[None, ..., None]
    return out.astype(np.float32)


def scene_light_directions(scene: Scene, rig: SimRig) -> np.ndarray:
    """(N, 3) photometric-frame directions from the scene centre to each LED (lights.txt)."""
    return light_vectors(scene.centre_mm[None], rig)[:, 0].astype(float)


class ShadingPoints:
    """The lit-side facts of a set of hits that do not depend on the LED: masked points,
    normals, albedo, view directions and the scene's shadow tester for them."""

    def __init__(self, scene: Scene, hit: Hit) -> None:
        self.scene, self.hit = scene, hit
        m = hit.mask
        self.points, self.normals, self.albedo = hit.points[m], hit.normals[m], hit.albedo[m]
        self.tester = scene.shadow_tester(self.points)
        self.view = (-self.points / np.linalg.norm(self.points, axis=1, keepdims=True)
                     if scene.specular is not None else None)
        # A glossy object's backdrop stays matte.
        self.glossy = None if hit.foreground is None else hit.foreground[m]

    def shade(self, rig: SimRig, led: int, light_model: str = "near") -> np.ndarray:
        """Luminance (cd/m^2; (n,) or (n, 3)) of the masked hits under LED `led` at drive 1."""
        if light_model not in LIGHT_MODELS:
            raise ValueError(f"light model must be one of {LIGHT_MODELS}, got {light_model!r}")
        p, n = self.points, self.normals
        led_pos = rig.positions_mm[led]
        if light_model == "near":
            v = led_pos - p
            r2 = np.einsum("ij,ij->i", v, v)
            ldir = v / np.sqrt(r2)[:, None]
            e = rig.intensity_cd * rig.gains[led] * rig.emission(led, -ldir) / (r2 * MM2_TO_M2)
            targets = led_pos
        else:
            v = led_pos - self.scene.centre_mm
            r2 = float(v @ v)
            ldir = np.broadcast_to(v / np.sqrt(r2), p.shape)
            e = np.full(len(p), rig.intensity_cd * rig.gains[led]
                        * rig.emission(led, -ldir[:1])[0] / (r2 * MM2_TO_M2))
            targets = p + ldir * DISTANT_RANGE_MM
        cos = np.clip(np.einsum("ij,ij->i", n, ldir), 0.0, None)
        lit = np.flatnonzero(cos > 0)
        cos[lit[self.tester(targets, lit)]] = 0.0        # cast shadows
        irradiance = e * cos / np.pi        # the 1/pi of a Lambertian surface's luminance
        spec = None
        if self.view is not None and self.scene.specular is not None:
            lit_e = e * (cos > 0)
            channels = 3 if self.albedo.ndim == 2 else 1
            factor = self.scene.specular.factor(n, np.ascontiguousarray(ldir), self.view,
                                                channels)
            lit_e /= np.pi                  # factor is pi f_s (n.l): luminance f_s E (n.l)
            spec = factor * (lit_e if factor.ndim == 1 else lit_e[:, None])
            if self.glossy is not None:
                spec = spec * (self.glossy if spec.ndim == 1 else self.glossy[:, None])
        kit = rig.polariser
        if kit is not None:
            irradiance = irradiance * kit.diffuse
            spec = None if spec is None else spec * kit.specular
        if self.albedo.ndim == 2:
            value = self.albedo * irradiance[:, None]
            if spec is None:
                return value
            return value + (spec if spec.ndim == 2 else spec[:, None])
        value = self.albedo * irradiance
        return value if spec is None else value + spec


class Renderer:
    """Renders `scene` under `rig` through `camera` for any vector of LED drive weights, as
    luminance (cd/m^2), with `room_lux` of room light on every surface."""

    def __init__(self, scene: Scene, rig: SimRig, camera: CameraModel, room_lux: float = 0.0,
                 light_model: str = "near", band_rows: int = DEFAULT_BAND_ROWS,
                 basis_max_pixels: int = BASIS_MAX_PIXELS) -> None:
        if light_model not in LIGHT_MODELS:
            raise ValueError(f"light model must be one of {LIGHT_MODELS}, got {light_model!r}")
        if room_lux < 0:
            raise ValueError(f"room light must be >= 0 lux, got {room_lux}")
        self.scene, self.rig, self.camera = scene, rig, camera
        self.room_lux, self.light_model, self.band_rows = room_lux, light_model, band_rows
        self._use_basis = camera.width * camera.height <= basis_max_pixels
        self._shading: ShadingPoints | None = None
        self._basis: dict[int, np.ndarray] = {}
        self._vignette: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        hw = (self.camera.height, self.camera.width)
        return hw + (3,) if self.scene.channels == 3 else hw

    def _points(self) -> ShadingPoints:
        if self._shading is None:
            self._shading = ShadingPoints(self.scene, trace(self.scene, self.camera))
        return self._shading

    def led_image(self, led: int) -> np.ndarray:
        """Image of LED `led` alone at drive level 1, no ambient (cached)."""
        if led not in self._basis:
            pts = self._points()
            out = np.zeros(pts.hit.albedo.shape, dtype=np.float32)
            out[pts.hit.mask] = pts.shade(self.rig, led, self.light_model)
            self._basis[led] = out.reshape(self.shape)
        return self._basis[led]

    def _room(self, albedo: np.ndarray) -> np.ndarray:
        """Luminance of the room light alone: rho * room_lux / pi (float32), through the lens
        film only if there is a cross-polarised kit."""
        kit = self.rig.polariser
        lux = self.room_lux * (kit.transmission if kit is not None else 1.0)
        return (albedo * (lux / np.pi)).astype(np.float32)

    def _check(self, weights: Sequence[float]) -> np.ndarray:
        w = np.asarray(weights, dtype=float)
        if w.shape != (self.rig.count,) or np.any(w < 0) or not np.all(np.isfinite(w)):
            raise ValueError(f"need {self.rig.count} non-negative LED weights, got {weights!r}")
        return w

    def render(self, weights: Sequence[float]) -> np.ndarray:
        """Noise-free luminance image (cd/m^2, float32, H x W or H x W x 3) for the LED drive
        `weights`."""
        w = self._check(weights)
        if not self._use_basis:
            return self._render_bands(w)
        hit = self._points().hit
        out = self._room(hit.albedo).reshape(self.shape)
        for led in np.flatnonzero(w):
            out += np.float32(w[led]) * self.led_image(int(led))
        if self._vignette is None:
            self._vignette = self._vignetting(slice(0, self.camera.height))
        out *= self._vignette
        return out

    def _vignetting(self, rows: slice) -> np.ndarray:
        """The lens's relative illumination of `rows`, shaped to multiply an image band."""
        factor = self.camera.relative_illumination(rows)
        return factor[..., None] if self.scene.channels == 3 else factor

    def _render_bands(self, w: np.ndarray) -> np.ndarray:
        out = np.empty(self.shape, dtype=np.float32)
        for top in range(0, self.camera.height, self.band_rows):
            rows = slice(top, min(top + self.band_rows, self.camera.height))
            hit = trace(self.scene, self.camera, rows)
            band = self._room(hit.albedo)
            pts = ShadingPoints(self.scene, hit)
            for led in np.flatnonzero(w):
                band[hit.mask] += np.float32(w[led]) * pts.shade(self.rig, int(led),
                                                                 self.light_model)
            out[rows] = (band.reshape((rows.stop - rows.start,) + self.shape[1:])
                         * self._vignetting(rows))
        return out


def render_scene(scene: Scene, rig: SimRig, camera: CameraModel, led_weights: Sequence[float],
                 room_lux: float = 0.0, light_model: str = "near") -> np.ndarray:
    """One noise-free luminance render (see `Renderer` to render many weightings of one scene)."""
    return Renderer(scene, rig, camera, room_lux, light_model).render(led_weights)
