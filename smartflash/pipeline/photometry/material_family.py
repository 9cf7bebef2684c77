"""`--method materials` as a solve family (api.py's FAMILIES): distant lights, the shared
lobes fitted on a subsample, every pixel solved under them (material_solve.py).

Besides the usual maps it writes materials.png (8-bit, one index per pixel: 0 outside the
mask or unsolved, 1 Lambertian, no lobe, 2 + i the i-th material of result.json's
"materials" list) and records per material its lobe (mixture weights, half width), its
mean colour and its share of the solved pixels.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from smartflash.core.atomic import atomic_write_with
from smartflash.core.errors import CancelFlag
from smartflash.pipeline.photometry import export
from smartflash.pipeline.photometry.integrate import integrate, normals_to_gradients
from smartflash.pipeline.photometry.material_solve import sample_materials, solve_materials
from smartflash.pipeline.photometry.png import write_png_bands
from smartflash.pipeline.photometry.solve import empty_solution, grid_albedo

METHOD = "materials"


def materials_white(inputs, stack, lights, request) -> Any:
    """albedo.png's white level from the robust grid fit, and the robust options measured
    from the images (noise, model tolerance, lobe exponent), run while the mask is made."""
    from smartflash.pipeline.photometry import api
    robust = api.robust_for(inputs, request, stack, lights.unit)
    return grid_albedo(stack, lights.unit, "robust", robust), robust


def materials_solve(prep, request, progress, cancel: CancelFlag | None):
    """The family's solve step: materials on a subsample, then every pixel (api.Solved)."""
    from smartflash.pipeline.photometry import api
    stack = api._take_stack(prep)
    lights = prep.lights
    grid, robust = prep.extra
    white = export.albedo_scale(grid[prep.mask[::4, ::4]])
    mats, _ = sample_materials(stack, lights.unit, prep.mask, robust)
    mapped: dict[str, export.MappedNpy] = {}

    def in_file(name: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
        # the float maps are filled in their files' pages, as the distant solve's are
        mapped[name] = export.MappedNpy(prep.out / f"{name}.npy", shape, dtype)
        return mapped[name].array

    solution = empty_solution(stack.shape, stack.count,
                              in_file if request.full_maps else None)
    try:
        solution, index = solve_materials(stack, lights.unit, prep.mask, robust, mats,
                                          progress=progress, cancel=cancel, release=True,
                                          out=solution)
    except BaseException:
        for item in mapped.values():  # their files go; the staging folder goes with them
            os.close(item.fd)
            item.staged.discard()
        raise
    colour = stack.colour
    del stack
    jobs = api._map_jobs(prep.out, solution, colour, prep.mask, prep.inputs.images,
                         lights.unit, request.full_maps, None, white, mapped or None)
    written = {name: job() for name, job in jobs.items()}
    files = {name: item if isinstance(item, Path) else item.commit(sync_folder=False)
             for name, item in written.items()}
    files["materials_png"] = write_material_map(prep.out / "materials.png", index)
    scale = request.scale

    def make(normal: np.ndarray, solved: np.ndarray) -> np.ndarray:
        p, q = normals_to_gradients(normal, solved)
        z = integrate(p, q, solved, overwrite=True)
        z *= np.float32(scale)
        return z

    def mesh(path, normal, z, solved):
        return api._write_mesh(path, normal, -z, solved, scale)

    depth = api.DepthMaker(make, mesh, "pixel (full-resolution pixel widths), z forward, "
                           "mean zero")
    meta = {**api.noise_record(robust), "materials": material_record(mats, index)}
    return api.Solved(solution, lights, colour, files, depth, meta, white=white)


def near_outputs(prep, request, solved, mats, index: np.ndarray | None) -> None:
    """For `--near-method materials` (near.solve_near's NearResult carries the materials and
    the index map): write the maps, materials.png and result.json's "materials" into
    `solved` (api.Solved); nothing for the other near methods."""
    if index is None:
        return
    from smartflash.pipeline.photometry import api
    solved.files = api._write_maps(prep.out, solved.solution, solved.colour, prep.mask,
                                   prep.inputs.images, solved.lights.unit, request.full_maps)
    solved.files["materials_png"] = write_material_map(prep.out / "materials.png", index)
    solved.meta["materials"] = material_record(mats, index)


def material_record(mats, index: np.ndarray) -> dict[str, Any]:
    """result.json's "materials": the map file, its coding and each material's entry, with
    its share of the full-size solve's solved pixels."""
    solved = max(int((index >= 0).sum()), 1)
    entries = []
    for i, mat in enumerate(mats):
        entry = mat.record()
        entry["share"] = round(float((index == i + 1).sum()) / solved, 4)
        entries.append(entry)
    return {"map": "materials.png", "coding": "0 unsolved or outside, 1 Lambertian (no lobe), "
            "2 + i materials[i]", "lambertian_share": round(float((index == 0).sum())
                                                           / solved, 4),
            "list": entries}


def write_material_map(path, index: np.ndarray):
    """materials.png: index + 1 per pixel (0 where -1), 8-bit grey, written atomically."""
    coded = (index.astype(np.int16) + 1).clip(0, 255).astype(np.uint8)
    return atomic_write_with(path, lambda handle: write_png_bands(
        handle, coded.shape, coded.dtype, lambda r0, r1: coded[r0:r1], 6))
