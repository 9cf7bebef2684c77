"""The output rule (issue 27.1, core/outpath.py, photometry/staging.py): a command writes only
into what it owns, never deletes or replaces a file it did not write, never replaces a
special file, stages on the target's own file system and handles names of any legal length.

A property test draws output layouts (a person's files under result names, symlinks into and
out of the session and onto another file system, FIFOs, left-over staging folders, long
names, earlier results) and checks, from a byte-and-type snapshot of the whole tree, that
nothing but what the solve wrote changed; a refused solve changes nothing at all. Real
command-line runs cover solve, board, firmware and report; a tmpfs mount (where mounting is
permitted) covers `--out` at a mount point."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import stat
import subprocess
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_photometry_scenes import render, ring_lights, sphere, write_folder

from smartflash.cli import main
from smartflash.core import outpath
from smartflash.core.atomic import atomic_write_bytes
from smartflash.pipeline.photometry import staging
from smartflash.pipeline.photometry.staging import (
    RESULT_FILES,
    STAGING,
    SolveOutputError,
    open_staging,
    publish,
    staging_folder,
)

OTHER_FS = Path("/dev/shm")   # tmpfs: another file system than the test's tmp folder


def snapshot(root: Path) -> dict[str, tuple]:
    """Every entry under `root` (symlinks not followed): its type and its bytes or target."""
    seen: dict[str, tuple] = {}

    def walk(folder: Path) -> None:
        with os.scandir(folder) as entries:
            for entry in entries:
                path = Path(entry.path)
                rel = str(path.relative_to(root))
                mode = os.lstat(path).st_mode
                if stat.S_ISLNK(mode):
                    seen[rel] = ("link", os.readlink(path))
                elif stat.S_ISDIR(mode):
                    seen[rel] = ("dir",)
                    walk(path)
                elif stat.S_ISREG(mode):
                    seen[rel] = ("file", path.read_bytes())
                else:
                    seen[rel] = ("special", stat.S_IFMT(mode))

    walk(root)
    return seen


def other_fs_folder() -> Path:
    if not OTHER_FS.is_dir() or os.stat(OTHER_FS).st_dev == os.stat(tempfile.gettempdir()).st_dev:
        pytest.skip(f"{OTHER_FS} is not another file system here")
    return Path(tempfile.mkdtemp(dir=OTHER_FS, prefix="smartflash-test-"))


# -- the property test ---------------------------------------------------------------------

OUT_KINDS = ("session results", "new", "empty", "user folder", "long name", "link in",
             "link out of session", "link to other fs", "fifo", "file")
NAMES = sorted(RESULT_FILES | {"notes.txt"})

layouts = st.fixed_dictionaries({
    "out": st.sampled_from(OUT_KINDS),
    "user_files": st.lists(st.sampled_from(NAMES), max_size=4, unique=True),
    "user_link": st.booleans(),                      # a person's symlink named mesh.ply
    "user_fifo": st.booleans(),                      # a FIFO named albedo.png
    "preview": st.booleans(),                        # results/preview/keep.txt
    "leftover": st.sampled_from([None, "ours", "foreign", "link"]),
    "prior": st.sampled_from([None, "solve", "legacy"]),
    "touched": st.booleans(),                        # a person rewrote one of our files
    "staged": st.lists(st.sampled_from(sorted(RESULT_FILES - {"result.json"})), min_size=1,
                       max_size=5, unique=True),
})


def fake_solve(out: Path, session: Path, names: list[str], tag: bytes) -> dict[str, bytes]:
    """What solve_folder does around its work: open the staging, write, publish."""
    stage = open_staging(out, session)
    written = {name: tag + name.encode() for name in names}
    written["result.json"] = json.dumps({"method": "ls", "images": [],
                                         "tag": tag.decode()}).encode()
    for name, data in written.items():
        (stage / name).write_bytes(data)
    publish(out, {name: stage / name for name in written})
    return written


def build(root: Path, shared: Path, layout: dict) -> tuple[Path, Path, Path | None, dict]:
    """The session, the --out path, the folder it really is (None: not a folder) and the
    files a solve wrote there before ({name: bytes})."""
    session = root / "session"
    session.mkdir()
    (session / "0.jpg").write_bytes(b"image")
    elsewhere = root / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "mesh.ply").write_bytes(b"a person's mesh elsewhere")
    kind = layout["out"]
    real: Path | None
    if kind == "session results":
        out = real = session / "results"
    elif kind == "new":
        out = real = root / "new" / "out"
    elif kind == "long name":
        out = real = root / ("r" * 250)
    elif kind == "link in":
        real = root / "target"
        out = root / "link"
        real.mkdir()
        out.symlink_to(real)
    elif kind == "link out of session":
        real = elsewhere / "results"
        out = session / "results"
        real.mkdir()
        out.symlink_to(real)
    elif kind == "link to other fs":
        real = shared / "out"
        out = root / "usb"
        real.mkdir()
        out.symlink_to(real)
    elif kind == "fifo":
        out, real = root / "fifo", None
        os.mkfifo(out)
    elif kind == "file":
        out, real = root / "file", None
        out.write_bytes(b"a person's file")
    else:
        out = real = root / kind.replace(" ", "-")
        real.mkdir()
    ours: dict[str, bytes] = {}
    if real is None:
        return session, out, real, ours
    if layout["prior"] == "solve" and kind != "link out of session":
        ours = fake_solve(out, session, ["normal.npy", "depth.npy", "mesh.ply"], b"old ")
        if layout["touched"]:
            (real / "mesh.ply").write_bytes(b"a person's edit of the mesh, longer")
            del ours["mesh.ply"]
    elif layout["prior"] == "legacy":
        real.mkdir(parents=True, exist_ok=True)
        ours = {"result.json": json.dumps({"method": "ls", "images": ["0.jpg"]}).encode(),
                "normal.npy": b"legacy normals"}
        for name, data in ours.items():
            (real / name).write_bytes(data)
    if kind != "empty":
        for name in layout["user_files"]:
            if name not in ours and not (real / name).exists():
                real.mkdir(parents=True, exist_ok=True)
                (real / name).write_bytes(b"a person's " + name.encode())
        if layout["user_link"] and not os.path.lexists(real / "mesh.ply"):
            real.mkdir(parents=True, exist_ok=True)
            (real / "mesh.ply").symlink_to(elsewhere / "mesh.ply")
        if layout["user_fifo"] and not os.path.lexists(real / "albedo.png"):
            real.mkdir(parents=True, exist_ok=True)
            os.mkfifo(real / "albedo.png")
        if layout["preview"]:
            (real / "preview").mkdir(parents=True, exist_ok=True)
            (real / "preview" / "keep.txt").write_bytes(b"the appliance's preview")
        if layout["leftover"] is not None:
            left = real / STAGING
            real.mkdir(parents=True, exist_ok=True)
            if layout["leftover"] == "ours":
                left.mkdir()
                (left / "normal.npy").write_bytes(b"half")
            elif layout["leftover"] == "foreign":
                (left / "sub").mkdir(parents=True)
                (left / "sub" / "keep.txt").write_bytes(b"a person's folder")
            else:
                left.symlink_to(elsewhere)
    return session, out, real, ours


def _oracle(kind: str, real: Path | None, ours: dict[str, bytes],
            layout: dict) -> tuple[bool, set[str]]:
    """Independent of the rule's code: whether a solve must refuse (its output is not a
    folder, leads out of the session, or holds under a result name, or as the staging
    folder, something no solve wrote), and the names the solve may take as its own."""
    if real is None or kind == "link out of session":
        return True, set()
    if not real.is_dir():
        return False, set()
    if layout["prior"] == "legacy":
        # solved before records were kept: a folder of a solve's files only, every regular
        # file under a result name taken as the solve's (nothing else tells them apart);
        # beside anything else (a person's notes.txt), none of them is
        visible = {p.name for p in real.iterdir() if not p.name.startswith(".")}
        ours = {p.name: b"" for p in real.iterdir()
                if p.name in RESULT_FILES and stat.S_ISREG(os.lstat(p).st_mode)} \
            if visible <= RESULT_FILES | {"preview", "viewer", "formats"} else {}
    for name in RESULT_FILES:
        if os.path.lexists(real / name) and name not in ours:
            return True, set(ours)
    return (layout["leftover"] in ("foreign", "link") and os.path.lexists(real / STAGING),
            set(ours))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(layout=layouts)
def test_nothing_but_what_the_solve_wrote_changes(layout):
    with tempfile.TemporaryDirectory() as tmp:
        shared = other_fs_folder() if layout["out"] == "link to other fs" else Path(tmp) / "x"
        shared.mkdir(exist_ok=True)
        try:
            root = Path(tmp) / "t"
            root.mkdir()
            session, out, real, ours = build(root, shared, layout)
            before = {**snapshot(root), **{f"<shared>/{k}": v
                                           for k, v in snapshot(shared).items()}}
            refuse, ours = _oracle(layout["out"], real, ours, layout)
            try:
                written = fake_solve(out, session, layout["staged"], b"new ")
            except SolveOutputError as err:
                assert refuse, (layout, str(err))
                assert "\n" not in str(err)
                assert str(out) in str(err) or (real is not None and str(real) in str(err))
                written = None
            else:
                assert not refuse, layout
            after = {**snapshot(root), **{f"<shared>/{k}": v
                                          for k, v in snapshot(shared).items()}}
            if written is None:
                assert after == before                       # a refusal changes nothing
                return
            prefix = (f"<shared>/{real.relative_to(shared)}" if real.is_relative_to(shared)
                      else str(real.relative_to(root)))
            allowed = {f"{prefix}/{name}" for name in [*written, *ours,
                                                       outpath.WRITTEN]}
            allowed |= {k for k in {**before, **after}
                        if k.startswith((f"{prefix}/{STAGING}",
                                         f"{prefix}/{staging.PREVIOUS}"))}
            allowed |= {prefix, *(str(p) for p in Path(prefix).parents)}
            changed = {k for k in {**before, **after} if before.get(k) != after.get(k)}
            assert changed <= allowed, (layout, sorted(changed - allowed))
            for name, data in written.items():                # the new result, whole
                assert (real / name).read_bytes() == data
            for name in set(ours) - set(written):             # our stale files went
                assert not os.path.lexists(real / name)
            assert not os.path.lexists(real / STAGING)
        finally:
            if shared.is_relative_to(OTHER_FS):
                shutil.rmtree(shared, ignore_errors=True)


# -- the rule's parts ----------------------------------------------------------------------

def test_hidden_names_fit_name_max_and_stay_distinct():
    long_a, long_b = "a" * 250 + "1", "a" * 250 + "2"
    assert len(outpath.fit_name(f".{long_a}.", 243).encode()) <= 243
    assert outpath.fit_name(f".{long_a}.", 243) != outpath.fit_name(f".{long_b}.", 243)
    assert outpath.fit_name("short", 243) == "short"
    assert len(outpath.fit_name("é" * 200, 100).encode()) <= 100       # bytes, not letters


def test_an_atomic_write_never_replaces_a_special_file(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(OSError, match="never replaced"):
        atomic_write_bytes(fifo, b"x")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo"]     # no temp file left
    name = tmp_path / ("n" * 255)
    atomic_write_bytes(name, b"long")
    assert name.read_bytes() == b"long"


def test_staging_lies_on_the_target_file_system_behind_a_link(tmp_path):
    target = other_fs_folder()
    try:
        link = tmp_path / "usb"
        link.symlink_to(target)
        stage = open_staging(link)
        assert os.stat(stage).st_dev == os.stat(target).st_dev != os.stat(tmp_path).st_dev
        assert staging_folder(link) == stage and stage.parent == Path(os.path.realpath(target))
        staging.discard(link)
        assert list(target.iterdir()) == []
    finally:
        shutil.rmtree(target, ignore_errors=True)


def test_messages_say_what_became_of_the_previous_results(tmp_path, monkeypatch):
    session = tmp_path / "s"
    session.mkdir()
    out = tmp_path / "out"
    full = OSError(errno.ENOSPC, "No space left on device")
    # nothing there before: no "kept" claim, and the folder the solve made is gone again
    open_staging(out, session)
    staging.discard(out)
    assert not out.exists()
    assert "no results were written" in str(staging.output_error(full, out))
    fake_solve(out, session, ["normal.npy"], b"old ")
    assert "the previous results are kept" in str(staging.output_error(full, out))
    before = snapshot(out)
    real_replace = os.replace

    def failing_from(call: int, until: int):
        calls = []

        def replace(src, dst, *args, **kwargs):
            calls.append(dst)
            if call <= len(calls) <= until:
                raise OSError(errno.EIO, "Input/output error")
            return real_replace(src, dst, *args, **kwargs)

        return replace

    # the second rename fails: the old result goes back and the message says it is kept
    monkeypatch.setattr(staging.os, "replace", failing_from(2, 2))
    with pytest.raises(SolveOutputError, match="the previous results are kept"):
        fake_solve(out, session, ["normal.npy", "albedo.npy"], b"new ")
    assert snapshot(out) == before
    # a new file moved in, then every rename fails, putting back too: said as it is
    monkeypatch.setattr(staging.os, "replace", failing_from(4, 99))
    with pytest.raises(SolveOutputError, match="the new results are incomplete and the "
                                               "previous ones could not be put back: they "
                                               "are in .*smartflash.previous"):
        fake_solve(out, session, ["normal.npy", "albedo.npy"], b"new ")
    assert not os.path.lexists(out / STAGING) and not (out / "result.json").exists()
    assert (out / staging.PREVIOUS / "result.json").is_file()
    # the next solve takes the folder back (everything there is the solve's own)
    monkeypatch.setattr(staging.os, "replace", real_replace)
    written = fake_solve(out, session, ["normal.npy"], b"next ")
    assert (out / "normal.npy").read_bytes() == written["normal.npy"]
    assert not os.path.lexists(out / staging.PREVIOUS)


# -- real command-line runs ----------------------------------------------------------------

@pytest.fixture(scope="module")
def plain(tmp_path_factory) -> Path:
    normal, inside, _ = sphere(24)
    lights = ring_lights(8, 45.0)
    return write_folder(tmp_path_factory.mktemp("cap") / "cap", render(normal, inside, lights),
                        lights, "jpg")


def _run(capsys, *argv: str) -> tuple[int, list[str]]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, [line for line in err.splitlines() if line.strip()]


def test_solve_never_touches_a_persons_files_in_out(plain, tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    mine = {"mesh.ply": b"my mesh", "depth.npy": b"my depth", "residual.png": b"my png",
            "lights.lp": b"my lights"}
    for name, data in mine.items():
        (out / name).write_bytes(data)
    before = snapshot(tmp_path)
    code, lines = _run(capsys, "solve", str(plain), "--out", str(out))
    assert code == 1 and len(lines) == 1
    assert "depth.npy, lights.lp, mesh.ply, residual.png, which no solve wrote" in lines[0]
    assert "nothing was changed" in lines[0]
    assert snapshot(tmp_path) == before
    # a folder holding only a person's other files is fine, and they stay
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_bytes(b"notes")
    code, _ = _run(capsys, "solve", str(plain), "--out", str(other), "--depth")
    assert code == 0 and (other / "notes.txt").read_bytes() == b"notes"
    assert (other / "depth.npy").is_file()
    first = (other / "lights.lp").read_text().splitlines()[1].split()[0]
    assert (other / first).resolve() == (plain / "0.JPG").resolve()   # staged one level down
    # solved again without depth: our own stale depth.npy goes, the notes stay
    code, _ = _run(capsys, "solve", str(plain), "--out", str(other))
    assert code == 0 and not (other / "depth.npy").exists()
    assert (other / "notes.txt").read_bytes() == b"notes"


def test_solve_refuses_a_session_results_link_out_of_the_session(plain, tmp_path, capsys):
    session = tmp_path / "cap"
    shutil.copytree(plain, session)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "mesh.ply").write_bytes(b"keep")
    (session / "results").symlink_to(elsewhere)
    code, lines = _run(capsys, "solve", str(session))
    assert code == 1 and len(lines) == 1 and "leads out of" in lines[0]
    assert sorted(p.name for p in elsewhere.iterdir()) == ["mesh.ply"]


def test_solve_into_a_long_name_a_link_to_another_disk_and_not_a_fifo(plain, tmp_path,
                                                                      capsys):
    long_out = tmp_path / ("o" * 250)
    assert _run(capsys, "solve", str(plain), "--out", str(long_out))[0] == 0
    assert (long_out / "result.json").is_file()
    target = other_fs_folder()
    try:
        link = tmp_path / "usb"
        link.symlink_to(target)
        for _ in range(2):                     # the second replaces the first on that disk
            assert _run(capsys, "solve", str(plain), "--out", str(link))[0] == 0
        assert (target / "result.json").is_file() and not (target / STAGING).exists()
        assert not any(p.name.startswith(".") and p.name != outpath.WRITTEN
                       for p in tmp_path.iterdir())
    finally:
        shutil.rmtree(target, ignore_errors=True)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    code, lines = _run(capsys, "solve", str(plain), "--out", str(fifo))
    assert code == 1 and "exists and is not a folder (it is a FIFO)" in lines[-1]
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def _special_files(tmp_path: Path) -> list[Path]:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    found = [fifo]
    with contextlib.suppress(OSError):         # a character device: only where permitted
        os.mknod(tmp_path / "null", 0o666 | stat.S_IFCHR, os.makedev(1, 3))
        found.append(tmp_path / "null")
    return found


@pytest.mark.parametrize("command", [["firmware", "--out"], ["firmware",
                                                               "--leds-off-script"],
                                     ["board", "--out"]])
def test_firmware_and_board_never_replace_a_special_file(tmp_path, capsys, command):
    for special in _special_files(tmp_path):
        kind = stat.S_IFMT(os.lstat(special).st_mode)
        code, lines = _run(capsys, *command, str(special))
        assert code == 1 and len(lines) == 1, lines
        assert f"{special}: is a " in lines[0] and "never replaced" in lines[0]
        assert stat.S_IFMT(os.lstat(special).st_mode) == kind
    # a long name works; a symlink is written through to its target
    long_name = tmp_path / ("f" * 250)
    assert _run(capsys, "firmware", "--out", str(long_name))[0] == 0
    assert "gpio=" in long_name.read_text()
    target, link = tmp_path / "target.txt", tmp_path / "link.txt"
    target.write_text("old")
    link.symlink_to(target)
    assert _run(capsys, "firmware", "--out", str(link))[0] == 0
    assert link.is_symlink() and "gpio=" in target.read_text()


def test_report_refuses_a_viewer_folder_that_is_a_link(plain, tmp_path, capsys):
    session = tmp_path / "cap"
    shutil.copytree(plain, session)
    assert _run(capsys, "solve", str(session))[0] == 0
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (session / "results" / "viewer").symlink_to(elsewhere)
    code, lines = _run(capsys, "report", str(session))
    assert code == 1 and "is not a folder of its own" in lines[-1]
    assert list(elsewhere.iterdir()) == []


# -- a real mount point (tmpfs, where this process may mount) -------------------------------

@contextlib.contextmanager
def tmpfs(point: Path, options: str = "size=8m"):
    point.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(point)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip()})")
    try:
        yield point
    finally:
        subprocess.run(["umount", "-l", str(point)], capture_output=True)


def test_solve_at_a_mount_point_and_through_a_link_to_it(plain, tmp_path, capsys):
    with tmpfs(tmp_path / "mnt") as point:
        assert os.stat(point).st_dev != os.stat(tmp_path).st_dev
        link = tmp_path / "link"
        link.symlink_to(point)
        for out in (point, point, link):
            code, lines = _run(capsys, "solve", str(plain), "--out", str(out))
            assert code == 0, lines
            assert json.loads((point / "result.json").read_text())["method"] == "ls"
            assert not (point / STAGING).exists()
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
