"""`smartflash calibrate intrinsics|lights|response`: camera intrinsics, LED positions and the
camera's response curve from images."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from smartflash.core.config import ConfigError, load_config
from smartflash.core.outpath import check_output_file
from smartflash.pipeline.calibration.board import spec_from_config
from smartflash.pipeline.calibration.errors import CalibrationError
from smartflash.pipeline.calibration.images import IMAGE_SUFFIXES, list_images

PROG = "smartflash calibrate"   # the one error prefix, as argparse's own


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate", help="calibrate camera intrinsics or LED positions",
        description="Calibrate the camera (ChArUco board views) or the LEDs (mirror poses).")
    sub = parser.add_subparsers(dest="what", metavar="WHAT", required=True)
    intr = sub.add_parser(
        "intrinsics", help="camera intrinsics from board views",
        description="Calibrate K and distortion from board views (folders of images or image "
                    "files); refuses too few views or poor coverage and says what to shoot.")
    intr.add_argument("inputs", nargs="+", metavar="DIR", help="folders or image files")
    intr.add_argument("--out", required=True, metavar="FILE", help="intrinsics JSON to write")
    intr.add_argument("--camera", help="camera model to record (default: from EXIF)")
    intr.add_argument("--lens", help="lens to record (default: from EXIF)")
    intr.add_argument("--focal-mm", type=float, help="focal length to record (default: EXIF)")
    intr.add_argument("--config", metavar="PATH", help="configuration file (TOML)")
    intr.set_defaults(func=run_intrinsics)
    lights = sub.add_parser(
        "lights", help="LED positions from mirror poses",
        description="Each POSE_DIR holds ambient.* and one image per LED named by index "
                    "(0.jpg, 1.jpg, ...). Two or more poses give LED positions; one pose gives "
                    "directions only (the prototype's lights.txt).")
    lights.add_argument("poses", nargs="+", metavar="POSE_DIR")
    lights.add_argument("--intrinsics", required=True, metavar="FILE",
                        help="intrinsics (or rig) JSON with K and dist")
    lights.add_argument("--out", required=True, metavar="FILE", help="calibration JSON to write")
    lights.add_argument("--lights-txt", metavar="FILE",
                        help="lights.txt to write (default: next to --out)")
    lights.add_argument("--target-mm", type=float, nargs=3, metavar=("X", "Y", "Z"),
                        help="point the lights.txt directions start from (default: the working "
                             "distance on the optical axis)")
    lights.add_argument("--gains", metavar="DIR",
                        help="folder with ambient.* and one image per LED of the board lying "
                             "flat, the white card over its window, at full LED drive: fit "
                             "each LED's beam (axis, mu) and gain")
    lights.add_argument("--response", metavar="DIR|FILE",
                        help="the camera's response curve: a bracket folder (bracket.json, "
                             "as `calibrate response` reads; the device's gain step writes "
                             "one as response/) to fit it from, or a calibration file holding "
                             "one; the --gains JPEGs are linearised through it instead of "
                             "sRGB, and it is stored in --out")
    lights.add_argument("--coplanar", action="store_true",
                        help="hold the LEDs in one plane in the joint refinement")
    lights.add_argument("--led-radius-mm", type=float, default=2.5,
                        help="radius of an LED's emitting area (default 2.5)")
    lights.add_argument("--config", metavar="PATH", help="configuration file (TOML)")
    lights.set_defaults(func=run_lights)
    response = sub.add_parser(
        "response", help="the camera's response curve from a bracketed white card",
        description="Fit the camera's response curve (Robertson et al. 2003, OpenCV) from DIR: "
                    "JPEGs of a white card filling the frame at a bracket of shutter speeds "
                    "(about 8 stops in half stops) listed with their times in DIR/bracket.json "
                    '({"frames": [{"file": "bracket-00.jpg", "shutter_s": 0.1}, ...]}). The '
                    "curve is stored as \"response\" in FILE (a calibration file, updated; "
                    "created when missing); solving with --calibration FILE then inverts it "
                    "instead of the sRGB curve.")
    response.add_argument("bracket", metavar="DIR")
    response.add_argument("--out", required=True, metavar="FILE",
                          help="calibration JSON to store the curve in")
    response.set_defaults(func=run_response)


def _images(inputs: list[str]) -> list[Path]:
    paths: list[Path] = []
    for raw in inputs:
        path = Path(raw)
        if path.is_dir():
            paths.extend(list_images(path))
        elif path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
            paths.append(path)
        else:
            raise CalibrationError(f"{path}: not an image or a folder of images")
    return paths


def run_intrinsics(args: argparse.Namespace) -> int:
    from smartflash.pipeline.calibration.intrinsics import calibrate_intrinsics

    camera = {k: v for k, v in (("model", args.camera), ("lens", args.lens),
                                ("focal_length_mm", args.focal_mm)) if v is not None}
    try:
        out = check_output_file(args.out, CalibrationError)
        spec = spec_from_config(load_config(args.config))
        result = calibrate_intrinsics(_images(args.inputs), spec, camera=camera)
        result.save(out)
    except (ConfigError, CalibrationError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    used = [v for v in result.views if v.rejected is None]
    print(f"{args.out}: {len(used)} views, rms {result.rms_px:.3f} px, "
          f"f = {result.K[0, 0]:.2f} / {result.K[1, 1]:.2f} px, "
          f"c = ({result.K[0, 2]:.1f}, {result.K[1, 2]:.1f}), dist = "
          + " ".join(f"{v:.4f}" for v in result.dist))
    print("  1-sigma: " + ", ".join(f"{name} {value:.3g}" for name, value in
                                    zip(result.params, result.sigma, strict=True)))
    for view in result.views:
        if view.rejected:
            print(f"  skipped {view.path}: {view.rejected}")
    return 0


def run_lights(args: argparse.Namespace) -> int:
    from smartflash.core.rigfile import mu_from_viewing_angle, save_rig
    from smartflash.pipeline.calibration.beams import assume_nominal_beams, calibrate_beams
    from smartflash.pipeline.calibration.intrinsics import Intrinsics
    from smartflash.pipeline.calibration.lights import calibrate_lights

    try:
        out = check_output_file(args.out, CalibrationError)
        lights_txt = Path(args.lights_txt) if args.lights_txt else (
            Path(args.out).parent / "lights.txt")
        if not args.lights_txt and os.path.lexists(lights_txt):
            raise CalibrationError(f"{lights_txt}: exists and would be replaced; give "
                                   "--lights-txt FILE to name the file to write")
        lights_txt = check_output_file(lights_txt, CalibrationError)
        config = load_config(args.config)
        spec = spec_from_config(config)
        intrinsics = Intrinsics.load(args.intrinsics)
        result = calibrate_lights(args.poses, intrinsics, spec,
                                  led_radius_mm=args.led_radius_mm, coplanar=args.coplanar)
        target = args.target_mm or (0.0, 0.0, float(config.rig.working_distance_mm))
        aim = (0.0, 0.0, float(config.rig.working_distance_mm))
        mu = mu_from_viewing_angle(config.leds.viewing_angle_deg)
        curve = _response(args.response) if args.response else None
        fit = None
        if args.gains:
            if result.positions_mm is None:
                raise CalibrationError("--gains needs LED positions: give two or more poses")
            fit = calibrate_beams(args.gains, result.positions_mm, intrinsics, spec,
                                  aim_mm=aim, mu_start=mu,
                                  lut=None if curve is None else curve.luma_lut)
            result.gains = fit.gains
        if result.positions_mm is None:
            result.save(out)
        else:
            rig = result.to_rig()
            assume_nominal_beams(rig, aim, mu)
            if fit is not None:
                fit.apply(rig, args.gains)
            if curve is not None:
                rig.extra["response"] = {**curve.to_json(), "session": args.response}
            save_rig(out, rig)
        result.save_lights_txt(lights_txt, target)
    except (ConfigError, CalibrationError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    print(f"{args.out}: {result.count} LEDs from {len(args.poses)} pose(s); {lights_txt}")
    if result.positions_mm is not None:
        gains = np.ones(result.count) if result.gains is None else result.gains
        for i, (p, u, r, g) in enumerate(zip(result.positions_mm, result.uncertainty_mm,
                                             result.residual_px, gains, strict=True)):
            beam = ("" if fit is None else
                    f", aim {fit.aim_offset_deg[i][0]:+.1f}/{fit.aim_offset_deg[i][1]:+.1f} "
                    f"deg, mu {fit.mu[i]:.2f}, beam residual {fit.residual[i]:.1%}")
            print(f"  LED {i}: ({p[0]:7.2f}, {p[1]:7.2f}, {p[2]:7.2f}) mm "
                  f"+- {np.linalg.norm(u):.2f} mm, spot residual {r:.3f} px, gain {g:.3f}"
                  + beam)
    return 0


def _response(source: str):
    """The response curve of `source`: fitted from a bracket folder, or a calibration
    file's "response"; CalibrationError naming it otherwise."""
    from smartflash.pipeline.calibration.response import fit_bracket_folder, load_response

    if Path(source).is_dir():
        return fit_bracket_folder(source)
    curve = load_response(source)
    if curve is None:
        raise CalibrationError(f"{source}: holds no \"response\"; give a bracket folder or "
                               "a calibration file made by `smartflash calibrate response`")
    return curve


def run_response(args: argparse.Namespace) -> int:
    from smartflash.core.atomic import atomic_write_json
    from smartflash.pipeline.calibration.response import fit_bracket_folder, read_calibration

    try:
        out = check_output_file(args.out, CalibrationError)   # never a FIFO or a device
    except CalibrationError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    try:
        data = read_calibration(out) if os.path.lexists(out) else {}
        curve = fit_bracket_folder(args.bracket)
    except CalibrationError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    data["response"] = curve.to_json()
    atomic_write_json(out, data)
    print(f"{out}: response from {curve.frames} frames over {curve.stops:.1f} stops; code 128 "
          f"is {curve.luma[128]:.3f} of code 254's exposure (sRGB: 0.216)")
    return 0
