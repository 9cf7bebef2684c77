"""`smartflash convert RESULTS_DIR --out DIR [--formats ...]`: a result in other tools' formats.

The work is pipeline/formats (convert.convert); this module only reads the options. It runs
the same on a desktop and on a stick's copy of a session (SESSION/results): the RTI formats
read the session's frames beside the results folder (or --session).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

log = logging.getLogger(__name__)

NAMES = ("normal", "albedo", "depth", "glb", "obj", "stl", "rti", "ptm")


def register(subparsers: argparse._SubParsersAction) -> None:
    from smartflash.pipeline.formats.convert import format_help

    parser = subparsers.add_parser(
        "convert", help="write a result in the formats other tools open (EXR, GLB, STL, PTM...)",
        description="Write a results folder's maps, meshes and RTI files in standard formats "
                    "into --out (every format unless --formats chooses). formats.json there "
                    "lists each file with its units and scale; a file this command did not "
                    "write is never replaced.",
        epilog="formats:\n" + format_help(), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", metavar="RESULTS_DIR", help="a results folder (SESSION/results)")
    parser.add_argument("--out", metavar="DIR", required=True, help="folder to write into")
    parser.add_argument("--formats", metavar="NAME", nargs="+", choices=NAMES,
                        default=list(NAMES), help="which formats (default: all)")
    parser.add_argument("--green-down", action="store_true",
                        help="normal_alpha.png with green down (DirectX: Unreal, 3ds Max)")
    parser.add_argument("--triangles", type=int, default=300_000, metavar="N",
                        help="decimate the meshes to about N triangles (0: the full grid; "
                             "default 300000)")
    parser.add_argument("--pixel-mm", type=float, default=None, metavar="MM",
                        help="an uncalibrated result's pixel footprint, for meshes in mm")
    parser.add_argument("--calibration", metavar="FILE",
                        help="the rig file of a near-light result (default: the one it used)")
    parser.add_argument("--session", metavar="DIR",
                        help="the session's frames for the RTI formats (default: the folder "
                             "holding RESULTS_DIR)")
    parser.add_argument("--long-side", type=int, default=None, metavar="PX",
                        help="reduce maps, meshes and RTI images to this long side")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from smartflash.pipeline.formats.convert import ConvertOptions, convert

    if args.triangles < 0 or (args.pixel_mm is not None and not args.pixel_mm > 0) or (
            args.long_side is not None and args.long_side < 16):
        print("smartflash convert: error: --triangles must be >= 0, --pixel-mm > 0 and "
              "--long-side >= 16", file=sys.stderr)
        return 2
    options = ConvertOptions(
        formats=tuple(dict.fromkeys(args.formats)), green_down=args.green_down,
        triangles=args.triangles, pixel_mm=args.pixel_mm,
        calibration=Path(args.calibration) if args.calibration else None,
        session=Path(args.session) if args.session else None, long_side=args.long_side,
        rti_long_side=args.long_side)
    written = convert(args.results, args.out, options)
    size = sum(p.stat().st_size for p in written.values())
    print(f"wrote {len(written)} files ({size / 1e6:.1f} MB) to {args.out}")
    return 0
