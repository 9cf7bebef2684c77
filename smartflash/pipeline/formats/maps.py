"""Maps in the files image and 3D tools read: OpenEXR, 16-bit PNG with alpha, float TIFF.

- normal.exr: float32 RGB = the unit normal (photometric frame: x right, y up, z toward the
  camera; green up, the OpenGL convention), 0 where unsolved: the values of normal.npy
  (OpenEXR's own writer, ZIP compressed). Blender, Nuke, Krita, OpenCV.
- normal_alpha.png: 16-bit RGBA, RGB = (n + 1) / 2 as normal.png, alpha 65535 where solved
  and 0 elsewhere (normal.png stays RGB, the DESIGN.md contract); `green_down` flips y for
  DirectX engines (Unreal, 3ds Max). Substance, Blender, game engines, any image editor.
- albedo_linear.png: 16-bit RGB linear (no sRGB curve), value = code / 65535 x `scale`
  (recorded); albedo.exr: float32 linear RGB in the solve's albedo units.
- depth.exr (float32, channel Y) and depth.tif (float32, tifffile): camera z in the units
  stated (mm where a calibrated near-light solve made it, else full-resolution pixel widths),
  NaN outside the solved pixels. ImageJ/Fiji, Python, QGIS, Blender.
- depth.png: 8-bit grey+alpha for looking at: the nearest point white, the farthest dark grey
  (48), the background transparent (alpha 0), so it is distinct from the far end.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from smartflash.pipeline.formats.output import Product
from smartflash.pipeline.formats.source import Maps

FAR_GREY = 48  # depth.png: code of the farthest solved point (the background is transparent)


def _exr(channels: dict[str, np.ndarray]):
    """A writer of an OpenEXR file (scanline, ZIP) with float32 `channels`."""
    import OpenEXR  # 0.2 s to import: only where an EXR is written

    def write(path: Path) -> None:
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        data = {k: np.ascontiguousarray(v, np.float32) for k, v in channels.items()}
        with OpenEXR.File(header, data) as exr:
            exr.write(str(path))

    return write


def _png(image: np.ndarray, light: bool = False) -> bytes:
    """PNG bytes of an RGB(A) or grey image (OpenCV writes BGR: flipped here). `light` (the
    stick): Huffman coding only, which on 16-bit maps is 0.6 x the CPU of deflate level 1
    and 10 % smaller (their low bits are noise to LZ77)."""
    if image.ndim == 3:
        image = image[..., [2, 1, 0, 3]] if image.shape[2] == 4 else image[..., ::-1]
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY,
              cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY] if light \
        else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, data = cv2.imencode(".png", np.ascontiguousarray(image), params)
    if not ok:
        raise RuntimeError("OpenCV could not encode a PNG")
    return data.tobytes()


def normal_products(maps: Maps, green_down: bool = False, light: bool = False
                    ) -> list[Product]:
    """normal.exr and normal_alpha.png; `light` (the stick): the PNG only, quickly deflated."""
    normal = maps.normal
    coded = np.clip(np.round((normal + 1.0) * 32767.5), 0, 65535).astype(np.uint16)
    if green_down:
        coded[..., 1] = 65535 - coded[..., 1]
    alpha = np.where(maps.solved, 65535, 0).astype(np.uint16)
    coded[~maps.solved] = 0
    rgba = np.dstack([coded, alpha])
    convention = "green down (DirectX)" if green_down else "green up (OpenGL)"
    png = Product("normal_alpha.png", {
        "what": "16-bit RGBA, RGB = (n + 1) / 2, alpha = solved", "convention": convention,
        "for": "Substance, Blender, game engines, image editors"},
        data=_png(rgba, light))
    if light:
        return [png]
    return [
        Product("normal.exr", {"what": "unit normals, float32 RGB = (x, y, z)",
                               "frame": "x right, y up, z toward the camera",
                               "unsolved": "0, 0, 0", "for": "Blender, Nuke, Krita, OpenCV"},
                write=_exr({"RGB": normal})), png]


def albedo_products(maps: Maps, light: bool = False) -> list[Product]:
    """albedo_linear.png and albedo.exr; `light` (the stick): the PNG only."""
    if maps.albedo is None:
        return []
    rgb = np.where(maps.solved[..., None], np.maximum(maps.albedo, 0), 0).astype(np.float32)
    top = float(rgb.max()) if rgb.size else 0.0
    scale = top if top > 0 else 1.0
    coded = np.round(rgb / scale * 65535).astype(np.uint16)
    units = maps.albedo_note
    png = Product("albedo_linear.png", {"what": "16-bit linear RGB albedo (no sRGB curve)",
                                        "value": "code / 65535 x scale", "scale": scale,
                                        "units": units, "for": "image editors, Python"},
                  data=_png(coded, light))
    if light:
        return [png]
    return [png, Product("albedo.exr", {"what": "float32 linear RGB albedo", "units": units,
                                        "for": "Blender, Nuke, Python"},
                         write=_exr({"RGB": rgb}))]


def depth_float(maps: Maps) -> np.ndarray:
    """The depth as the float files hold it: camera z, NaN outside the solved pixels."""
    assert maps.depth is not None
    return np.where(maps.solved, maps.depth, np.nan).astype(np.float32)


def depth_view(maps: Maps) -> np.ndarray:
    """depth.png's grey+alpha (H, W, 2) uint8: near white, far FAR_GREY, background alpha 0."""
    assert maps.depth is not None
    values = maps.depth[maps.solved]
    out = np.zeros((*maps.shape, 2), np.uint8)
    if values.size == 0:
        return out
    near, far = np.percentile(values, [0.1, 99.9])
    span = max(float(far - near), 1e-9)
    t = np.clip((maps.depth - near) / span, 0.0, 1.0)
    grey = np.round(255 - t * (255 - FAR_GREY)).astype(np.uint8)
    out[..., 0] = np.where(maps.solved, grey, 0)
    out[..., 1] = np.where(maps.solved, 255, 0)
    return out


def _tiff(depth: np.ndarray, description: str) -> bytes:
    import tifffile

    buffer = io.BytesIO()
    tifffile.imwrite(buffer, depth, photometric="minisblack", compression="zlib",
                     description=description, metadata=None)
    return buffer.getvalue()


def depth_products(maps: Maps, light: bool = False) -> list[Product]:
    """depth.exr, depth.tif and depth.png; `light` (the stick): no TIFF."""
    if maps.depth is None:
        return []
    z = depth_float(maps)
    about: dict[str, Any] = {"what": "camera z, float32, NaN outside the solved pixels",
                             "units": maps.depth_units, "pixel_footprint": maps.scale}
    view = depth_view(maps)
    made = [
        Product("depth.exr", {**about, "channel": "Y", "for": "Blender, Nuke, Python"},
                write=_exr({"Y": z})),
        Product("depth.tif", {**about, "for": "ImageJ/Fiji, QGIS, Python (tifffile)"},
                data=b"" if light else _tiff(z, f"depth, camera z in {maps.depth_units}")),
        Product("depth.png", {"what": "depth for looking at: near white, far dark grey, "
                                      "background transparent",
                              "for": "any image viewer"}, data=_grey_alpha_png(view))]
    return [p for p in made if not (light and p.name == "depth.tif")]


def _grey_alpha_png(view: np.ndarray) -> bytes:
    """An 8-bit grey+alpha PNG (Pillow: OpenCV writes no two-channel PNG)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(view)).save(buffer, format="PNG",
                                                                 compress_level=6)
    return buffer.getvalue()
