"""`smartflash solve DIR`: photometric stereo on a session or prototype folder (DESIGN.md)."""

from __future__ import annotations

import argparse
import logging
import sys

log = logging.getLogger(__name__)

# Spelt out here so that building the parser imports neither numpy nor OpenCV (a quick
# `--preview` pays for every import); tests check they match the engine's own lists.
METHODS = ("ls", "robust", "near", "materials")
AUTO_MASK_MODES = ("threshold", "largest", "none")

METHOD_HELP = """methods:
  ls      Woodham's least squares per pixel over the samples that are not saturated, not
          too dark and not below 5% of the pixel's brightest sample (attached shadow); needs
          3 such samples, fewer leaves the pixel unsolved.
  robust  starts from ls and refits the pixels it does not explain within the noise,
          measured from the images (read + shot noise, and the model tolerance their
          best-fitting pixels show; a sample off by more than twice that): drops, one by
          one, the sample furthest above the fit (a highlight only adds light) or far below
          it in shadow, then downweights what stays above the fit (Cauchy weights: a broad
          highlight's tails), refits the samples within the band and judges every sample on
          its residual pooled over 5 x 5 neighbours (a lobe's tail is smooth, noise is not);
          keeps at least 4 samples. Then the pixels a broad lobe still tilts are refitted
          as diffuse plus one Blinn-Phong lobe (h.n)^m, m estimated from the image, kept
          where it removes more residual than noise could; with --calibration RIG.json the
          lobe sees each pixel's view direction from the camera, else from the one it fits
          best of an orthographic view and centred pinholes of 1-8 x the frame's long side
          (result.json: noise.view_focal_px). Shadows: below 5% of the pixel's median
          sample. Matte pixels keep their ls result. --cross-polarised (or session.json's
          cross_polarised): no highlights expected, only shadows trimmed pixel by pixel. See
          pipeline/photometry/robust.py, lobe.py and noise.py.
  near    near-light model from a calibration file (--calibration): each pixel sees each
          LED from its own direction and distance (inverse square, LED gain, cos^mu about
          the LED axis). Alternates normals and perspective depth (mm) from a plane at the
          working distance (--distance, else the file's working_distance_mm, else 300) on a
          reduced copy until the depth settles, fitting the distance too unless
          --fixed-distance, then solves full size; each pixel fitted as --near-method says
          (robust, default, or ls). Always writes depth (mm); iterations and residuals go to
          result.json.
  materials  glossy and metal objects: a few reflectance lobes shared by the whole object
          (dichromatic: diffuse plus a non-parametric lobe in the half angle) fitted on a
          subsample from the robust normals, then every pixel's normal, diffuse albedo and
          lobe weight under the material that explains it best; a pixel with fewer than 3
          samples above the noise (a bare metal's pixel whose half vectors miss its lobe)
          is unsolved. Writes materials.png (0 unsolved, 1 no lobe, 2 + i material i) and
          result.json's "materials". See
          pipeline/photometry/materials.py. --near-method materials: the same under the
          near lights, each pixel's own light vectors and view direction.

DIR is a session folder (session.json) or a folder of images named 0.jpg ... N-1.jpg (any
case; JPEG, PNG, TIFF or RAW) with lights.txt, optional mask.png and ambient.jpg. A session
without lights.txt is solved as the appliance solves it: with the calibration beside it
(ROOT/calibration/latest.json for ROOT/sessions/NAME, the stick's smartflash/calibration/)
or --calibration by the near method, else with the nominal ring's directions, and its
result.json's trust grade says "uncalibrated". lights.txt: docs/lights.md. --lights
also takes an RTI .lp file (first line N, then "file x y z" per line; the names, relative to
DIR, may contain spaces and pick the images and their order; an absolute name, as RTIBuilder
writes, is found by its longest tail below DIR: jpeg-exports/IMG_1.jpg or IMG_1.jpg). Up to
1000 images.
Writes normal.npy/png, albedo.npy/png, residual.npy, inliers.npy, lights.lp, result.json and,
if asked, depth.npy and mesh.ply into OUTDIR (default DIR/results). With --compact: only
normal.png (16-bit), albedo.png, residual.png (8-bit), depth.png (16-bit, scale in
result.json), deflated: about a fifth of the bytes."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "solve", help="compute normals, albedo (and depth, mesh) from a capture folder",
        description="Photometric stereo on a capture folder.", epilog=METHOD_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dir", metavar="DIR", help="session or image folder")
    parser.add_argument("--lights", metavar="FILE",
                        help="light directions, one 'x y z' per line (photometric frame)")
    parser.add_argument("--mask", metavar="FILE",
                        help="mask image, non-zero = solve (with transparency: its alpha)")
    add_method_options(parser)
    parser.add_argument("--out", metavar="OUTDIR",
                        help="results folder to write (default DIR/results)")
    parser.add_argument("--preview", action="store_const", const=4, dest="preview",
                        help="fast preview: decode and solve at 1/4 size")
    parser.add_argument("--preview-scale", type=int, choices=(2, 4, 8), dest="preview",
                        metavar="SCALE", help="preview at 1/SCALE size (2, 4 or 8)")
    parser.add_argument("--viewer", action="store_true",
                        help="also write OUTDIR/viewer/index.html: relight the result in a "
                             "browser (as `smartflash report DIR` does)")
    parser.set_defaults(func=run)


def add_method_options(parser: argparse.ArgumentParser) -> None:
    """The options that choose how a folder is solved: shared by solve and batch."""
    parser.add_argument("--method", default=None, choices=METHODS,
                        help="solver (default ls; solve takes near for a session with its "
                             "calibration beside it)")
    parser.add_argument("--calibration", metavar="FILE",
                        help="rig/calibration JSON: its measured response curve and white "
                             "balance linearise 8-bit frames for every method (else sRGB); "
                             "near takes its LED positions, robust its camera for the view "
                             "directions")
    parser.add_argument("--distance", type=float, metavar="MM",
                        help="near: working distance to start from, in mm")
    parser.add_argument("--fixed-distance", action="store_true",
                        help="near: keep the geometric-mean depth at --distance instead of "
                             "fitting it")
    parser.add_argument("--auto-mask", default="threshold", choices=AUTO_MASK_MODES,
                        help="mask when none is given: threshold the brightest image, keep the "
                             "largest component too, or none (every pixel); default threshold")
    parser.add_argument("--near-method", default="robust",
                        choices=("robust", "ls", "materials"),
                        help="near: per-pixel fit (default robust)")
    parser.add_argument("--cross-polarised", action="store_const", const=True, default=None,
                        help="robust: the images were taken through crossed polarisers, no "
                             "highlights expected (default: as session.json records it)")
    maps = parser.add_mutually_exclusive_group()
    maps.add_argument("--full-maps", dest="full_maps", action="store_true", default=True,
                      help="write the float maps (.npy) beside the PNGs (the default)")
    maps.add_argument("--compact", dest="full_maps", action="store_false",
                      help="only the compressed PNGs (the device's default)")
    parser.add_argument("--depth", action="store_true",
                        help="integrate normals into depth.npy (camera z: mm with --method "
                             "near, else full-resolution pixel widths)")
    parser.add_argument("--mesh", action="store_true", help="write mesh.ply (implies --depth)")


def method_kwargs(args: argparse.Namespace) -> dict:
    """solve_folder's keyword arguments for the options of add_method_options."""
    return {"method": args.method or "ls", "calibration": args.calibration,
            "distance": args.distance,
            "fit_distance": not args.fixed_distance, "auto_mask_mode": args.auto_mask,
            "depth": args.depth or args.mesh, "mesh": args.mesh,
            "full_maps": args.full_maps, "near_method": args.near_method,
            "cross_polarised": args.cross_polarised}


def run(args: argparse.Namespace) -> int:
    from smartflash.appliance.session_lights import session_lights
    from smartflash.core.errors import SmartFlashError
    from smartflash.core.rigfile import RigFileError
    from smartflash.pipeline.photometry.api import solve_folder
    from smartflash.pipeline.photometry.errors import SolveInputError
    from smartflash.pipeline.photometry.trust import attach_trust
    from smartflash.pipeline.viewer.page import DEFAULT_LONG_SIDE

    try:
        kwargs = method_kwargs(args)
        found = None if args.lights else session_lights(args.dir, args.calibration)
        lights = args.lights
        if found is not None and found.calibration is not None and args.method in (None,
                                                                                 "near"):
            kwargs.update(method="near", calibration=str(found.calibration),
                          distance=args.distance or found.working_distance_mm)
        elif found is not None and found.calibration is None:
            lights = found.directions
        result = solve_folder(args.dir, args.out, lights=lights, mask=args.mask,
                              preview_scale=args.preview, **kwargs,
                              viewer_side=DEFAULT_LONG_SIDE if args.viewer else None)
        trust = attach_trust(result.out_dir, args.dir, kwargs["calibration"],
                             nominal=found is not None and found.calibration is None)
    except (SolveInputError, RigFileError, SmartFlashError) as err:
        print(f"smartflash solve: error: {err}", file=sys.stderr)
        return 1
    except OSError as err:
        print(f"smartflash solve: error: {err.filename or args.dir}: {err.strerror or err}",
              file=sys.stderr)
        return 1
    from smartflash.pipeline.photometry.sanity import too_few_solved

    failed = too_few_solved(result.meta)
    if failed is not None:  # the results are written (and say so), but this is no result
        print(f"smartflash solve: error: {result.out_dir}: {failed}", file=sys.stderr)
        return 1
    log.info("trust: %s (%s)", trust.grade, "; ".join(trust.reasons) or "no concerns")
    for warning in result.meta.get("warnings", []):
        print(f"smartflash solve: warning: {warning['message']}", file=sys.stderr)
    t = result.timings
    near = result.meta.get("near")
    if near:
        log.info("near: %d iterations (converged: %s), final rms residual %.6f, depth change "
                 "%.4f mm", near["iterations"], near["converged"], near["final_rms_residual"],
                 near["history"][-1]["change_mm"])
    log.info("solved %dx%d (%s) in %.2f s: decode %.2f, solve %.2f, write %.2f -> %s",
             result.shape[1], result.shape[0], result.method, t["total_s"], t["decode_s"],
             t["solve_s"], t["write_s"], result.out_dir)
    if args.viewer:
        from smartflash.cli.report import write_report

        return write_report("solve", result.out_dir, args.dir, args.calibration,
                            reduced=result.viewer)
    return 0
