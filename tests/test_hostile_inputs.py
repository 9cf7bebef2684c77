"""The hostile-input suite (issue 12): bad files, devices, FIFOs, lying headers, symlinks and
impossible paths handed to solve, calibrate, board, config, capture, simulate and the export.
Every case must end with a non-zero exit and one line naming the input and the problem, never
a traceback, and must not hang (FIFOs, /dev/zero) or allocate what a header claims."""

from __future__ import annotations

import json
import os
import re
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_photometry_scenes import render, ring_lights, sphere, write_folder

from smartflash.appliance.export import Exporter, ExportError, Mount
from smartflash.cli import main
from smartflash.core.session import SessionStore

READ_ONLY = Path("/sys/smartflash-test")  # sysfs refuses new files, even to root


@dataclass(frozen=True)
class Case:
    """`setup(tmp)` prepares the inputs and returns the argv; `expect` must be in the last
    stderr line."""

    setup: Callable[[Path], list[str]]
    expect: str
    regex: bool = False


def _plain(tmp: Path) -> Path:
    normal, inside, _ = sphere(32)
    lights = ring_lights(8, 45.0)
    return write_folder(tmp / "cap", render(normal, inside, lights), lights, "jpg")


def _session(tmp: Path) -> Path:
    plain = _plain(tmp)
    s = SessionStore(tmp / "data").create()
    for k in range(8):
        s.add_image(f"{k}.jpg", (plain / f"{k}.JPG").read_bytes(), k)
    (s.path / "lights.txt").write_text((plain / "lights.txt").read_text())
    s.mark_complete()
    return s.path


def _manifest(folder: Path, change: Callable[[dict], None]) -> None:
    data = json.loads((folder / "session.json").read_text())
    change(data)
    (folder / "session.json").write_text(json.dumps(data))


def _lying_jpeg(width: int = 60000, height: int = 60000) -> bytes:
    data = bytearray(cv2.imencode(".jpg", np.full((16, 16, 3), 128, np.uint8))[1].tobytes())
    at = data.index(b"\xff\xc0")
    data[at + 5:at + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def _lying_png(width: int = 60000, height: int = 60000) -> bytes:
    data = bytearray(cv2.imencode(".png", np.zeros((8, 8), np.uint8))[1].tobytes())
    data[16:24] = struct.pack(">II", width, height)
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))
    return bytes(data)


def _scrambled(path: Path) -> None:
    data = bytearray(path.read_bytes())
    start = data.index(b"\xff\xda") + 40
    rng = np.random.default_rng(3)
    data[start:start + 60] = rng.integers(0, 255, 60, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _file(path: Path, data: bytes | str = b"x") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


def _with(folder_of: Callable[[Path], Path], change: Callable[[Path], object],
          *extra: str) -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        folder = folder_of(tmp)
        change(folder)
        return ["solve", str(folder), *(a.format(tmp=tmp, dir=folder) for a in extra)]
    return setup


def _config(text: str, *argv: str) -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        path = _file(tmp / "c.toml", text)
        return [a.format(cfg=path, tmp=tmp) for a in argv]
    return setup


def _argv(*argv: str, before: Callable[[Path], object] | None = None
          ) -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        if before is not None:
            before(tmp)
        return [a.format(tmp=tmp) for a in argv]
    return setup


def _pose_dir(tmp: Path) -> Path:
    folder = tmp / "pose-1"
    _file(folder / "ambient.jpg", _lying_jpeg())
    for k in range(8):
        _file(folder / f"{k}.jpg", _lying_jpeg())
    return folder


INTRINSICS = '{"K": [[1000, 0, 16], [0, 1000, 16], [0, 0, 1]], "dist": [0, 0, 0, 0, 0]}'

SOLVE = {
    "solve: not a folder": Case(_argv("solve", "{tmp}/nope"), "nope: not a folder"),
    "solve: empty folder": Case(_argv("solve", "{tmp}", before=lambda t: None),
                                "no images named by light index"),
    "solve: no lights file": Case(_with(_plain, lambda f: (f / "lights.txt").unlink()),
                                  "no lights file"),
    "solve: --lights /dev/zero": Case(_with(_plain, lambda f: None, "--lights", "/dev/zero"),
                                      r"/dev/zero: .*not a regular file", True),
    "solve: --lights FIFO": Case(_with(_plain, lambda f: _fifo(f / "l.txt"), "--lights",
                                       "{dir}/l.txt"), r"l\.txt: .*not a regular file", True),
    "solve: --lights a folder": Case(_with(_plain, lambda f: None, "--lights", "{tmp}"),
                                     "not a regular file"),
    "solve: lights text garbage": Case(_with(_plain, lambda f: _file(f / "lights.txt", "a b c")),
                                       "lights.txt: line 1: not a number"),
    "solve: lights binary": Case(_with(_plain, lambda f: _file(f / "lights.txt", b"\xff\xfe\0")),
                                 "lights.txt: cannot read lights file"),
    "solve: lights NaN": Case(_with(_plain, lambda f: _file(f / "lights.txt",
                                                            "nan 0 1\n" * 8)), "lights.txt"),
    "solve: lights too few": Case(_with(_plain, lambda f: _file(f / "lights.txt", "0 0 1\n")),
                                  "1 lights for 8 images"),
    "solve: lights huge": Case(_with(_plain, lambda f: _file(f / "lights.txt",
                                                             "0 0 1\n" * 300_000)),
                               "more than the 1048576"),
    "solve: --mask FIFO": Case(_with(_plain, lambda f: _fifo(f / "m.png"), "--mask",
                                     "{dir}/m.png"), r"m\.png: .*not a regular file", True),
    "solve: --mask lying header": Case(_with(_plain, lambda f: _file(f / "m.png", _lying_png()),
                                             "--mask", "{dir}/m.png"), "3600 MP"),
    "solve: --mask wrong size": Case(_with(_plain, lambda f: cv2.imwrite(
        str(f / "m.png"), np.full((10, 10), 255, np.uint8)), "--mask", "{dir}/m.png"),
        "mask size 10x10 does not match"),
    "solve: --mask empty": Case(_with(_plain, lambda f: cv2.imwrite(
        str(f / "m.png"), np.zeros((32, 32), np.uint8)), "--mask", "{dir}/m.png"),
        "mask is empty"),
    "solve: --mask not an image": Case(_with(_plain, lambda f: _file(f / "m.png", "hello"),
                                             "--mask", "{dir}/m.png"),
                                       "m.png: no readable image header"),
    "solve: mask.png /dev/zero symlink": Case(_with(_plain, lambda f: (f / "mask.png")
                                                    .symlink_to("/dev/zero")),
                                              "mask.png: is not a regular file"),
    "solve: truncated JPEG": Case(_with(_plain, lambda f: _file(
        f / "2.JPG", (f / "2.JPG").read_bytes()[:600])), "2.JPG: truncated JPEG"),
    "solve: lying JPEG header": Case(_with(_plain, lambda f: _file(f / "2.JPG", _lying_jpeg())),
                                     "2.JPG: header states 60000x60000 = 3600 MP"),
    "solve: --preview lying JPEG": Case(_with(_plain, lambda f: _file(f / "0.JPG",
                                                                      _lying_jpeg()),
                                              "--preview"), "0.JPG: header states"),
    "solve: lying PNG header": Case(_with(_plain, lambda f: [(f / f"{k}.JPG").unlink()
                                                             for k in range(8)]
                                          and [_file(f / f"{k}.png", _lying_png(16000, 16000))
                                               for k in range(8)]), "256 MP, above the"),
    "solve: scrambled JPEG data": Case(_with(_plain, lambda f: _scrambled(f / "2.JPG")),
                                       "2.JPG: corrupt JPEG data"),
    "solve: empty image": Case(_with(_plain, lambda f: _file(f / "3.JPG", b"")),
                               "3.JPG: empty file"),
    "solve: image not an image": Case(_with(_plain, lambda f: _file(f / "3.JPG", "text" * 50)),
                                      "3.JPG: no readable image header"),
    "solve: image is a folder": Case(_with(_plain, lambda f: ((f / "3.JPG").unlink(),
                                                              (f / "3.jpg").mkdir())),
                                     "image for light 3 is missing"),
    "solve: images of two sizes": Case(_with(_plain, lambda f: cv2.imwrite(
        str(f / "5.JPG"), np.zeros((20, 32, 3), np.uint8))), "size 32x20 differs"),
    "solve: session.json bad JSON": Case(_with(_session, lambda f: _file(f / "session.json",
                                                                         "{oops")),
                                         "session.json: not readable JSON"),
    "solve: session.json binary": Case(_with(_session, lambda f: _file(f / "session.json",
                                                                       b"\xff\xd8\xff")),
                                       "session.json: manifest is not UTF-8"),
    "solve: session.json not an object": Case(_with(_session, lambda f: _file(
        f / "session.json", "[1, 2]")), "manifest lacks an 'images' list"),
    "solve: manifest lights_file /dev/zero": Case(_with(_session, lambda f: _manifest(
        f, lambda m: m.update(lights_file="/dev/zero"))), "must be a file name inside"),
    "solve: manifest lights_file ..": Case(_with(_session, lambda f: _manifest(
        f, lambda m: m.update(lights_file="../../etc/passwd"))), "must be a file name inside"),
    "solve: manifest mask_file FIFO": Case(_with(_session, lambda f: (
        _fifo(f / "m.png"), _manifest(f, lambda m: m.update(mask_file="m.png")))),
        "m.png: mask_file is not a regular file"),
    "solve: manifest image outside": Case(_with(_session, lambda f: _manifest(
        f, lambda m: m["images"][0].update(file="/etc/hostname"))), "must be a file name"),
    "solve: manifest image symlink out": Case(_with(_session, lambda f: (
        (f / "0.jpg").unlink(), (f / "0.jpg").symlink_to("/etc/hostname"))),
        "leads outside the session folder"),
    "solve: manifest led not a number": Case(_with(_session, lambda f: _manifest(
        f, lambda m: m["images"][0].update(led="x"))), "led must be an LED index"),
    "solve: sha256 mismatch": Case(_with(_session, lambda f: _scrambled(f / "4.jpg")),
                                   "4.jpg: sha256 does not match session.json"),
    "solve: image deleted": Case(_with(_session, lambda f: (f / "6.jpg").unlink()),
                                 "6.jpg: image file not found"),
    "solve: near without calibration": Case(_with(_plain, lambda f: None, "--method", "near"),
                                            "--method near needs --calibration"),
    "solve: --calibration /dev/zero": Case(_with(_plain, lambda f: None, "--method", "near",
                                                 "--calibration", "/dev/zero"),
                                           r"/dev/zero: .*not a regular file", True),
    "solve: --calibration bad JSON": Case(_with(_plain, lambda f: _file(f / "r.json", "{"),
                                                "--method", "near", "--calibration",
                                                "{dir}/r.json"), "r.json: not readable JSON"),
    "solve: --calibration missing": Case(_with(_plain, lambda f: None, "--method", "near",
                                               "--calibration", "{tmp}/none.json"),
                                         r"none\.json: .*(not found|No such file)", True),
    "solve: --out under a file": Case(_with(_plain, lambda f: _file(f / "afile"), "--out",
                                            "{dir}/afile/results"), "afile"),
    "solve: --out read-only": Case(_with(_plain, lambda f: None, "--out", str(READ_ONLY)),
                                   f"{READ_ONLY}: cannot write in"),  # before the work
}

CALIBRATE = {
    "calibrate intrinsics: input missing": Case(_argv(
        "calibrate", "intrinsics", "{tmp}/none", "--out", "{tmp}/i.json"),
        "none: not an image or a folder of images"),
    "calibrate intrinsics: --out a folder": Case(_argv(
        "calibrate", "intrinsics", "{tmp}", "--out", "{tmp}"), "is a folder; give a file name"),
    "calibrate intrinsics: --out under a file": Case(_argv(
        "calibrate", "intrinsics", "{tmp}", "--out", "{tmp}/f/i.json",
        before=lambda t: _file(t / "f")), "f is a file, not a folder"),
    "calibrate intrinsics: --out read-only": Case(_argv(
        "calibrate", "intrinsics", "{tmp}", "--out", f"{READ_ONLY}/i.json"), "cannot write in"),
    "calibrate intrinsics: lying headers": Case(_argv(
        "calibrate", "intrinsics", "{tmp}/pose-1", "--out", "{tmp}/i.json",
        before=_pose_dir), "header states 60000x60000"),
    "calibrate intrinsics: FIFO image": Case(_argv(
        "calibrate", "intrinsics", "{tmp}/v/a.jpg", "--out", "{tmp}/i.json",
        before=lambda t: (t / "v").mkdir() or _fifo(t / "v" / "a.jpg")),
        "not an image or a folder of images"),
    "calibrate intrinsics: bad config": Case(_config(
        "[calibration.board]\nmarker_mm = 30.0\n", "calibrate", "intrinsics", "{tmp}",
        "--out", "{tmp}/i.json", "--config", "{cfg}"), "marker_mm (30.0) must be between"),
    "calibrate lights: --intrinsics missing": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-1", "--intrinsics", "{tmp}/none.json", "--out",
        "{tmp}/c.json", before=_pose_dir), "none.json: intrinsics file not found"),
    "calibrate lights: --intrinsics /dev/zero": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-1", "--intrinsics", "/dev/zero", "--out",
        "{tmp}/c.json", before=_pose_dir), "/dev/zero: intrinsics file is not a regular file"),
    "calibrate lights: --intrinsics FIFO": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-1", "--intrinsics", "{tmp}/i.json", "--out",
        "{tmp}/c.json", before=lambda t: (_pose_dir(t), _fifo(t / "i.json"))),
        "i.json: intrinsics file is not a regular file (a FIFO)"),
    "calibrate lights: --intrinsics bad JSON": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-1", "--intrinsics", "{tmp}/i.json", "--out",
        "{tmp}/c.json", before=lambda t: (_pose_dir(t), _file(t / "i.json", "{]"))),
        "i.json: not an intrinsics file"),
    "calibrate lights: pose folder missing": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-9", "--intrinsics", "{tmp}/i.json", "--out",
        "{tmp}/c.json", before=lambda t: _file(t / "i.json", INTRINSICS)),
        "pose-9: pose folder not found"),
    "calibrate lights: lying headers": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-1", "--intrinsics", "{tmp}/i.json", "--out",
        "{tmp}/c.json", before=lambda t: (_pose_dir(t), _file(t / "i.json", INTRINSICS))),
        "header states 60000x60000"),
    "calibrate lights: --out under a file": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-1", "--intrinsics", "{tmp}/i.json", "--out",
        "{tmp}/i.json/c.json", before=lambda t: _file(t / "i.json", INTRINSICS)),
        "i.json is a file, not a folder"),
    "calibrate lights: --out read-only": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-1", "--intrinsics", "{tmp}/i.json", "--out",
        f"{READ_ONLY}/c.json", before=lambda t: _file(t / "i.json", INTRINSICS)),
        "cannot write in"),
    "calibrate lights: would replace lights.txt": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-1", "--intrinsics", "{tmp}/i.json", "--out",
        "{tmp}/out/c.json", before=lambda t: (_file(t / "i.json", INTRINSICS),
                                              _file(t / "out" / "lights.txt", "0 0 1\n"))),
        "lights.txt: exists and would be replaced; give --lights-txt"),
}

BOARD = {
    "board: --out a folder": Case(_argv("board", "--out", "{tmp}"), "is a folder"),
    "board: --out under a file": Case(_argv("board", "--out", "{tmp}/f/b.pdf",
                                            before=lambda t: _file(t / "f")),
                                      "f is a file, not a folder"),
    "board: --out read-only": Case(_argv("board", "--out", f"{READ_ONLY}/b.pdf"),
                                   "cannot write in"),
    "board: --out wrong type": Case(_argv("board", "--out", "{tmp}/b.svg"),
                                    "output must end in .pdf or .png"),
    "board: markers larger than squares": Case(_config(
        "[calibration.board]\nmarker_mm = 25.0\n", "board", "--out", "{tmp}/b.pdf",
        "--config", "{cfg}"), "marker_mm (25.0) must be between"),
    "board: unknown dictionary": Case(_config(
        "[calibration.board]\ndictionary = \"DICT_3X3_1\"\n", "board", "--out",
        "{tmp}/b.pdf", "--config", "{cfg}"), "unknown ArUco dictionary"),
    "board: window wider than the board": Case(_config(
        "[calibration.board]\nwindow_squares_x = 13\n", "board", "--out", "{tmp}/b.pdf",
        "--config", "{cfg}"), "window_squares_x = 13 must leave a border"),
}

CONFIG = {
    "config: missing file": Case(_argv("config", "--check", "{tmp}/none.toml"),
                                 "none.toml: config file not found"),
    "config: FIFO": Case(_argv("config", "--check", "{tmp}/c.toml",
                               before=lambda t: _fifo(t / "c.toml")),
                         "c.toml: config file is not a regular file (a FIFO)"),
    "config: /dev/zero": Case(_argv("config", "--check", "/dev/zero"),
                              "/dev/zero: config file is not a regular file"),
    "config: a folder": Case(_argv("config", "--check", "{tmp}"),
                             "config file is not a regular file (a folder)"),
    "config: bad TOML": Case(_config("[leds\n", "config", "--check", "{cfg}"),
                             "not valid TOML"),
    "config: binary": Case(_argv("config", "--check", "{tmp}/c.toml",
                                 before=lambda t: _file(t / "c.toml", b"\xff\xfe\x00")),
                           "config file is not UTF-8"),
    "config: unknown key": Case(_config("[leds]\npinz = [1]\n", "config", "--check", "{cfg}"),
                                "unknown key leds.pinz"),
    "config: unknown section": Case(_config("[ledz]\n", "config", "--check", "{cfg}"),
                                    "unknown section [ledz]"),
    "config: wrong type": Case(_config("[leds]\nsettle_s = \"x\"\n", "config", "--check",
                                       "{cfg}"), "leds.settle_s"),
    "config: out of range": Case(_config("[leds]\nmax_on_s = 99.0\n", "config", "--check",
                                         "{cfg}"), "leds.max_on_s = 99.0 is out of range"),
    "config: duplicate pin": Case(_config("[buttons]\nshutter_pin = 27\n", "config", "--check",
                                          "{cfg}"), "is already used by"),
    "config: I2C pin": Case(_config("[buttons]\nmode_pin = 3\n", "config", "--check",
                                    "{cfg}"), "clashes with I2C"),
    "config: settle beyond the watchdog": Case(_config(
        "[leds]\nsettle_s = 1.0\nmax_on_s = 0.2\n", "config", "--check", "{cfg}"),
        "more than leds.max_on_s = 0.2 s allows"),
    "config: dictionary too small": Case(_config(
        "[calibration.board]\nsquares_x = 21\nsquares_y = 15\ndictionary = \"DICT_4X4_50\"\n"
        "window_squares_x = 5\nwindow_squares_y = 5\n", "config", "--check", "{cfg}"),
        "need 157 markers, DICT_4X4_50 has 50"),
}

CAPTURE = {
    "capture: --out read-only": Case(_argv("capture", "--simulate", "--out", str(READ_ONLY)),
                                     "cannot write in"),
    "capture: --out under a file": Case(_argv("capture", "--simulate", "--out", "{tmp}/f/d",
                                              before=lambda t: _file(t / "f")),
                                        "f is a file, not a folder"),
    "capture: --out a file": Case(_argv("capture", "--simulate", "--out", "{tmp}/f",
                                        before=lambda t: _file(t / "f")),
                                  "exists and is not a folder"),
    "capture: bad --size": Case(_argv("capture", "--simulate", "--size", "huge"),
                                "--size 'huge' is not WIDTHxHEIGHT"),
    "capture: unknown --scene": Case(_argv("capture", "--simulate", "--scene", "moon"),
                                     "unknown scene 'moon'"),
    "capture: config FIFO": Case(_argv("capture", "--simulate", "--config", "{tmp}/c.toml",
                                       before=lambda t: _fifo(t / "c.toml")),
                                 "not a regular file (a FIFO)"),
    "run: config beyond the watchdog": Case(_config(
        "[leds]\nsettle_s = 1.0\nmax_on_s = 0.2\n", "run", "--simulate", "--config", "{cfg}",
        "--out", "{tmp}/o"), "more than leds.max_on_s"),
    "simulate render: into a session": Case(_argv(
        "simulate", "render", "--scene", "sphere", "--out", "{tmp}/s",
        before=lambda t: _file(t / "s" / "session.json", "{}")),
        "folder holds a captured session (session.json)"),
    "simulate render: over foreign images": Case(_argv(
        "simulate", "render", "--scene", "sphere", "--out", "{tmp}/s",
        before=lambda t: _file(t / "s" / "0.jpg", "x")),
        "folder holds files that no render wrote (0.jpg"),
    "simulate render: under a file": Case(_argv(
        "simulate", "render", "--scene", "sphere", "--out", "{tmp}/f/s",
        before=lambda t: _file(t / "f")), "f is a file, not a folder"),
}

CLI_CASES = {**SOLVE, **CALIBRATE, **BOARD, **CONFIG, **CAPTURE}


@pytest.mark.parametrize("name", list(CLI_CASES))
def test_hostile_command_line_input(tmp_path, capsys, name):
    case = CLI_CASES[name]
    argv = case.setup(tmp_path)
    code = main(argv)
    out, err = capsys.readouterr()
    assert code not in (0, None), (name, out, err)
    assert "Traceback" not in out + err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines, name
    found = re.search(case.expect, lines[-1]) if case.regex else case.expect in lines[-1]
    assert found, (name, lines[-1])


# -- the export: what a stick and the sessions on the card can hold ----------------------
def _sessions(tmp: Path, n: int = 2) -> list[Path]:
    store = SessionStore(tmp / "data")
    for _ in range(n):
        s = store.create()
        for k in range(3):
            s.add_image(f"{k}.jpg", os.urandom(2000), k)
        s.mark_complete()
    return store.sessions()


def _stick(tmp: Path) -> Mount:
    (tmp / "stick").mkdir(exist_ok=True)
    return Mount(tmp / "stick", "vfat", "/dev/sda1")


EXPORT_ERRORS = {
    "stick smartflash links to the SD card": (
        lambda t, s, m: (m.mount_point / "smartflash").symlink_to(s[0].parent),
        "symlinks are never followed"),
    "stick session folder links to the session": (
        lambda t, s, m: ((m.mount_point / "smartflash").mkdir(),
                         (m.mount_point / "smartflash" / s[0].name).symlink_to(s[0])),
        "symlinks are never followed"),
    "stick smartflash is a file": (
        lambda t, s, m: _file(m.mount_point / "smartflash"), "is not a folder"),
    "stick results folder is a symlink loop": (
        lambda t, s, m: ((m.mount_point / "smartflash").mkdir(),
                         (m.mount_point / "smartflash" / s[0].name).symlink_to(
                             m.mount_point / "smartflash" / s[0].name)),
        "symlinks are never followed"),
    "stick file position is a folder": (
        lambda t, s, m: (m.mount_point / "smartflash" / s[0].name / "0.jpg").mkdir(
            parents=True), "0.jpg"),
    "stick unmounted": (lambda t, s, m: os.rmdir(m.mount_point), "stick not readable"),
}


@pytest.mark.parametrize("name", list(EXPORT_ERRORS))
def test_hostile_stick(tmp_path, name):
    sessions, stick = _sessions(tmp_path), _stick(tmp_path)
    prepare, expect = EXPORT_ERRORS[name]
    prepare(tmp_path, sessions, stick)
    with pytest.raises(ExportError) as info:
        Exporter(delete_after_export=True).run(sessions, stick)
    message = str(info.value)
    assert "\n" not in message and expect in message, message
    assert all(p.exists() for p in sessions)      # nothing deleted


EXPORT_SKIPS = {
    "a flipped byte": (lambda s: _file(s / "1.jpg", os.urandom(2000)), "checksum"),
    "an image missing": (lambda s: (s / "2.jpg").unlink(), "images missing"),
    "a manifest unreadable": (lambda s: _file(s / "session.json", "{"), "unreadable manifest"),
    "a manifest that is a FIFO": (lambda s: ((s / "session.json").unlink(),
                                             _fifo(s / "session.json")),
                                  "manifest is not a regular file"),
    "an image replaced by a FIFO": (lambda s: ((s / "0.jpg").unlink(), _fifo(s / "0.jpg")),
                                    "images missing"),
}


@pytest.mark.parametrize("name", list(EXPORT_SKIPS))
def test_a_damaged_session_is_left_out_and_named(tmp_path, name):
    sessions, stick = _sessions(tmp_path), _stick(tmp_path)
    damage, expect = EXPORT_SKIPS[name]
    damage(sessions[0])
    report = Exporter(delete_after_export=True).run(sessions, stick)
    assert report.sessions == [sessions[1].name]
    assert list(report.skipped) == [sessions[0].name]
    assert expect in report.skipped[sessions[0].name] and \
        "\n" not in report.skipped[sessions[0].name]
    assert sessions[0].exists() and not sessions[1].exists()


def test_case_count():
    """The suite's size, for the issue's report."""
    total = len(CLI_CASES) + len(EXPORT_ERRORS) + len(EXPORT_SKIPS)
    groups = {"solve": len(SOLVE), "calibrate": len(CALIBRATE), "board": len(BOARD),
              "config": len(CONFIG), "capture/run/simulate": len(CAPTURE),
              "export": len(EXPORT_ERRORS) + len(EXPORT_SKIPS)}
    print(f"hostile-input cases: {total} {groups}")
    assert total >= 80 and min(groups.values()) >= 6
