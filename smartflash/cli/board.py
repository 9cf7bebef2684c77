"""`smartflash board`: write the printable ChArUco board (PDF or PNG at exact scale)."""

from __future__ import annotations

import argparse
import sys

from smartflash.core.config import ConfigError, load_config
from smartflash.core.outpath import check_output_file
from smartflash.pipeline.calibration.board import spec_from_config
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.printable import PAPER_MM, save_printable

PROG = "smartflash board"   # the one error prefix, as argparse's own


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "board", help="write the printable calibration board (PDF or PNG)",
        description="Write the ChArUco board of [calibration.board] with its mirror window, a "
                    "100 mm scale bar and its parameters in the margin, at exact physical "
                    "scale. Print at 100 % (no \"fit to page\") and check the scale bar.")
    parser.add_argument("--out", required=True, metavar="FILE", help="output .pdf or .png")
    parser.add_argument("--paper", default="A4", choices=sorted(PAPER_MM), help="paper size")
    parser.add_argument("--dpi", type=int, default=300, help="print resolution (default 300)")
    parser.add_argument("--config", metavar="PATH", help="configuration file (TOML)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        out = check_output_file(args.out, CalibrationError)
        spec = spec_from_config(load_config(args.config))
        path = save_printable(out, spec, paper=args.paper, dpi=args.dpi)
    except (ConfigError, CalibrationError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    print(path)
    return 0
