"""Meshes of a result for 3D tools: glTF 2.0 binary (GLB), OBJ+MTL+PNG and a printable STL.

The surface is the depth map as a grid (two triangles per solved square) in the photometric
frame (x right, y up, z toward the camera: glTF's +Y up, +Z forward too), moved so that its
x-y centre is at the origin and its farthest point at z = 0. Points are in mm where the
result is metric (a calibrated near-light solve: the camera's rays times the depth), else in
full-resolution pixel widths, or mm at a given `pixel_mm` footprint. The grid is reduced to a
target triangle count by quadric-error decimation (fast-simplification, Garland & Heckbert
1997), which keeps the shape where flat parts need few triangles; texture coordinates are the
vertices' own image positions, so they survive decimation exactly.

- GLB: metres (glTF 2.0 requires them), vertex normals, the sRGB albedo as the material's
  baseColorTexture (JPEG); written by trimesh. Blender, three.js, model-viewer, Windows 3D
  Viewer.
- OBJ + MTL + PNG: mm, the albedo texture in the MTL. Blender, MeshLab, CloudCompare.
- STL: mm, the surface closed into a solid (walls down from its rim and a flat base
  `base_mm` below its farthest point), watertight, for slicers (PrusaSlicer, Cura).
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from smartflash.pipeline.formats.output import Product
from smartflash.pipeline.formats.source import FormatsError, Maps

GRID_MAX_VERTICES = 4_000_000  # the grid is strided to this before decimation
TEXTURE_LONG_SIDE = 4096       # glTF viewers' safe texture size
BASE_MM = 2.0


@dataclass
class Surface:
    """Grid mesh: vertices (N, 3) float64, faces (M, 3) int64, uv (N, 2) image positions
    (pixels of the maps, row down), units, and the image size the uvs refer to."""

    vertices: np.ndarray
    faces: np.ndarray
    pixel: np.ndarray
    units: str
    metric: bool
    size: tuple[int, int]  # (w, h) of the maps
    offset: np.ndarray     # what was added to the points to centre them
    to_pixel: Callable[[np.ndarray], np.ndarray]  # centred points -> image positions

    def uv(self) -> np.ndarray:
        """OBJ-convention texture coordinates (origin bottom-left) of the vertices."""
        w, h = self.size
        return np.stack([(self.pixel[:, 0] + 0.5) / w, 1.0 - (self.pixel[:, 1] + 0.5) / h],
                        axis=1)


def _clean_mask(solved: np.ndarray) -> np.ndarray:
    """The largest 4-connected solved region without one-pixel bridges (a printable, manifold
    surface)."""
    mask = cv2.morphologyEx(solved.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
    if count <= 1:
        return np.zeros_like(solved)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == best


def _mapping(maps: Maps, camera: Any, pixel_mm: float | None
             ) -> tuple[Callable, Callable, str, bool]:
    """(to_points(rows, cols, z), to_pixel(points), units, metric): surface points in the
    photometric frame from pixels and depths of the maps, and back to image positions."""
    if maps.depth_mm:
        if camera is None:
            raise FormatsError("the mesh of a near-light (mm) result needs its rig file: "
                               "give --calibration RIG.json, or leave the meshes out with "
                               "--formats")
        cam = camera.scaled(maps.scale) if maps.scale != 1 else camera
        K, dist = np.asarray(cam.K, float), np.asarray(cam.dist, float)

        def to_points(rows: np.ndarray, cols: np.ndarray, z: np.ndarray) -> np.ndarray:
            pts = np.stack([cols, rows], axis=1).astype(np.float64).reshape(-1, 1, 2)
            xy = cv2.undistortPoints(pts, K, dist).reshape(-1, 2)
            return np.stack([xy[:, 0] * z, -xy[:, 1] * z, -z], axis=1)

        def to_pixel(points: np.ndarray) -> np.ndarray:
            cv = np.stack([points[:, 0], -points[:, 1], -points[:, 2]], axis=1)
            uv, _ = cv2.projectPoints(cv.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
            return uv.reshape(-1, 2)

        return to_points, to_pixel, "mm", True
    s = maps.scale * (pixel_mm or 1.0)

    def grid_points(rows: np.ndarray, cols: np.ndarray, z: np.ndarray) -> np.ndarray:
        return np.stack([cols * s, -rows * s, -z * (pixel_mm or 1.0)], axis=1)

    def grid_pixel(points: np.ndarray) -> np.ndarray:
        return np.stack([points[:, 0] / s, -points[:, 1] / s], axis=1)

    if pixel_mm:
        return grid_points, grid_pixel, f"mm (pixel footprint {pixel_mm} mm as given)", True
    return (grid_points, grid_pixel,
            "pixel widths (uncalibrated: 1 unit = 1 full-resolution pixel)", False)


def grid_surface(maps: Maps, camera: Any = None, pixel_mm: float | None = None,
                 max_vertices: int = GRID_MAX_VERTICES) -> Surface:
    """The depth map's grid over its largest solved region, strided to at most
    `max_vertices` vertices."""
    if maps.depth is None:
        raise FormatsError("no depth in this result: solve with --depth for a mesh")
    mask = _clean_mask(maps.solved)
    count = int(mask.sum())
    if count < 4:
        raise FormatsError("too few solved pixels for a mesh")
    step = max(1, int(np.ceil(np.sqrt(count / max_vertices))))
    m = mask[::step, ::step]
    index = -np.ones(m.shape, np.int64)
    rr, cc = np.nonzero(m)
    index[rr, cc] = np.arange(rr.size)
    a, b = index[:-1, :-1], index[:-1, 1:]
    c, d = index[1:, :-1], index[1:, 1:]
    quad = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    # counter-clockwise seen from +z (the camera): rows go down, so (a, c, b) turns left
    faces = np.concatenate([np.stack([a[quad], c[quad], b[quad]], axis=1),
                            np.stack([b[quad], c[quad], d[quad]], axis=1)])
    rows, cols = rr * step, cc * step
    to_points, to_pixel, units, metric = _mapping(maps, camera, pixel_mm)
    points = to_points(rows, cols, maps.depth[rows, cols].astype(np.float64))
    used = np.zeros(rr.size, bool)
    used[faces.ravel()] = True
    remap = -np.ones(rr.size, np.int64)
    remap[used] = np.arange(int(used.sum()))
    points, faces = points[used], remap[faces]
    pixel = np.stack([cols[used], rows[used]], axis=1).astype(np.float64)
    lo, hi = points.min(axis=0), points.max(axis=0)
    offset = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    h, w = maps.shape
    return Surface(points + offset, faces, pixel, units, metric, (w, h), offset,
                   lambda p: to_pixel(p - offset))


def decimate(surface: Surface, triangles: int) -> Surface:
    """`surface` reduced to about `triangles` triangles (fast-simplification's quadric
    decimation, its rim kept); each kept vertex's image position is found again by
    projecting it (the inverse of grid_surface's mapping)."""
    if triangles <= 0 or len(surface.faces) <= triangles:
        return surface
    import fast_simplification

    # the rim stays where it is (preserve_border): without it a grid corner's lone triangle
    # was collapsed away, 0.14-0.18 % of the diagonal off (bench_formats.py); with it 0.001 %
    points, faces = fast_simplification.simplify(surface.vertices.astype(np.float32),
                                                 surface.faces.astype(np.int32),
                                                 target_count=triangles, preserve_border=True)
    points = points.astype(np.float64)
    return Surface(points, faces.astype(np.int64), surface.to_pixel(points), surface.units,
                   surface.metric, surface.size, surface.offset, surface.to_pixel)


def texture_image(maps: Maps, long_side: int = TEXTURE_LONG_SIDE):
    """The albedo as an 8-bit sRGB PIL image (white = the 99.5th percentile, as albedo.png),
    at most `long_side` on its long side; mid grey where there is no albedo."""
    from PIL import Image

    h, w = maps.shape
    if maps.albedo is None:
        rgb = np.full((h, w, 3), 0.5, np.float32)
    else:
        rgb = maps.albedo
        sample = rgb[::4, ::4][maps.solved[::4, ::4]]
        white = float(np.percentile(sample.max(axis=1), 99.5)) if sample.size else 1.0
        rgb = np.clip(rgb / (white if white > 0 else 1.0), 0, 1)
    factor = max(1, -(-max(h, w) // long_side))
    if factor > 1:
        rgb = cv2.resize(rgb, (max(1, w // factor), max(1, h // factor)),
                         interpolation=cv2.INTER_AREA)
    srgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)
    return Image.fromarray(np.round(srgb * 255).astype(np.uint8))


def _trimesh(surface: Surface, image, scale: float):
    import trimesh
    from trimesh.visual.material import PBRMaterial
    from trimesh.visual.texture import TextureVisuals

    material = PBRMaterial(name="mesh_texture", baseColorTexture=image, metallicFactor=0.0,
                           roughnessFactor=1.0)
    mesh = trimesh.Trimesh(vertices=surface.vertices * scale, faces=surface.faces,
                           process=False)
    mesh.visual = TextureVisuals(uv=surface.uv(), material=material)
    return mesh


def glb_bytes(surface: Surface, image) -> bytes:
    """GLB in metres (trimesh's glTF exporter), vertex normals, baseColorTexture JPEG."""
    scale = 0.001  # mm -> m (pixel widths are written as 1 unit = 1 mm)
    buffer = io.BytesIO()
    image = image.convert("RGB")
    jpeg = io.BytesIO()
    image.save(jpeg, format="JPEG", quality=90)
    jpeg.seek(0)
    from PIL import Image

    mesh = _trimesh(surface, Image.open(jpeg), scale)
    mesh.vertex_normals  # noqa: B018  (computed now, so the exporter writes them)
    buffer.write(mesh.export(file_type="glb", include_normals=True))
    return buffer.getvalue()


def obj_products(surface: Surface, image, stem: str = "mesh") -> list[Product]:
    """OBJ + MTL + PNG texture in mm (trimesh's OBJ exporter)."""
    from trimesh.exchange.obj import export_obj

    mesh = _trimesh(surface, image, 1.0)
    text, extra = export_obj(mesh, include_normals=True, include_texture=True,
                             return_texture=True, mtl_name=f"{stem}.mtl")
    about = {"units": surface.units, "for": "Blender, MeshLab, CloudCompare"}
    products = [Product(f"{stem}.obj", about, data=text.encode("utf-8"))]
    for name, data in extra.items():
        products.append(Product(name, {"part of": f"{stem}.obj"}, data=data))
    return products


def solid(surface: Surface, base: float = BASE_MM) -> tuple[np.ndarray, np.ndarray]:
    """The surface closed into a solid: its faces, the same faces flat on a base plane
    `base` below the lowest point (reversed: facing down), and a wall of two triangles on
    each rim edge; every edge then belongs to exactly two faces (watertight)."""
    v, f = surface.vertices, surface.faces
    n = len(v)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    rim = edges[counts[inverse.ravel()] == 1]
    bottom = v.copy()
    bottom[:, 2] = v[:, 2].min() - base
    a, b = rim[:, 0], rim[:, 1]
    walls = np.concatenate([np.stack([b, a, a + n], axis=1), np.stack([b, a + n, b + n],
                                                                       axis=1)])
    faces = np.concatenate([f, f[:, ::-1] + n, walls])
    return np.concatenate([v, bottom]), faces


def stl_bytes(surface: Surface, base: float = BASE_MM) -> bytes:
    import trimesh

    vertices, faces = solid(surface, base)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    return mesh.export(file_type="stl")


def mesh_products(maps: Maps, camera: Any = None, pixel_mm: float | None = None,
                  triangles: int = 300_000, kinds: tuple[str, ...] = ("glb", "obj", "stl"),
                  texture_side: int = TEXTURE_LONG_SIDE) -> list[Product]:
    """The meshes asked for in `kinds`, decimated to `triangles` (0: the full grid)."""
    full = grid_surface(maps, camera, pixel_mm)
    surface = decimate(full, triangles)
    image = texture_image(maps, texture_side)
    about = {"units": surface.units, "triangles": int(len(surface.faces)),
             "grid_triangles": int(len(full.faces)),
             "offset": [round(float(x), 6) for x in surface.offset],
             "frame": "x right, y up, z toward the camera; farthest point at z = 0"}
    products: list[Product] = []
    if "glb" in kinds:
        products.append(Product("mesh.glb", {
            **about, "units": "metres (" + ("mm / 1000" if surface.metric else
                                            "1 pixel width = 1 mm") + ")",
            "for": "Blender, three.js, model-viewer, Windows 3D Viewer"},
            data=glb_bytes(surface, image)))
    if "obj" in kinds:
        products += obj_products(surface, image)
    if "stl" in kinds:
        products.append(Product("mesh.stl", {**about, "solid": "walls and a base "
                                             f"{BASE_MM} units below the farthest point",
                                             "for": "slicers (PrusaSlicer, Cura)"},
                                data=stl_bytes(surface)))
    return products
