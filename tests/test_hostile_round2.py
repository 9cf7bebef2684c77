"""The hostile-input suite, round 2 (issue 27): deep and mistyped documents, readers without
guards, and inputs that used to solve to nonsense with exit 0. Every case ends in a correct
result or one line naming the input and the problem with a non-zero exit, no traceback, no
hang; the reader cases together stay under 200 MB of memory growth (a fresh interpreter)."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_photometry_scenes import render, ring_lights, sphere, write_folder

from smartflash.cli import main
from smartflash.core.session import SessionStore

DEEP = 100_000
LIGHTS = ring_lights(8, 45.0)


@dataclass(frozen=True)
class Case:
    """`setup(tmp)` prepares the inputs and returns the argv; `expect` must be in the one
    error line (argparse's usage lines above it aside); `code` the exit status (0: it must
    solve)."""

    setup: Callable[[Path], list[str]]
    expect: str
    code: int = 1


def _file(path: Path, data: bytes | str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


def _plain(tmp: Path, kind: str = "jpg", size: int = 32, lights: np.ndarray = LIGHTS) -> Path:
    normal, inside, _ = sphere(size)
    return write_folder(tmp / "cap", render(normal, inside, LIGHTS), lights, kind)


def _session(tmp: Path) -> Path:
    plain = _plain(tmp)
    s = SessionStore(tmp / "data").create()
    for k in range(8):
        s.add_image(f"{k}.jpg", (plain / f"{k}.JPG").read_bytes(), k)
    (s.path / "lights.txt").write_text((plain / "lights.txt").read_text())
    s.mark_complete()
    return s.path


def _edit(folder: Path, change: Callable[[dict], object]) -> None:
    data = json.loads((folder / "session.json").read_text())
    change(data)
    (folder / "session.json").write_text(json.dumps(data))


def _solve(folder_of: Callable[[Path], Path], change: Callable[[Path], object] = lambda f: None,
           *extra: str) -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        folder = folder_of(tmp)
        change(folder)
        return ["solve", str(folder), "--out", str(tmp / "out"),
                *(a.format(tmp=tmp, dir=folder) for a in extra)]
    return setup


def _argv(*argv: str, before: Callable[[Path], object] = lambda t: None
          ) -> Callable[[Path], list[str]]:
    def setup(tmp: Path) -> list[str]:
        before(tmp)
        return [a.format(tmp=tmp) for a in argv]
    return setup


def _lights(folder: Path, rows: np.ndarray | list) -> None:
    np.savetxt(folder / "lights.txt", np.asarray(rows, dtype=float))


def _lying_jpeg(width: int = 15000, height: int = 15000) -> bytes:
    """A 16x16 JPEG whose frame header claims width x height (225 MP by default)."""
    data = bytearray(cv2.imencode(".jpg", np.full((16, 16, 3), 128, np.uint8))[1].tobytes())
    at = data.index(b"\xff\xc0")
    data[at + 5:at + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def _scrambled_jpeg() -> bytes:
    image = (np.random.default_rng(1).random((64, 64, 3)) * 255).astype(np.uint8)
    data = bytearray(cv2.imencode(".jpg", image)[1].tobytes())
    start = data.index(b"\xff\xda") + 40
    data[start:start + 60] = np.random.default_rng(3).integers(0, 255, 60, np.uint8).tobytes()
    return bytes(data)


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _with_xmp(path: Path, size: int = 9_000_000) -> None:
    """A valid PNG with an iTXt XMP packet of `size` bytes after its IHDR."""
    data = path.read_bytes()
    xmp = _png_chunk(b"iTXt", b"XML:com.adobe.xmp\x00\x00\x00\x00\x00" + b" " * size)
    path.write_bytes(data[:33] + xmp + data[33:])


def _bad_crc_png(path: Path) -> None:
    """libpng's own error (an IDAT CRC), which it prints to stderr beside OpenCV's."""
    data = bytearray(path.read_bytes())
    at = data.index(b"IDAT")
    data[at + 6] ^= 0xFF
    path.write_bytes(bytes(data))


def _bracket(tmp: Path, frame: bytes | None = None, index: str | None = None) -> Path:
    folder = tmp / "bracket"
    folder.mkdir(parents=True, exist_ok=True)
    frames = []
    for k in range(4):
        name = f"{k}.jpg"
        level = np.full((16, 16, 3), 30 + 50 * k, np.uint8)
        _file(folder / name, frame if frame is not None and k == 2
              else cv2.imencode(".jpg", level)[1].tobytes())
        frames.append({"file": name, "shutter_s": 1 / 2 ** (6 - k)})
    _file(folder / "bracket.json", index if index is not None else json.dumps(
        {"frames": frames}))
    return folder


def _deep_json() -> str:
    return "[" * DEEP + "]" * DEEP


def _result(tmp: Path, meta: dict | str) -> Path:
    folder = tmp / "s"
    _file(folder / "results" / "result.json", meta if isinstance(meta, str)
          else json.dumps(meta))
    return folder


def _replace_image(folder: Path) -> None:
    """The capture's 4.jpg replaced by another (valid) JPEG, its record named './4.jpg'."""
    _edit(folder, lambda m: m["images"][4].update(file="./4.jpg"))
    (folder / "4.jpg").write_bytes((folder / "5.jpg").read_bytes())


def _planar_lp(folder: Path, tmp: Path, names: list[str]) -> None:
    lines = [str(len(names))] + [f"{n} {x} {y} {z}" for n, (x, y, z) in zip(names, LIGHTS,
                                                                             strict=False)]
    _file(folder / "lights.lp", "\n".join(lines) + "\n")


DOCUMENTS = {
    "solve: manifest 100,000 deep": Case(_solve(_session, lambda f: _file(
        f / "session.json", _deep_json())), "session.json: manifest nests more than"),
    "solve: manifest file name with a NUL": Case(_solve(_session, lambda f: _edit(
        f, lambda m: m["images"][0].update(file="0.jpg\x00.png"))),
        "images[0].file holds a NUL character"),
    "solve: manifest sha256 null": Case(_solve(_session, lambda f: _edit(
        f, lambda m: m["images"][1].update(sha256=None))), "images[1].sha256 must be a string"),
    "solve: manifest sha256 a number": Case(_solve(_session, lambda f: _edit(
        f, lambda m: m["images"][2].update(sha256=12345))), "images[2].sha256 must be a string"),
    "solve: manifest sha256 missing beside others": Case(_solve(_session, lambda f: _edit(
        f, lambda m: m["images"][3].pop("sha256"))), "images[3].sha256 is missing"),
    "solve: record ./4.jpg replaced": Case(_solve(_session, _replace_image),
                                           "4.jpg: sha256 does not match"),
    "solve: one file for two frames": Case(_solve(_session, lambda f: _edit(
        f, lambda m: m["images"][5].update(file="./4.jpg", sha256=m["images"][4]["sha256"]))),
        "name one file for two frames"),
    "solve: --calibration 100,000 deep": Case(_solve(
        _plain, lambda f: _file(f / "cal.json", _deep_json()), "--calibration",
        "{dir}/cal.json"), "cal.json: calibration file nests more than"),
    "solve: --calibration response of strings": Case(_solve(
        _plain, lambda f: _file(f / "cal.json", json.dumps(
            {"response": {n: ["x"] * 256 for n in ("luma", "blue", "green", "red")}})),
        "--calibration", "{dir}/cal.json"),
        "cal.json: response.luma[0] must be a number"),
    "calibrate lights: --intrinsics 100,000 deep": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-1", "--intrinsics", "{tmp}/i.json", "--out",
        "{tmp}/c.json", before=lambda t: _file(t / "i.json", "{\"K\": " + _deep_json() + "}")),
        "i.json: intrinsics file nests more than"),
    "calibrate lights: --intrinsics K of strings": Case(_argv(
        "calibrate", "lights", "{tmp}/pose-1", "--intrinsics", "{tmp}/i.json", "--out",
        "{tmp}/c.json", before=lambda t: _file(t / "i.json", '{"K": [["a", 0, 0], [0, 1, 0], '
                                                            '[0, 0, 1]]}')),
        "i.json: K[0][0] must be a number"),
    "config --check: TOML arrays 100,000 deep": Case(_argv(
        "config", "--check", "{tmp}/c.toml",
        before=lambda t: _file(t / "c.toml", "x = " + "[" * DEEP + "]" * DEEP)),
        "c.toml: config file nests more than", 2),
    "config --check: a dotted key 100,000 deep": Case(_argv(
        "config", "--check", "{tmp}/c.toml",
        before=lambda t: _file(t / "c.toml", "a" + ".a" * DEEP + " = 1\n")),
        "c.toml: config file nests more than", 2),
    "config --check: shutter 1/0": Case(_argv(
        "config", "--check", "{tmp}/c.toml",
        before=lambda t: _file(t / "c.toml", '[camera]\nshutter_speed = "1/0"\n')),
        "camera.shutter_speed = '1/0' is not an exposure time", 2),
    "config --check: a one-LED rig": Case(_argv(
        "config", "--check", "{tmp}/c.toml",
        before=lambda t: _file(t / "c.toml", "[leds]\npins = [17]\n")),
        "leds.pins lists 1 LED(s)", 2),
    "report: result.json with a string width": Case(_argv(
        "report", "{tmp}/s", before=lambda t: _result(t, {"method": "ls", "width": "wide",
                                                          "height": 4})),
        "result.json: width must be a whole number, got 'wide'"),
    "report: result.json 100,000 deep": Case(_argv(
        "report", "{tmp}/s", before=lambda t: _result(t, _deep_json())),
        "result.json: result file nests more than"),
    "report: result.json lights of text": Case(_argv(
        "report", "{tmp}/s", before=lambda t: _result(t, {"method": "ls", "width": 4,
                                                          "height": 4, "lights": "up"})),
        "result.json: lights must be a list"),
    "exposure: --distance nan": Case(_argv("exposure", "--distance", "nan"),
                                     "'nan' is not a finite number", 2),
    "exposure: --distance 1e308": Case(_argv("exposure", "--distance", "1e308"),
                                       "'1e308' is above", 2),
    "batch: --memory-limit lots": Case(_argv("batch", "{tmp}", "--memory-limit", "lots"),
                                       "--memory-limit 'lots' is not a size", 2),
}

READERS = {
    "calibrate response: bracket.json is /dev/zero": Case(_argv(
        "calibrate", "response", "{tmp}/bracket", "--out", "{tmp}/r.json",
        before=lambda t: (_bracket(t), (t / "bracket" / "bracket.json").unlink(),
                          (t / "bracket" / "bracket.json").symlink_to("/dev/zero"))),
        "bracket.json: bracket index is not a regular file (a character device)"),
    "calibrate response: bracket.json is a FIFO": Case(_argv(
        "calibrate", "response", "{tmp}/bracket", "--out", "{tmp}/r.json",
        before=lambda t: (_bracket(t), (t / "bracket" / "bracket.json").unlink(),
                          os.mkfifo(t / "bracket" / "bracket.json"))),
        "bracket.json: bracket index is not a regular file (a FIFO)"),
    "calibrate response: bracket.json 100,000 deep": Case(_argv(
        "calibrate", "response", "{tmp}/bracket", "--out", "{tmp}/r.json",
        before=lambda t: _bracket(t, index='{"frames": ' + _deep_json() + "}")),
        "bracket.json: bracket index nests more than"),
    "calibrate response: shutter_s a string": Case(_argv(
        "calibrate", "response", "{tmp}/bracket", "--out", "{tmp}/r.json",
        before=lambda t: _bracket(t, index='{"frames": [{"file": "0.jpg", "shutter_s": '
                                           '"fast"}]}')),
        "bracket.json: frames[0].shutter_s must be a number"),
    "calibrate response: a frame claiming 225 MP": Case(_argv(
        "calibrate", "response", "{tmp}/bracket", "--out", "{tmp}/r.json",
        before=lambda t: _bracket(t, _lying_jpeg())), "header states 15000x15000 = 225 MP"),
    "calibrate response: a frame with corrupt scan data": Case(_argv(
        "calibrate", "response", "{tmp}/bracket", "--out", "{tmp}/r.json",
        before=lambda t: _bracket(t, _scrambled_jpeg())), "2.jpg: corrupt JPEG data"),
    "solve: a PNG whose IDAT fails its CRC": Case(_solve(
        lambda t: _plain(t, "png16"), lambda f: _bad_crc_png(f / "3.png")),
        "3.png: corrupt or unreadable image"),
    "solve: .lp names a link out of the folder": Case(_solve(
        _plain, lambda f: (_file(f.parent / "elsewhere.jpg", (f / "0.JPG").read_bytes()),
                           (f / "link.jpg").symlink_to(f.parent / "elsewhere.jpg"),
                           _planar_lp(f, f.parent, ["link.jpg", *(f"{k}.JPG" for k in
                                                                  range(1, 8))])),
        "--lights", "{dir}/lights.lp"), "'link.jpg' leads outside"),
    "solve: .lp names one image twice": Case(_solve(
        _plain, lambda f: _planar_lp(f, f.parent, ["0.JPG", "1.JPG", "2.JPG", "2.JPG",
                                                   "4.JPG", "5.JPG", "6.JPG", "7.JPG"]),
        "--lights", "{dir}/lights.lp"), "entries 3 and 4 name the same image 2.JPG"),
}

SANITY = {
    "solve: a light row listed twice": Case(_solve(
        _plain, lambda f: _lights(f, np.vstack([LIGHTS[:3], LIGHTS[2:3], LIGHTS[4:]]))),
        "lights 2 and 3 have the same direction"),
    "solve: every light below the surface": Case(_solve(
        _plain, lambda f: _lights(f, LIGHTS * [1, 1, -1])),
        "every light is at or below the surface"),
    "solve: a light that overflows to infinity": Case(_solve(
        _plain, lambda f: (f / "lights.txt").write_text(
            "\n".join(" ".join(map(str, r)) for r in LIGHTS[:7]) + "\n1e400 0 1\n")),
        "light 7 is not finite"),
    "solve: capture config of the wrong shape": Case(_solve(
        _session, lambda f: _edit(f, lambda m: m.update(capture={"mode": "fast"},
                                                        config={"leds": [1, 2]}))),
        "", 0),
    "solve: every frame blown out": Case(_solve(
        _plain, lambda f: [cv2.imwrite(str(f / f"{k}.JPG"), np.full((32, 32, 3), 255,
                                                                     np.uint8))
                           for k in range(8)], "--mask", "{tmp}/m.png"),
        "every frame is clipped or too dark"),
    "solve: 1x1 images": Case(_solve(lambda t: write_folder(
        t / "cap", [np.full((1, 1), 0.5)] * 8, LIGHTS, "png16")), "the images are 1x1 pixels"),
    "solve: one-row images": Case(_solve(lambda t: write_folder(
        t / "cap", [np.full((1, 40), 0.5)] * 8, LIGHTS, "png16")), "the images are 40x1"),
    "solve: --preview 8 of 16 px images": Case(_solve(
        lambda t: _plain(t, size=16), lambda f: None, "--preview-scale", "8"),
        "the images are 2x2 pixels as decoded"),
    "solve: session LEDs that its capture mode does not fire": Case(_solve(
        _session, lambda f: _edit(f, lambda m: m.update(
            capture={"mode": "fast", "leds": [0, 2, 4, 6]}))),
        "capture.leds says [0, 2, 4, 6] were fired"),
    "solve: a full capture on 8 LEDs with 4 images": Case(_solve(
        _session, lambda f: (_edit(f, lambda m: m.update(
            capture={"mode": "full"}, config={"leds": {"pins": list(range(20, 28))}},
            images=m["images"][:4])), _lights(f, LIGHTS[:4]))),
        "a 'full' capture on 8 LEDs fires LEDs [0, 1, 2, 3, 4, 5, 6, 7]"),
    "solve: an incomplete full capture solves from the LEDs it has": Case(_solve(
        _session, lambda f: (_edit(f, lambda m: m.update(
            status="incomplete", capture={"mode": "full", "leds": list(range(8))},
            config={"leds": {"pins": list(range(20, 28))}}, images=m["images"][:6])),
            _lights(f, LIGHTS[:6]))), "", 0),
    "solve: under 1 % of the mask solved": Case(_solve(
        lambda t: write_folder(t / "cap", [np.where(np.arange(32)[None, :] % 4 == k % 4,
                                                    0.4, 0.0) * np.ones((32, 1))
                                           for k in range(8)], LIGHTS, "png16"),
        lambda f: None, "--mask", "{tmp}/m.png"), "solved 0 of the mask's 1024 pixels"),
}

CASES = {**DOCUMENTS, **READERS, **SANITY}


@pytest.fixture
def full_mask(tmp_path):
    cv2.imwrite(str(tmp_path / "m.png"), np.full((32, 32), 255, np.uint8))


def _error_lines(err: str) -> list[str]:
    """stderr without argparse's usage lines (a usage error is the line after them)."""
    lines = [line for line in err.splitlines() if line.strip()]
    if lines and lines[0].startswith("usage:"):
        lines = [line for line in lines if not line.startswith((" ", "usage:"))]
    return lines


@pytest.mark.parametrize("name", list(CASES))
def test_hostile_round2(tmp_path, capsys, full_mask, name):
    case = CASES[name]
    argv = case.setup(tmp_path)
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()
              and not p.is_symlink()}
    try:
        code = main(argv)
    except SystemExit as stop:   # argparse's usage errors
        code = stop.code
    out, err = capsys.readouterr()
    assert code == case.code, (name, code, err)
    assert "Traceback" not in out + err, err
    if case.code:
        lines = _error_lines(err)
        assert len(lines) == 1, (name, lines)
        assert case.expect in lines[0], (name, lines[0])
    after = {p: p.stat().st_mtime_ns for p in before if p.exists()}
    assert after == before, name                       # nothing lost or rewritten


# -- inputs that must solve, and solve right --------------------------------------------
def _mean_error_deg(folder: Path, normal: np.ndarray, inside: np.ndarray) -> float:
    solved = np.load(folder / "normal.npy")
    dots = np.clip(np.sum(solved * normal, axis=2)[inside], -1, 1)
    return float(np.degrees(np.arccos(dots)).mean())


def test_a_light_of_huge_numbers_keeps_its_direction(tmp_path, capsys):
    folder = _plain(tmp_path, "png16")
    rows = LIGHTS.copy()
    rows[1] = rows[1] * 1e200                          # its length overflows a float
    _lights(folder, rows)
    assert main(["solve", str(folder), "--out", str(tmp_path / "o")]) == 0
    meta = json.loads((tmp_path / "o" / "result.json").read_text())
    assert np.allclose(meta["lights"][1], LIGHTS[1], atol=1e-6)
    normal, inside, _ = sphere(32)
    inner = inside & (np.hypot(*np.mgrid[-15.5:16.5, -15.5:16.5]) < 10)
    assert _mean_error_deg(tmp_path / "o", normal, inner) < 1.0


def test_planar_16_bit_tiff_reads_as_interleaved(tmp_path, capsys):
    tifffile = pytest.importorskip("tifffile")
    normal, inside, _ = sphere(32)
    images = render(normal, inside, LIGHTS, albedo=0.6)
    folders = {}
    for planar in ("separate", "contig"):
        folder = tmp_path / planar
        folder.mkdir()
        for k, img in enumerate(images):
            rgb = np.round(np.clip(img, 0, 1) * 65535).astype(np.uint16)
            rgb = np.stack([rgb, (rgb * 0.8).astype(np.uint16), (rgb * 0.6).astype(np.uint16)])
            tifffile.imwrite(folder / f"{k}.tif", rgb if planar == "separate"
                             else np.moveaxis(rgb, 0, 2), photometric="rgb",
                             planarconfig=planar)
        _lights(folder, LIGHTS)
        assert main(["solve", str(folder), "--out", str(folder / "o")]) == 0
        folders[planar] = folder / "o"
    inner = inside & (np.hypot(*np.mgrid[-15.5:16.5, -15.5:16.5]) < 10)
    assert _mean_error_deg(folders["separate"], normal, inner) < 1.0
    assert np.array_equal(np.load(folders["separate"] / "normal.npy"),
                          np.load(folders["contig"] / "normal.npy"))


def test_a_png_with_9_mb_of_xmp_solves(tmp_path, capsys):
    folder = _plain(tmp_path, "png16")
    _with_xmp(folder / "2.png")
    assert main(["solve", str(folder), "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "WARN" not in err and "corrupt" not in err


def test_a_file_named_0_7_is_not_image_7(tmp_path, capsys):
    folder = _plain(tmp_path)
    (folder / "0_7.jpg").write_bytes((folder / "0.JPG").read_bytes())
    (folder / "\u0667.jpg").write_bytes((folder / "0.JPG").read_bytes())   # Arabic-Indic 7
    assert main(["solve", str(folder), "--out", str(tmp_path / "o")]) == 0
    meta = json.loads((tmp_path / "o" / "result.json").read_text())
    assert meta["images"] == [f"{k}.JPG" for k in range(8)]


def test_fast_mode_leds_solve_and_warnings_are_recorded(tmp_path, capsys):
    """A fast capture's LEDs 0, 2, 4, 6 of 8 are normal; a light below the surface is a
    warning in result.json and on stderr, not an error."""
    session = _session(tmp_path)
    rows = LIGHTS.copy()
    rows[6] = [0.7, -0.7, -0.1]
    _lights(session, rows[[0, 2, 4, 6]])
    _edit(session, lambda m: (m.update(capture={"mode": "fast", "leds": [0, 2, 4, 6]},
                                       config={"leds": {"pins": list(range(20, 28))}}),
                              m.update(images=[r for r in m["images"] if r["led"] % 2 == 0])))
    assert main(["solve", str(session), "--out", str(tmp_path / "o")]) == 0
    meta = json.loads((tmp_path / "o" / "result.json").read_text())
    assert meta["leds"] == [0, 2, 4, 6]
    assert [w["code"] for w in meta["warnings"]] == ["lights_below_surface"]
    assert "light(s) 3 at or below the surface" in capsys.readouterr().err


def test_batch_reports_a_deep_manifest_and_goes_on(tmp_path, capsys):
    pytest.importorskip("distributed")
    good = _session(tmp_path)
    bad = SessionStore(tmp_path / "data").create()
    _file(bad.path / "session.json", _deep_json())
    code = main(["batch", str(tmp_path / "data"), "--workers", "1", "--out",
                 str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "Traceback" not in err
    failed = [line for line in err.splitlines() if ": failed: " in line]
    assert len(failed) == 1 and bad.path.name in failed[0] and "nests more than" in failed[0]
    report = json.loads(next((tmp_path / "out").glob("*.json")).read_text())
    rows = {Path(r["session"]).name: r["status"] for r in report["sessions"]}
    assert rows[good.name] == "solved" and rows[bad.path.name] == "failed"


# -- memory: the reader cases in a fresh interpreter ----------------------------------
MEMORY_SCRIPT = r"""
import resource, sys, json
sys.path.insert(0, sys.argv[1])
import test_hostile_round2 as t
from pathlib import Path
from smartflash.cli import main
import io, contextlib
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
growth = {}
for k, name in enumerate(sys.argv[3:]):
    tmp = Path(sys.argv[2]) / str(k)
    tmp.mkdir()
    argv = t.CASES[name].setup(tmp)
    with contextlib.redirect_stderr(io.StringIO()):
        code = main(argv)
    growth[name] = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024
print(json.dumps(growth))
"""


def test_hostile_readers_stay_under_200_mb(tmp_path):
    names = [n for n in CASES if "deep" in n or "225 MP" in n or "/dev/zero" in n
             or "FIFO" in n or "CRC" in n or "corrupt scan" in n]
    assert len(names) >= 10
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT, str(Path(__file__).parent),
                           str(tmp_path), *names], capture_output=True, text=True,
                          timeout=120, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    growth = json.loads(done.stdout.strip().splitlines()[-1])
    assert set(growth) == set(names)
    worst = max(growth.values())
    print(f"peak memory growth over {len(names)} hostile reader cases: {worst:.0f} MB")
    assert worst < 200, growth


def test_case_count():
    """The suite's size, for the issue's report: the table cases and the tests beside them."""
    others = [name for name in globals() if name.startswith("test_")
              and name not in ("test_hostile_round2", "test_case_count")]
    print(f"round-2 hostile cases: {len(CASES) + len(others)} (documents {len(DOCUMENTS)}, "
          f"readers {len(READERS)}, sanity {len(SANITY)}, others {len(others)})")
    assert len(CASES) >= 40 and len(others) >= 10


def test_a_jpeg_with_a_block_aligned_shift_is_warned_about_in_a_plain_folder(tmp_path,
                                                                             capsys):
    """The trace a damaged DC difference leaves (every later block brighter, from a block
    boundary on) warns in a plain folder, which has no checksums; the clean folder does not."""
    folder = _plain(tmp_path)
    assert main(["solve", str(folder), "--out", str(tmp_path / "clean")]) == 0
    assert json.loads((tmp_path / "clean" / "result.json").read_text())["warnings"] == []
    image = cv2.imread(str(folder / "3.JPG"))
    image[16:] = np.clip(image[16:].astype(int) + 40, 0, 255).astype(np.uint8)
    cv2.imwrite(str(folder / "3.JPG"), image, [cv2.IMWRITE_JPEG_QUALITY, 97])
    capsys.readouterr()
    assert main(["solve", str(folder), "--out", str(tmp_path / "o")]) == 0
    warnings = json.loads((tmp_path / "o" / "result.json").read_text())["warnings"]
    assert [w["code"] for w in warnings] == ["jpeg_may_be_damaged"]
    assert "3.JPG" in warnings[0]["message"]
    assert "may be damaged" in capsys.readouterr().err


# -- wrong types anywhere: one explained error, never another exception -----------------
HOSTILE_VALUES = [None, "x", "", "\x00", 1e308, -1, 2**70, True, [], {}, [[[[1]]]], "a" * 5000]


def _mutations(data: object, path: tuple = ()) -> list[tuple]:
    """Every key path of a JSON value (objects and the first item of lists)."""
    paths = [path] if path else []
    if isinstance(data, dict):
        for key, value in data.items():
            paths += _mutations(value, (*path, key))
    elif isinstance(data, list) and data:
        paths += _mutations(data[0], (*path, 0))
    return paths


def _set(data: object, path: tuple, value: object) -> object:
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


def test_any_mistyped_manifest_value_is_one_explained_error(tmp_path):
    from smartflash.pipeline.photometry.dataset import read_folder
    from smartflash.pipeline.photometry.errors import SolveInputError
    from smartflash.pipeline.photometry.sanity import check_session_leds

    session = _session(tmp_path)
    _edit(session, lambda m: m.update(capture={"mode": "full", "leds": list(range(8))},
                                      config={"leds": {"pins": list(range(20, 28))}}))
    original = json.loads((session / "session.json").read_text())
    rng = np.random.default_rng(5)
    paths = _mutations(original)
    outcomes = {"refused": 0, "read": 0}
    for path in paths:
        for value in rng.choice(np.array(HOSTILE_VALUES, dtype=object), 3, replace=False):
            data = _set(json.loads(json.dumps(original)), path, value)
            (session / "session.json").write_text(json.dumps(data))
            try:
                inputs = read_folder(session)
                check_session_leds(inputs.manifest, inputs.leds, str(session))
                outcomes["read"] += 1
            except SolveInputError as err:
                assert "\n" not in str(err) and str(session) in str(err), (path, value, err)
                outcomes["refused"] += 1
    print(f"{len(paths)} manifest keys x 3 hostile values: {outcomes}")
    assert outcomes["refused"] > outcomes["read"] > 0


def test_any_mistyped_result_value_is_read_or_refused(tmp_path):
    from smartflash.pipeline.photometry.result_doc import read_result
    from smartflash.pipeline.viewer.collection import Entry, collection_html
    from smartflash.pipeline.viewer.reduced import ViewerError

    folder = _plain(tmp_path)
    assert main(["solve", str(folder), "--out", str(tmp_path / "o")]) == 0
    path = tmp_path / "o" / "result.json"
    original = json.loads(path.read_text())
    rng = np.random.default_rng(6)
    refused = 0
    for key_path in _mutations(original):
        for value in rng.choice(np.array(HOSTILE_VALUES, dtype=object), 2, replace=False):
            path.write_text(json.dumps(_set(json.loads(json.dumps(original)), key_path, value)))
            try:
                meta = read_result(path, ViewerError)
            except ViewerError as err:
                assert "\n" not in str(err) and "result.json: " in str(err)
                refused += 1
                continue
            collection_html([Entry("s", "", "", meta, False, False)])   # a stick's page
    assert refused > 0


def test_opencv_decodes_keep_the_codecs_lines_out_of_stderr(tmp_path, capfd, monkeypatch):
    """Without TurboJPEG, OpenCV decodes: libjpeg's warning is judged from fd 2 (captured
    there, not printed), and another thread's own stderr line still comes through."""
    import threading

    from smartflash.pipeline.photometry import load
    from smartflash.pipeline.photometry.errors import SolveInputError

    monkeypatch.setattr(load, "turbo_decoder", lambda: None)
    bad = _file(tmp_path / "bad.jpg", _scrambled_jpeg())
    good = _file(tmp_path / "good.jpg", cv2.imencode(".jpg", np.full((64, 64, 3), 90,
                                                                      np.uint8))[1].tobytes())
    with pytest.raises(SolveInputError, match="bad.jpg: corrupt JPEG data"):
        load.decode_image(bad)
    assert load.decode_image(good).grey.shape == (64, 64)
    other = threading.Thread(target=lambda: os.write(2, b"a line of our own\n"))
    from smartflash.pipeline.image_read import codec_messages
    with codec_messages() as lines:
        other.start()
        other.join()
        os.write(2, b"libpng warning: iCCP: known incorrect sRGB profile\n")
    assert lines == ["libpng warning: iCCP: known incorrect sRGB profile"]
    err = capfd.readouterr().err
    assert err == "a line of our own\n", err


def test_a_truncated_raw_is_one_line_with_libraws_own_words(tmp_path, capfd):
    """LibRaw prints "<file>: Unexpected end of file" on stderr and raises its own IOError: the
    solve says it in one line naming the file, LibRaw's words inside it."""
    from smartflash.sim.dng import RawFormat, write_dng

    folder = _plain(tmp_path)
    rng = np.random.default_rng(0)
    for k in range(8):
        (folder / f"{k}.JPG").unlink()
        data = write_dng((rng.random((32, 32)) * 3000 + 200).astype(np.uint16), RawFormat())
        (folder / f"{k}.dng").write_bytes(data[:len(data) // 2] if k == 3 else data)
    assert main(["solve", str(folder), "--out", str(tmp_path / "out")]) == 1
    out, err = capfd.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, lines
    assert "3.dng" in lines[0] and "Unexpected end of file" in lines[0], lines
