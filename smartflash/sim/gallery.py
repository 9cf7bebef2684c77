"""Example renders of every scene, for a person to look at: one strip per scene (four LEDs,
the ground-truth normal map as (n + 1) / 2, the mask) and a labelled contact sheet."""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from smartflash.core.atomic import atomic_write_bytes
from smartflash.sim.backdrop import WithBackdrop
from smartflash.sim.brdf import Polariser
from smartflash.sim.camera import DEFAULT_ROOM_LUX
from smartflash.sim.camera_model import CameraModel, Exposure, Sensor, decode_image, srgb_encode
from smartflash.sim.library import SCENES, make_scene
from smartflash.sim.render import Renderer, ground_truth
from smartflash.sim.simrig import DEFAULT_INTENSITY_CD, SimRig

log = logging.getLogger(__name__)

GALLERY_LEDS = (0, 2, 4, 6)
LABEL_PX = 22


def _rgb8(linear: np.ndarray) -> np.ndarray:
    if linear.ndim == 2:
        linear = np.repeat(linear[..., None], 3, axis=2)
    return np.round(srgb_encode(linear) * 255).astype(np.uint8)


def scene_strip(name: str, camera: CameraModel, rig: SimRig,
                room_lux: float = DEFAULT_ROOM_LUX,
                backdrop: float | None = None, **scene_kwargs: float) -> np.ndarray:
    """RGB uint8 strip: the scene under LEDs 0, 2, 4, 6 (noise-free, at the shipped config's
    exposure), then its normal map and mask."""
    scene = make_scene(name, **scene_kwargs)
    if backdrop is not None:
        scene = WithBackdrop(scene, albedo=backdrop)
    renderer = Renderer(scene, rig, camera, room_lux=room_lux)
    sensor, exposure = Sensor(), Exposure.shipped()
    tiles = [_rgb8(sensor.expose(renderer.render(np.eye(rig.count)[i % rig.count]), exposure))
             for i in GALLERY_LEDS]
    gt = ground_truth(scene, camera)
    normal = np.where(gt.mask[..., None], (gt.normal + 1) / 2, 0)
    tiles.append(np.round(normal * 255).astype(np.uint8))
    tiles.append(np.repeat(gt.mask[..., None].astype(np.uint8) * 255, 3, axis=2))
    return np.concatenate(tiles, axis=1)


def _mirror_strip(camera: CameraModel) -> np.ndarray | None:
    """Ambient and LED frames of one mirror pose from the calibration scenes, if present."""
    try:
        from smartflash.sim.calibration_scenes import render_mirror_session
    except ImportError as err:
        log.warning("gallery: no mirror scene (%s)", err)
        return None
    with tempfile.TemporaryDirectory() as tmp:
        render_mirror_session(tmp, poses=1, size=camera.size, image_format="jpeg", seed=0)
        pose = Path(tmp) / "pose-0"
        names = ["ambient", *(str(i) for i in GALLERY_LEDS)]
        tiles = [_rgb8(decode_image((pose / f"{n}.jpg").read_bytes())) for n in names]
    blank = np.zeros_like(tiles[0])
    return np.concatenate(tiles + [blank], axis=1)


def _label(strip: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((LABEL_PX, strip.shape[1], 3), 32, np.uint8)
    cv2.putText(bar, text, (6, LABEL_PX - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (235, 235, 235), 1,
                cv2.LINE_AA)
    return np.concatenate([bar, strip], axis=0)


def _png(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError("OpenCV failed to encode a PNG")
    return buf.tobytes()


def glossy_strips() -> list[tuple[str, str, dict, SimRig, str]]:
    """(file stem, scene, GGX settings, rig, label) of the glossy gallery entries: the lens
    ring (10 deg off axis), the wider test rings (16 and 30 deg) and the cross-polarised kit
    (2 % depolarised, exposure raised by the films' 1 / 0.42^2)."""
    kit = Polariser(0.02)
    crossed = SimRig.ring(polariser=kit, intensity_cd=DEFAULT_INTENSITY_CD / kit.diffuse)
    gloss = {"ks": 0.4, "roughness": 0.2}
    return [
        ("glossy-sphere-16deg", "sphere", gloss, SimRig.off_axis(16),
         "glossy sphere (GGX r 0.2, k_s 0.4), ring 16 deg off axis (r 86 mm)"),
        ("glossy-sphere-30deg", "sphere", gloss, SimRig.off_axis(30),
         "glossy sphere, ring 30 deg off axis (r 173 mm)"),
        ("glossy-sphere-crossed", "sphere", gloss, crossed,
         "glossy sphere, lens ring, cross-polarised (2 % depolarised)"),
        ("glossy-relief", "relief", {"ks": 0.5, "roughness": 0.3}, SimRig.off_axis(16),
         "glossy relief plate (r 0.3, k_s 0.5), ring 16 deg"),
        ("glossy-can", "can", {"ks": 0.4, "roughness": 0.15}, SimRig.ring(),
         "varnished can (r 0.15, k_s 0.4), lens ring"),
        ("glossy-blocks", "blocks", {"ks": 0.4, "roughness": 0.25}, SimRig.off_axis(30),
         "glossy blocks with cast shadows (r 0.25, k_s 0.4), ring 30 deg")]


def write_gallery(out_dir: str | os.PathLike[str], size: tuple[int, int] = (324, 216),
                  include_mirror: bool = True) -> Path:
    """Write OUT/<scene>.png for every scene (and the sphere on a backdrop, and the mirror
    when the calibration scenes are there) and OUT/gallery.png (all strips); returns the
    contact sheet's path."""
    out = Path(out_dir)
    camera = CameraModel.canon_1200d().scaled(*size)
    rig = SimRig.ring()
    strips = []
    for name, (_, text) in SCENES.items():
        strip = scene_strip(name, camera, rig)
        atomic_write_bytes(out / f"{name}.png", _png(strip))
        strips.append(_label(strip, f"{name}: {text}  |  LEDs 0 2 4 6, normal, mask"))
    for stem, name, gloss, glossy_rig, text in glossy_strips():
        strip = scene_strip(name, camera, glossy_rig, **gloss)
        atomic_write_bytes(out / f"{stem}.png", _png(strip))
        strips.append(_label(strip, f"{stem}: {text}"))
    strip = scene_strip("sphere", camera, rig, backdrop=0.5)
    atomic_write_bytes(out / "sphere-backdrop.png", _png(strip))
    strips.append(_label(strip, "sphere --backdrop 0.5: cast shadows on a wall behind it"))
    mirror = _mirror_strip(camera) if include_mirror else None
    if mirror is not None:
        atomic_write_bytes(out / "mirror.png", _png(mirror))
        strips.append(_label(mirror, "mirror: ChArUco board on a mirror | ambient, LEDs 0 2 4 6"))
    return atomic_write_bytes(out / "gallery.png", _png(np.concatenate(strips, axis=0)))
