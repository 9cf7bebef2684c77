"""Fork server for the crash-consistency test (test_crash_consistency.py).

Run as `python crash_worker.py DATA STICK KILLS SEED`: imports the appliance code once, then
for each kill point forks a child that captures, solves and exports on the real code paths
(MockFactory pins, the twin's camera, a folder as the stick), SIGKILLs it after a random delay,
and checks everything on the SD card and the stick. Each kill prints one JSON line:
{"kill": k, "phase": ..., "delay_s": ..., "problems": [...], "sessions": n, ...}.
Forking keeps a kill point to a fraction of a second instead of a fresh interpreter's start.
`python crash_worker.py DATA STICK --mid-copy` kills an export in the middle of a file on
purpose (mid_copy): random kill points land there only by chance.
"""

from __future__ import annotations

import json
import os
import random
import signal
import sys
import time
from pathlib import Path

import cv2

cv2.setNumThreads(1)  # no OpenCV pool threads to inherit across fork()

from gpiozero.pins.mock import MockFactory  # noqa: E402

from smartflash.appliance.export import Exporter, Mount  # noqa: E402
from smartflash.appliance.solving import SessionSolver  # noqa: E402
from smartflash.core.config import load_config  # noqa: E402
from smartflash.core.session import (  # noqa: E402
    MANIFEST,
    SessionError,
    SessionStore,
    read_manifest,
    verify_session,
)
from smartflash.rig.assembly import build_ring, cycle_settings  # noqa: E402
from smartflash.rig.capture import run_capture_cycle  # noqa: E402
from smartflash.sim.camera import build_simulated_camera, mock_led_levels  # noqa: E402

PHASES = ("capture", "solve", "export")
SIZE = (96, 64)


def _capture(config, store: SessionStore) -> None:
    factory = MockFactory()
    camera = build_simulated_camera(config, mock_led_levels(factory, config.leds),
                                    scene="sphere", size=SIZE)
    ring = build_ring(config, factory)
    try:
        camera.open()
        session = store.create(info={"camera": camera.summary()})
        ring.arm()
        run_capture_cycle(ring, camera, session, cycle_settings(config))
    finally:
        ring.close()


def _solve(config, store: SessionStore) -> None:
    import threading

    solver = SessionSolver("ls", 1, config.rig, lambda: None)
    for folder in reversed(store.sessions()):
        manifest = read_manifest(folder)
        if manifest.get("status") == "complete":
            count = len({r["led"] for r in manifest["images"] if r.get("led") is not None})
            solver.solve(folder, count, lambda f, m: None, threading.Event(), lambda s: None)
            return


def _export(store: SessionStore, stick: Path) -> None:
    Exporter(chunk_bytes=512).run(store.sessions(), Mount(stick, "vfat", "/dev/sdz1"))


def work(config, data: Path, stick: Path, first: str, rng: random.Random) -> None:
    """The child: starting with `first`, capture, solve and export over and over."""
    store = SessionStore(data)
    order = list(PHASES[PHASES.index(first):] + PHASES[:PHASES.index(first)])
    while True:
        for phase in order:
            {"capture": lambda: _capture(config, store), "solve": lambda: _solve(config, store),
             "export": lambda: _export(store, stick)}[phase]()


def _complete_jpeg(path: Path) -> bool:
    tail = path.read_bytes()[-65536:].rstrip(b"\0").rstrip(b"\xff")
    return tail.endswith(b"\xff\xd9")


def check(data: Path, stick: Path) -> tuple[list[str], dict[str, int]]:
    """Every session complete and verifying, or incomplete with valid checksums; no file
    under a final name that is partial; every result.json with whole maps beside it; every
    file on the stick without .part equal to its original; every recorded export whole."""
    import numpy as np

    problems: list[str] = []
    counts = {"sessions": 0, "complete": 0, "incomplete": 0, "solved": 0, "exported": 0,
              "stick_files": 0, "part_files": 0}
    store = SessionStore(data)
    folders = sorted(p for p in store.folder.iterdir()) if store.folder.is_dir() else []
    for folder in folders:
        if not (folder / MANIFEST).exists():
            hidden = [p.name for p in folder.iterdir() if not p.name.startswith(".")]
            if hidden:
                problems.append(f"{folder.name}: files but no manifest: {hidden}")
            continue
        try:
            manifest = read_manifest(folder)
        except SessionError as err:
            problems.append(f"torn manifest: {err}")
            continue
        counts["sessions"] += 1
        listed = {r["file"] for r in manifest["images"]}
        bad = verify_session(folder)
        if bad:
            problems.append(f"{folder.name} ({manifest['status']}): {bad}")
        if manifest["status"] == "complete":
            counts["complete"] += 1
            frames = {(r.get("led"), r.get("frame", 0)) for r in manifest["images"]}
            if len(frames) != 9:       # ambient + 8 LEDs, each maybe as RAW and JPEG
                problems.append(f"{folder.name}: complete with {len(frames)} frames")
        else:
            counts["incomplete"] += 1
        for path in folder.iterdir():
            if path.suffix == ".jpg" and not path.name.startswith(".") and \
                    path.name not in listed and not _complete_jpeg(path):
                problems.append(f"{path}: partial file under its final name")
        result = folder / "results" / "result.json"
        if result.exists():
            try:
                meta = json.loads(result.read_text())
                maps = [n for n in ("normal.npy", "albedo.npy", "normal.png", "albedo.png")
                        if (folder / "results" / n).exists()]
                if "normal.png" not in maps or "albedo.png" not in maps:
                    problems.append(f"{result}: the maps beside it are missing ({maps})")
                for name in maps:
                    path = folder / "results" / name
                    array = (np.load(path) if name.endswith(".npy")
                             else cv2.imread(str(path), cv2.IMREAD_UNCHANGED))
                    if array is None or array.shape[:2] != (meta["height"], meta["width"]):
                        problems.append(f"{result}: {name} is not a whole "
                                        f"{meta['width']}x{meta['height']} map")
                counts["solved"] += 1
            except (OSError, ValueError, KeyError) as err:
                problems.append(f"{result}: result without whole maps ({err})")
        for record in manifest.get("exports", []):
            if record.get("verified"):
                counts["exported"] += 1
                copy = stick / record["path"]
                for image in manifest["images"]:
                    target = copy / image["file"]
                    if not target.is_file() or target.read_bytes() != \
                            (folder / image["file"]).read_bytes():
                        problems.append(f"{target}: recorded as exported, copy not whole")
    root = stick / "smartflash"
    for path in (root.rglob("*") if root.is_dir() else []):
        if not path.is_file():
            continue
        counts["stick_files"] += 1
        if path.name.endswith(".part"):
            counts["part_files"] += 1
            continue
        rel = path.relative_to(root)
        original = data / "sessions" / rel
        if rel.name == MANIFEST:
            try:
                json.loads(path.read_text())
            except ValueError:
                problems.append(f"{path}: torn manifest on the stick")
        elif original.is_file() and path.read_bytes() != original.read_bytes() and \
                not rel.parts[1:2] == ("results",):
            problems.append(f"{path}: differs from {original}")
    return problems, counts


class _StallingExporter(Exporter):
    """Signals on `pipe` and stops in the middle of the first file of several chunks: after
    its first chunk is on the stick, before its second is read."""

    def __init__(self, pipe: int) -> None:
        super().__init__(chunk_bytes=512)
        self.pipe = pipe
        self.reads: dict[Path, int] = {}

    def _read_source(self, src: int, item) -> bytes:
        count = self.reads.get(item.source, 0)
        self.reads[item.source] = count + 1
        if count == 1 and item.size > 2 * self.chunk_bytes:
            os.write(self.pipe, b"x")
            time.sleep(600)
        return super()._read_source(src, item)


def _in_child(job) -> int:
    """Run `job()` in a forked child (no threads ever start in this process); its status."""
    pid = os.fork()
    if pid == 0:
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), 2)
            job()
            os._exit(0)
        finally:
            os._exit(3)
    return os.waitpid(pid, 0)[1]


def mid_copy(config, data: Path, stick: Path) -> int:
    """A capture, an export SIGKILLed in the middle of a file, then an export that finishes;
    prints the check after the kill and after the second export, a JSON line each."""
    store = SessionStore(data)
    if _in_child(lambda: _capture(config, store)) != 0:
        raise SystemExit("the capture failed")
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:
        try:
            os.close(read_end)
            os.dup2(os.open(os.devnull, os.O_WRONLY), 2)
            _StallingExporter(write_end).run(store.sessions(), Mount(stick, "vfat", "/dev/sdz1"))
        finally:
            os._exit(3)
    os.close(write_end)
    stalled = os.read(read_end, 1) == b"x"
    os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    problems, counts = check(data, stick)
    print(json.dumps({"stalled": stalled, "killed": os.WIFSIGNALED(status),
                      "problems": problems, **counts}), flush=True)
    status = _in_child(lambda: _export(store, stick))
    problems, counts = check(data, stick)
    print(json.dumps({"exit": status, "problems": problems, **counts}), flush=True)
    return 0


def main() -> int:
    data, stick = Path(sys.argv[1]), Path(sys.argv[2])
    stick.mkdir(parents=True, exist_ok=True)
    fast = stick.parent / "crash.toml"           # no settling wait: more cycles per second
    fast.write_text("[leds]\nsettle_s = 0.001\n")
    config = load_config(fast)
    if sys.argv[3] == "--mid-copy":
        return mid_copy(config, data, stick)
    kills, seed = int(sys.argv[3]), int(sys.argv[4])
    rng = random.Random(seed)
    for kill in range(kills):
        first = PHASES[kill % 3]
        delay = rng.uniform(0.0, 1.6)
        child_seed = rng.randrange(1 << 30)
        pid = os.fork()
        if pid == 0:  # the child: work until killed
            try:
                os.dup2(os.open(os.devnull, os.O_WRONLY), 2)
                work(config, data, stick, first, random.Random(child_seed))
            finally:
                os._exit(3)
        time.sleep(delay)
        os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        problems, counts = check(data, stick)
        print(json.dumps({"kill": kill, "phase": first, "delay_s": round(delay, 3),
                          "killed": os.WIFSIGNALED(status), "problems": problems, **counts}),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
