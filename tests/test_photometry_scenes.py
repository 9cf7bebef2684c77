"""Forward renders for the photometry tests, written independently of the solvers.

An orthographic camera looks at a sphere (or a plane) under distant lights; intensities follow
Lambert's cosine law, optionally plus a Blinn-Phong highlight and a cast shadow from an occluder
sphere, in linear units; files are written as 16-bit linear PNG or 8-bit sRGB JPEG/PNG.
The tests at the bottom check the renderer itself against hand-computed values.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def ring_lights(count: int = 8, elevation_deg: float = 45.0, phase: float = 0.0) -> np.ndarray:
    """Unit directions toward `count` lights on a ring (photometric frame, z to the camera)."""
    az = phase + np.arange(count) * 2 * np.pi / count
    el = np.radians(elevation_deg)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                     np.full(count, np.sin(el))], axis=1)


def sphere(size: int, radius_frac: float = 0.42) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normals (H, W, 3), inside mask and surface points (x, y, z) of a sphere, pixel units,
    x right, y up, z toward the camera, centred in the image."""
    v, u = np.mgrid[0:size, 0:size].astype(float)
    radius = radius_frac * size
    x = u - (size - 1) / 2
    y = (size - 1) / 2 - v
    r2 = (x * x + y * y) / radius**2
    inside = r2 < 1.0
    z = np.sqrt(np.clip(1.0 - r2, 0, None)) * radius
    normal = np.dstack([x / radius, y / radius, z / radius]) * inside[..., None]
    return normal, inside, np.dstack([x, y, z])


def shadow_mask(points: np.ndarray, light: np.ndarray, centre: np.ndarray,
                radius: float) -> np.ndarray:
    """True where the ray from a point toward a distant light hits the occluder sphere."""
    rel = centre - points
    t = rel @ light
    closest = np.linalg.norm(rel - t[..., None] * light, axis=-1)
    return (t > 0) & (closest < radius)


def render(normal: np.ndarray, inside: np.ndarray, lights: np.ndarray, albedo: float = 0.7,
           noise: float = 0.0, specular: float = 0.0, shininess: float = 60.0,
           occluder: tuple[np.ndarray, float] | None = None, points: np.ndarray | None = None,
           bounce: float = 0.0, seed: int = 0) -> list[np.ndarray]:
    """Linear intensities per light: albedo x max(0, n.l), a Blinn-Phong lobe (viewer +z),
    occluder shadows (only `bounce` x albedo light left) and Gaussian noise."""
    rng = np.random.default_rng(seed)
    view = np.array([0.0, 0.0, 1.0])
    images = []
    for light in lights:
        shade = np.clip(normal @ light, 0, None)
        img = albedo * shade
        if specular:
            half = (light + view) / np.linalg.norm(light + view)
            img = img + specular * np.clip(normal @ half, 0, None) ** shininess * (shade > 0)
        if occluder is not None and points is not None:
            hidden = shadow_mask(points, light, *occluder)
            img = np.where(hidden, bounce * albedo, img)
        img = img * inside + rng.normal(0, noise, img.shape) if noise else img * inside
        images.append(np.clip(img, 0, 1))
    return images


def to_srgb8(linear: np.ndarray) -> np.ndarray:
    v = np.clip(linear, 0, 1)
    s = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def write_folder(folder: Path, images: list[np.ndarray], lights: np.ndarray | None,
                 kind: str = "png16", names: list[str] | None = None) -> Path:
    """Write images as `k.<ext>` (kind png16: linear 16-bit; jpg: sRGB JPEG q97) + lights.txt."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, img in enumerate(images):
        name = names[k] if names else f"{k}.{'JPG' if kind == 'jpg' else 'png'}"
        if kind == "png16":
            cv2.imwrite(str(folder / name), np.round(np.clip(img, 0, 1) * 65535).astype(np.uint16))
        elif kind == "jpg":
            cv2.imwrite(str(folder / name), to_srgb8(img), [cv2.IMWRITE_JPEG_QUALITY, 97])
        else:
            cv2.imwrite(str(folder / name), to_srgb8(img))
    if lights is not None:
        np.savetxt(folder / "lights.txt", lights, fmt="%.8f")
    return folder


def angular_error_deg(estimate: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    cos = np.clip(np.sum(estimate * truth, axis=-1), -1, 1)
    return np.degrees(np.arccos(cos))[mask]


def test_lambert_render_matches_hand_values():
    normal, inside, _ = sphere(65)
    lights = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    top, right, up = render(normal, inside, lights, albedo=0.5)
    assert top[32, 32] == 0.5  # centre faces the camera
    assert right[32, 32] == 0.0
    # A pixel right of centre at x = r/2: n = (0.5, 0, sqrt(0.75)).
    r = 0.42 * 65
    col = 32 + int(round(r / 2))
    nx = (col - 32) / r
    assert abs(right[32, col] - 0.5 * nx) < 1e-12
    assert up[10, 32] > up[54, 32] == 0.0  # y is up: the top of the sphere is lit


def test_occluder_casts_a_shadow_on_the_lit_side():
    normal, inside, points = sphere(65)
    light = np.array([[0.6, 0.0, 0.8]])
    occ = (np.array([40.0, 0.0, 60.0]), 12.0)
    plain = render(normal, inside, light)[0]
    shadowed = render(normal, inside, light, occluder=occ, points=points)[0]
    hidden = shadowed < plain - 1e-9
    assert 20 < hidden.sum() < inside.sum() / 2
    assert np.all(shadowed[hidden] == 0.0)
