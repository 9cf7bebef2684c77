"""`smartflash simulate`: render the digital twin to folders, for people and for evaluation.

`render` writes the folder layout the solve command reads (DESIGN.md "The solve command"):
one image per LED named by ring index, `ambient.*`, the exact ground truth (`gt_normal.npy`,
`gt_depth.npy`, `gt_albedo.npy`, `mask.png`), `lights.txt` and `rig.json`. `gallery` writes a
few renders of every scene and a contact sheet to look at.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from smartflash.core.outpath import check_output_folder
from smartflash.sim.library import SCENES
from smartflash.sim.simrig import (
    DEFAULT_AXIS_ERROR_DEG,
    DEFAULT_OFFSET_MM,
    DEFAULT_RADIUS_MM,
    DEFAULT_VIEWING_ANGLE_DEG,
    DEFAULT_VIEWING_ANGLE_SPREAD_DEG,
)

RENDER_SUFFIXES = frozenset({".jpg", ".jpeg", ".png", ".tif", ".tiff", ".dng"})
RENDER_FILES = frozenset({"lights.txt", "bracket.json", "gt_depth.npy", "gt_albedo.npy",
                          "gt_points.npy"})  # beside the images; gt_normal.npy marks a render

# Calibration scenes come from smartflash.sim.calibration_scenes (imported when asked for):
# name -> (its function, whether it takes --poses, description).
CALIBRATION_SCENES = {
    "mirror": ("render_mirror_session", True,
               "ChArUco board on a mirror: DIR/views, DIR/pose-K (--poses), rig.json"),
    "chrome-sphere": ("render_sphere_session", True,
                      "chrome ball at --poses places: DIR/pose-K, rig.json"),
    "gain-card": ("render_gain_session", False,
                  "white card in the board's window, for LED beams and gains"),
}


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size {text!r} is not WxH, e.g. 648x432") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"size {text!r} is too small (at least 8x8)")
    return w, h


def _pose(text: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (3, 6):
        raise argparse.ArgumentTypeError(
            f"pose {text!r} is not RX,RY,RZ[,DX,DY,DZ] (degrees about the object's axes, "
            f"then a shift in mm in the camera frame)")
    rot = (values[0], values[1], values[2])
    off = (values[3], values[4], values[5]) if len(values) == 6 else (0.0, 0.0, 0.0)
    return rot, off


def _gloss(text: str) -> tuple[float, float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or not 0 <= values[0] <= 1 or \
            (len(values) == 2 and not 0.01 <= values[1] <= 1):
        raise argparse.ArgumentTypeError(f"gloss {text!r} is not KS[,ROUGHNESS] with KS in "
                                         f"[0, 1] and ROUGHNESS in [0.01, 1], e.g. 0.3,0.2")
    return values[0], values[1] if len(values) == 2 else 0.3


def _distortion(text: str) -> tuple[float, float]:
    try:
        k1, k2 = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"distortion {text!r} is not K1,K2, e.g. "
                                         f"-0.05,0.05") from None
    return k1, k2


def register(subparsers: argparse._SubParsersAction) -> None:
    scenes = "\n".join(f"  {name:20s} {text}" for name, (_, text) in SCENES.items())
    scenes += "".join(f"\n  {name:20s} {text}"
                      for name, (_, _, text) in CALIBRATION_SCENES.items())
    parser = subparsers.add_parser(
        "simulate", help="render the digital twin of the rig",
        description="Render scenes of the digital twin (camera, LED ring, objects).",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog="scenes:\n" + scenes)
    sub = parser.add_subparsers(dest="simulate_command", metavar="ACTION", required=True)

    render = sub.add_parser(
        "render", help="render one scene: one image per LED, ambient, ground truth, rig.json",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog="scenes:\n" + scenes)
    render.add_argument("--scene", required=True, choices=[*SCENES, *CALIBRATION_SCENES],
                        metavar="NAME", help="scene to render (listed below)")
    render.add_argument("--out", required=True, metavar="RENDER_DIR",
                        help="folder for the renders and their ground truth")
    render.add_argument("--size", type=_size, default=(648, 432), metavar="WxH",
                        help="image size (the 1200D's 5184x3456 binned; default 648x432)")
    render.add_argument("--pose", type=_pose, metavar="RX,RY,RZ[,DX,DY,DZ]",
                        help="turn the object (degrees about its own X right, Y up, Z toward the "
                        "camera) and shift it (mm, camera frame); write --pose=-10,0,0 when "
                        "the first value is negative")
    render.add_argument("--distance", type=float, metavar="MM",
                        help="distance of the object's centre (default: 300)")
    render.add_argument("--format", dest="image_format", choices=["jpeg", "linear"],
                        default="jpeg", help="8-bit sRGB JPEG or 16-bit linear PNG")
    render.add_argument("--poses", type=int, default=6, metavar="K",
                        help="mirror / chrome-sphere: number of poses (default 6)")
    render.add_argument("--seed", type=int, default=0, help="noise and LED-gain seed")
    render.add_argument("--room-lux", type=float, default=20.0, metavar="LUX",
                        help="room light on the object in every frame, lux (default 20: a "
                             "dim room; an office is 300-500)")
    render.add_argument("--no-noise", action="store_true", help="write noise-free images")
    render.add_argument("--distortion", type=_distortion, default=(0.0, 0.0), metavar="K1,K2",
                        help="radial lens distortion (OpenCV k1, k2; default none); write "
                        "--distortion=-0.05,0.05 when K1 is negative")
    render.add_argument("--ring-radius", type=float, default=DEFAULT_RADIUS_MM, metavar="MM",
                        help=f"LED ring radius (default {DEFAULT_RADIUS_MM:g})")
    render.add_argument("--ring-offset", type=float, default=DEFAULT_OFFSET_MM, metavar="MM",
                        help=f"ring in front of the lens (default {DEFAULT_OFFSET_MM:g})")
    render.add_argument("--gain-spread", type=float, default=0.1, metavar="F",
                        help="LED intensities drawn in 1 +- F (default 0.1)")
    render.add_argument("--viewing-angle", type=float, default=DEFAULT_VIEWING_ANGLE_DEG,
                        metavar="DEG", help="the LEDs' datasheet viewing angle (full angle at "
                        f"half intensity; default {DEFAULT_VIEWING_ANGLE_DEG:g}: config "
                        "leds.viewing_angle_deg), each LED within "
                        f"+- {DEFAULT_VIEWING_ANGLE_SPREAD_DEG:g} of it")
    render.add_argument("--mu", type=float, default=None,
                        help="instead of --viewing-angle: every LED exactly cos^mu")
    render.add_argument("--axis-error", type=float, default=DEFAULT_AXIS_ERROR_DEG,
                        metavar="DEG", help="each LED's axis this far off its nominal aim, in "
                        f"a direction drawn from --seed (default {DEFAULT_AXIS_ERROR_DEG:g})")
    render.add_argument("--no-vignetting", action="store_true",
                        help="an ideal lens: no cos^4 or lens falloff")
    render.add_argument("--gloss", type=_gloss, metavar="KS[,ROUGHNESS]",
                        help="add a GGX highlight (dielectric, F0 0.04) of strength KS and "
                             "roughness (GGX alpha = ROUGHNESS^2, default 0.3), e.g. 0.3,0.2")
    render.add_argument("--cross-polarised", type=float, nargs="?", const=0.02,
                        metavar="FRACTION",
                        help="polariser film on the LEDs and a crossed one on the lens: keeps "
                             "FRACTION of the specular light (default 0.02) and 0.42^2 of the "
                             "diffuse")
    render.add_argument("--backdrop", type=float, metavar="ALBEDO",
                        help="a matte wall 60 mm behind the sphere or can, catching its "
                             "shadows (left out of mask.png)")
    render.add_argument("--distant", action="store_true",
                        help="distant lights (direction and irradiance at the scene centre)")
    render.set_defaults(func=run_render)

    gallery = sub.add_parser("gallery", help="example renders of every scene + contact sheet")
    gallery.add_argument("--out", required=True, metavar="DIR", help="output folder")
    gallery.add_argument("--size", type=_size, default=(324, 216), metavar="WxH",
                         help="size of each render (default 324x216)")
    gallery.set_defaults(func=run_gallery)


def _rig_and_camera(args: argparse.Namespace, distortion: tuple[float, float]):
    """The twin's ring and camera as the options describe them."""
    from smartflash.sim.brdf import Polariser
    from smartflash.sim.camera_model import NO_VIGNETTING, CameraModel
    from smartflash.sim.simrig import SimRig

    rig = SimRig.ring(radius_mm=args.ring_radius, offset_mm=args.ring_offset,
                      gain_spread=args.gain_spread, mu=args.mu,
                      viewing_angle_deg=args.viewing_angle, axis_error_deg=args.axis_error,
                      seed=args.seed, polariser=None if args.cross_polarised is None
                      else Polariser(args.cross_polarised))
    camera = CameraModel.canon_1200d(k1=distortion[0], k2=distortion[1],
                                     vignetting=NO_VIGNETTING if args.no_vignetting else None)
    return rig, camera.scaled(*args.size)


def _render_calibration(args: argparse.Namespace) -> Path:
    try:
        from smartflash.sim import calibration_scenes
    except ImportError as err:
        raise RuntimeError(f"calibration scenes are not available ({err})") from None
    name, takes_poses, _ = CALIBRATION_SCENES[args.scene]
    render = getattr(calibration_scenes, name, None)
    if render is None:
        raise RuntimeError(f"smartflash.sim.calibration_scenes has no {name}()")
    if args.poses < 1:
        raise ValueError(f"--poses must be at least 1, got {args.poses}")
    extra = {"poses": args.poses} if takes_poses else {}
    rig, camera = _rig_and_camera(args, (-0.05, 0.05))
    spec = calibration_scenes.SessionSpec(camera=camera, rig=rig, noise=not args.no_noise)
    return render(args.out, size=args.size, image_format=args.image_format, seed=args.seed,
                  spec=spec, **extra)


def _refuse_captures(out: Path) -> None:
    """A render writes 0.jpg ... over what the folder holds: never into a captured session
    (its session.json) nor over images that no render wrote (no gt_normal.npy beside them);
    re-rendering a render's own folder is fine."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder")
    if not out.is_dir():
        return
    if os.path.lexists(out / "session.json"):
        raise ValueError(f"{out}: folder holds a captured session (session.json); a render "
                         "never writes over captured images: choose a new or empty folder")
    images = sorted(p.name for p in out.iterdir() if p.suffix.lower() in RENDER_SUFFIXES
                    or p.name in RENDER_FILES)
    if images and not (out / "gt_normal.npy").is_file():
        raise ValueError(f"{out}: folder holds files that no render wrote ({images[0]}, "
                         "...): choose a new or empty folder")


def run_render(args: argparse.Namespace) -> int:
    from smartflash.sim.brdf import Specular
    from smartflash.sim.session import render_session

    try:
        _refuse_captures(Path(args.out))
        check_output_folder(args.out, ValueError)
        if args.scene in CALIBRATION_SCENES:
            out = _render_calibration(args)
        else:
            kwargs = {}
            if args.pose is not None:
                kwargs["rotation_deg"], kwargs["offset_mm"] = args.pose
            if args.distance is not None:
                kwargs["distance_mm"] = args.distance
            rig, camera = _rig_and_camera(args, args.distortion)
            out = render_session(args.out, args.scene, size=args.size, rig=rig, camera=camera,
                                 image_format=args.image_format, seed=args.seed,
                                 room_lux=args.room_lux, noise=not args.no_noise,
                                 light_model="distant" if args.distant else "near",
                                 scene_kwargs=kwargs, distortion=args.distortion,
                                 backdrop=args.backdrop,
                                 specular=None if args.gloss is None else Specular(*args.gloss))
    except (ValueError, RuntimeError, OSError) as err:
        print(f"smartflash simulate render: {err}", file=sys.stderr)
        return 1
    print(os.fspath(out))
    return 0


def run_gallery(args: argparse.Namespace) -> int:
    from smartflash.sim.gallery import write_gallery

    try:
        sheet = write_gallery(args.out, size=args.size)
    except (ValueError, OSError) as err:
        print(f"smartflash simulate gallery: {err}", file=sys.stderr)
        return 1
    print(os.fspath(sheet))
    return 0
