"""Benchmark of the formats of issue 31: what the stick's formats cost at solve time, and how
small and how close the decimated mesh is.

Renders bench_solve's relief (8 JPEGs of a bumpy textured plate, its own forward model), then,
each in a fresh process (CPU time and peak RSS from the OS), side by side:
  ls --compact                  `smartflash solve DIR --compact` (today's device solve)
  ls --compact + stick formats  the same solve with the viewer's reduced maps, then
                                formats.convert.stick_formats into results/formats/
and prints the CPU ratio (target <= 1.3) and the stick formats' bytes (target <= 60 MB at
18 MP). Then, in this process, from an `ls --depth` result: the mesh as `smartflash convert`
makes it (grid strided to 4 M vertices, quadric decimation to --triangles) against the full
grid at every pixel: GLB bytes with its texture (target <= 20 MB at 18 MP) and the symmetric
Hausdorff distance (pymeshlab's sampling filter, both ways) relative to the bounding box's
diagonal (target <= 0.1 %).

The default size is 2592x1728 (4.5 MP: two minutes on two shared cores); pass --width 5184
--height 3456 for the camera's 18 MP (the Hausdorff step then needs several GB).
    python bench/bench_formats.py [--width W --height H] [--triangles N] [--keep DIR]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_solve import measure_cases, render  # noqa: E402

STICK = """
import sys
from pathlib import Path
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.formats.convert import stick_formats
folder, out = Path(sys.argv[1]), Path(sys.argv[2])
result = solve_folder(folder, out, full_maps=False, viewer_side=2048)
stick_formats(result.out_dir, folder, result.meta, result.viewer, None)
"""


IMPORTS = """
import OpenEXR, fast_simplification, trimesh
from trimesh.exchange import gltf
from trimesh.visual.material import PBRMaterial
"""


def hausdorff(full, small) -> tuple[float, float]:
    """Symmetric Hausdorff distance between two Surfaces (pymeshlab, every vertex of each
    sampled against the other's surface) and the full one's bounding-box diagonal."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(full.vertices, full.faces))
    ms.add_mesh(pymeshlab.Mesh(small.vertices, small.faces))
    a = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True,
                                  samplenum=len(full.vertices))
    b = ms.get_hausdorff_distance(sampledmesh=1, targetmesh=0, samplevert=True,
                                  sampleface=True, samplenum=4 * len(small.vertices))
    return max(a["max"], b["max"]), float(np.linalg.norm(np.ptp(full.vertices, axis=0)))


def main() -> int:
    import argparse
    import tempfile

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=2592)
    parser.add_argument("--height", type=int, default=1728)
    parser.add_argument("--triangles", type=int, default=300_000)
    parser.add_argument("--keep", type=Path)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--no-mesh", action="store_true",
                        help="only the CPU and bytes of the stick's formats (18 MP: the "
                             "Hausdorff step needs several GB)")
    args = parser.parse_args()
    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench-formats-"))
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / "7.JPG").exists():
        t = time.perf_counter()
        render(folder, args.width, args.height)
        print(f"rendered 8 x {args.width}x{args.height} JPEGs in "
              f"{time.perf_counter() - t:.1f} s into {folder}")
    solve = [sys.executable, "-m", "smartflash", "solve", str(folder)]
    rows = measure_cases([
        ("ls --compact", [*solve, "--compact", "--out", str(folder / "out-compact")]),
        ("ls --compact + stick formats", [sys.executable, "-c", STICK, str(folder),
                                          str(folder / "out-stick")]),
        ("imports of the formats' libraries", [sys.executable, "-c", IMPORTS]),
    ], args.repeats)
    base = rows["ls --compact"][1]
    ratio = rows["ls --compact + stick formats"][1] / base
    imports = rows["imports of the formats' libraries"][1]  # with an interpreter's start
    print(f"stick formats / compact solve, CPU, without the one-time imports (the appliance "
          f"is a long-lived service) = {(ratio * base - imports) / base:.2f}")
    stick = folder / "out-stick" / "formats"
    size = sum(p.stat().st_size for p in stick.rglob("*") if p.is_file())
    mp = args.width * args.height / 1e6
    print(f"stick formats / compact solve, CPU = {ratio:.2f}  (target <= 1.3)")
    print(f"stick formats: {size / 1e6:.1f} MB at {mp:.1f} MP (1536 px long side at any "
          f"size; target <= 60 MB at 18 MP)")
    for name in ("mesh.glb", "normal_alpha.png", "albedo_linear.png", "depth.exr",
                 "rti/smartflash.ptm"):
        if (stick / name).is_file():
            print(f"  {name:20s} {(stick / name).stat().st_size / 1e6:6.2f} MB")
    print(f"  rti/*.jpg            "
          f"{sum(p.stat().st_size for p in (stick / 'rti').glob('*.jpg')) / 1e6:6.2f} MB")

    if args.no_mesh:
        return 0
    from smartflash.pipeline.formats import mesh
    from smartflash.pipeline.formats.source import read_results
    from smartflash.pipeline.photometry.api import solve_folder

    result = solve_folder(folder, folder / "out-depth", depth=True, auto_mask_mode="none")
    maps = read_results(result.out_dir)
    t = time.process_time()
    grid = mesh.grid_surface(maps)
    small = mesh.decimate(grid, args.triangles)
    glb = mesh.glb_bytes(small, mesh.texture_image(maps))
    cpu = time.process_time() - t
    full = mesh.grid_surface(maps, max_vertices=maps.solved.size)
    distance, diagonal = hausdorff(full, small)
    print(f"mesh: full grid {len(full.faces) / 1e6:.1f} M triangles, strided grid "
          f"{len(grid.faces) / 1e6:.1f} M, decimated {len(small.faces)} in {cpu:.1f} s CPU")
    print(f"GLB with its texture: {len(glb) / 1e6:.1f} MB  (target <= 20 MB at 18 MP; the "
          f"geometry is fixed by --triangles, the texture by its 4096 px cap)")
    print(f"symmetric Hausdorff to the full grid: {distance:.3f} px = "
          f"{100 * distance / diagonal:.4f} % of the {diagonal:.0f} px diagonal  "
          f"(target <= 0.1 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
