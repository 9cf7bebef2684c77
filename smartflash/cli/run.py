"""`smartflash run`: the appliance itself, on the rig or on the simulated rig.

On the Pi (the systemd service) it runs on the configured pins, camera and OLED until SIGTERM.
With --simulate it runs the same appliance in the simulated world: buttons pressed on mock pins
by a script (--script) or by keys on the terminal, every OLED frame saved under OUT/oled/ and
as OUT/oled.gif (pressed by keys on a terminal, the OLED is also drawn live at the top of the
terminal, with the log below it and in OUT/run.log); at the end the last result's normal map
is compared with the simulated object's true normals (OUT/quality.json) and the true rig is
left as OUT/rig-true.json.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from smartflash.appliance.locate import gains_measured
from smartflash.core.atomic import atomic_write_json
from smartflash.core.config import Config, ConfigError, load_config
from smartflash.sim.tone_profiles import DEMO_PROFILE as PICTURE_STYLE
from smartflash.sim.tone_profiles import TONE_PROFILES

log = logging.getLogger("smartflash.run")
PROG = "smartflash run"      # the one error prefix, as argparse's own

KEYS = {"s": ("press", "shutter"), "m": ("press", "mode"), "M": ("hold", "mode"),
        "i": ("insert", "stick"), "r": ("remove", "stick"), "t": ("tilt", "mirror"),
        "o": ("place", "object"), "c": ("place", "card")}
KEY_HELP = ("keys: s shutter, m mode, M hold mode, i insert stick, r remove stick, "
            "t tilt mirror, c white card (gain step), o object back, q quit")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "run", help="run the appliance (buttons, OLED, capture, solve, export)",
        description="Run the Smart Flash appliance. With --simulate it runs on the simulated "
                    "rig: mock pins, the digital twin's camera, a dummy OLED whose frames are "
                    "saved, and a folder standing in for the USB stick.")
    parser.add_argument("--config", metavar="PATH", help="configuration file (TOML)")
    parser.add_argument("--simulate", action="store_true", help="run on the simulated rig")
    parser.add_argument("--script", metavar="EVENTS",
                        help="with --simulate: comma-separated actions (spaces after the "
                             "commas are allowed), e.g. with --poses 2 "
                             "'hold:mode, wait:guiding, tilt:mirror, press:shutter, "
                             "wait:guiding, tilt:mirror, press:shutter, wait:gain_guide, "
                             "place:card, press:shutter, wait:idle, place:object, "
                             "press:shutter, wait:idle, insert:stick, wait:idle' (actions: "
                             "press:shutter|mode, hold:mode|shutter, wait:STATE, "
                             "insert:stick, remove:stick, tilt:mirror|board, place:card, "
                             "place:object, unplug:camera, plug:camera, battery:PERCENT, "
                             "sleep:S), or 'demo' for calibrate (mirror poses, then LED gains "
                             "from the white card), capture, solve and export; without it, "
                             "keys on the terminal press the buttons")
    parser.add_argument("--out", metavar="SIM_DIR", default="smartflash-sim",
                        help="with --simulate: folder for the data, the stick and the OLED "
                             "frames (default: %(default)s)")
    parser.add_argument("--size", default="648x432", metavar="WxH",
                        help="with --simulate: simulated sensor size (default: %(default)s)")
    parser.add_argument("--scene", default="sphere", help="with --simulate: the object")
    parser.add_argument("--poses", type=int, default=None,
                        help="mirror poses per light calibration (default: config "
                             "calibration.poses)")
    parser.add_argument("--picture-style", choices=TONE_PROFILES, default=PICTURE_STYLE,
                        help="with --simulate: the twin camera's JPEG tone curve: a real "
                             "camera's base curve measured from its JPEGs (default "
                             "%(default)s), or sRGB plus an S-curve (mild, standard; neutral "
                             "= pure sRGB)")
    parser.add_argument("--room-lux", type=float, default=20.0, metavar="LUX",
                        help="with --simulate: room light on the object in every frame, lux "
                             "(default 20: a dim room; an office is 300-500)")
    parser.add_argument("--timeout", type=float, default=300.0, metavar="S",
                        help="with --script: longest wait for one state (default: %(default)s)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    logging.getLogger("transitions").setLevel(logging.WARNING)  # one line per callback
    from smartflash.appliance.config_check import check_combinations
    from smartflash.core.errors import SmartFlashError

    try:
        config = load_config(args.config)
        check_combinations(config)
    except (ConfigError, SmartFlashError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    if args.poses is None:
        args.poses = config.calibration.poses
    if args.poses < 1:
        print(f"{PROG}: error: --poses must be at least 1", file=sys.stderr)
        return 2
    if args.simulate:
        return _simulate(config, args)
    if args.script:
        print(f"{PROG}: error: --script needs --simulate", file=sys.stderr)
        return 2
    return _hardware(config, args)


def _hardware(config: Config, args: argparse.Namespace) -> int:
    from smartflash.appliance.service import build_appliance
    from smartflash.rig.assembly import build_camera
    from smartflash.rig.oled import OledError, build_oled

    try:
        oled = build_oled(config.oled)
    except OledError as err:
        log.error("%s; running without a screen", err)
        oled = None
    appliance = build_appliance(config, build_camera(config), oled=oled,
                                oled_reopen=lambda: build_oled(config.oled), poses=args.poses)
    appliance.run(threading.Event())
    return 0


def _simulate(config: Config, args: argparse.Namespace) -> int:
    from smartflash.appliance.export import StickDetector
    from smartflash.appliance.service import build_appliance
    from smartflash.sim.camera import parse_sensor_size
    from smartflash.sim.world import ScriptError, SimWorld, demo_script, parse_script, perform

    try:
        size = parse_sensor_size(args.size)
        script = args.script
        actions = parse_script(demo_script(args.poses) if script == "demo" else script) \
            if script else None
    except (ValueError, ScriptError) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    world = SimWorld(config, out, size=size, scene=args.scene, poses=args.poses,
                     room_lux=args.room_lux, profile=args.picture_style)
    world.write_intrinsics()
    world.write_true_rig()
    appliance = build_appliance(config, world.camera, pin_factory=world.factory,
                                oled=world.oled, data_root=world.data_root,
                                detector=StickDetector(world.mountinfo, [world.media]),
                                poses=args.poses, battery_bus=world.i2c,
                                power_off=world.power_off)
    controller = appliance.controller
    restore = _terminal_display(world, out) if actions is None else None
    stop = threading.Event()
    thread = appliance.start_thread(stop)
    started = time.monotonic()
    code = 0
    try:
        if actions is not None:
            for verb, arg in actions:
                perform(world, controller, verb, arg, args.timeout)
        else:
            _keyboard(world, controller, restore is not None)
    except ScriptError as err:
        log.error("%s", err)
        code = 1
    except KeyboardInterrupt:
        log.info("interrupted")
        code = 128 + signal.SIGINT
    finally:
        stop.set()
        thread.join(timeout=30)
        appliance.close()
        gif = world.oled.save_gif(out / "oled.gif") if world.oled.frames else None
        world.close()
        if restore is not None:
            restore()
    _summary(world, controller, gif, time.monotonic() - started)
    _quality(world, controller, out)
    return code


def _quality(world, controller, out: Path) -> None:
    """Angular error of the last full-size result against the simulated object's truth."""
    from smartflash.pipeline.photometry.export import read_normal_map
    from smartflash.pipeline.photometry.result_doc import try_read_result

    solved = [s for s in controller.store.sessions() if (s / "results" / "normal.png").is_file()]
    if not solved:
        return
    results = solved[-1] / "results"
    normal, source = read_normal_map(results)
    quality = world.normal_error(normal, source)
    meta = results / "result.json"
    quality["method"] = (try_read_result(meta) or {}).get("method")
    calibration = controller.calibration_file()
    quality["calibration"] = None if calibration is None else str(calibration)
    quality["gains_measured"] = calibration is not None and gains_measured(calibration)
    truth = out / "rig-true.json"
    if calibration is not None and truth.is_file():   # each LED's calibration vs the twin
        from smartflash.sim.calibration_truth import led_errors

        quality["led_calibration"] = led_errors(json.loads(Path(calibration).read_text()),
                                                json.loads(truth.read_text()))
    atomic_write_json(out / "quality.json", quality)
    print(f"normal error:   mean {quality['mean_deg']:.2f} deg, median "
          f"{quality['median_deg']:.2f} deg over {quality['pixels']} object pixels "
          f"({out / 'quality.json'})")


def _terminal_display(world, out: Path) -> Callable[[], None] | None:
    """On a terminal: the OLED drawn live at its top (sim/terminal.py), the log below it and
    in OUT/run.log; returns what gives the terminal and the log back. None when standard
    output is not a terminal."""
    if not sys.stdout.isatty():
        return None
    from smartflash.sim.terminal import TerminalOled

    screen = TerminalOled(sys.stdout)
    below = screen.handler()
    below.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    to_file = logging.FileHandler(out / "run.log", encoding="utf-8")
    to_file.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    saved = list(root.handlers)
    root.handlers[:] = [below, to_file]
    world.oled.listeners.append(screen.show)
    resized = signal.getsignal(signal.SIGWINCH)
    signal.signal(signal.SIGWINCH, lambda *_: screen.resize())   # follow the window's size

    def restore() -> None:
        signal.signal(signal.SIGWINCH, resized)
        world.oled.listeners.remove(screen.show)
        root.handlers[:] = saved
        to_file.close()
        screen.close()

    return restore


def _keyboard(world, controller, on_screen: bool = False) -> None:
    from smartflash.sim.world import perform

    if on_screen:
        log.info("%s; the log is also in run.log", KEY_HELP)
    else:
        print(KEY_HELP, file=sys.stderr)
    for key in _keys():
        if key == "q":
            return
        if key in KEYS:
            threading.Thread(target=perform, args=(world, controller, *KEYS[key]),
                             daemon=True).start()


def _keys():
    """Single key presses from a terminal (cbreak mode), else one per input character."""
    if not sys.stdin.isatty():
        for line in sys.stdin:
            yield from line.strip()
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        while True:
            yield sys.stdin.read(1)
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _summary(world, controller, gif: Path | None, seconds: float) -> None:
    solved = [s for s in controller.store.sessions() if (s / "results" / "normal.png").is_file()]
    print(f"simulated run finished in {seconds:.0f} s; appliance state: {controller.state}")
    if solved:
        print(f"results:        {solved[-1] / 'results'}")
        viewer = solved[-1] / "results" / "viewer" / "index.html"
        if viewer.is_file():
            print(f"viewer:         {viewer}  (open it in a browser)")
    calibration = controller.calibration_file()
    if calibration is not None:
        print(f"calibration:    {calibration}")
    exported = world.stick_files() / "smartflash"
    if exported.is_dir():
        print(f"on the stick:   {exported}")
        if (exported / "index.html").is_file():
            print(f"stick's index:  {exported / 'index.html'}")
    if gif is not None:
        print(f"OLED animation: {gif} ({len(world.oled.frames)} frames in "
              f"{world.oled.frames_dir})")
