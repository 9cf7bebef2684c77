"""Sticks as untrusted media (issue 27.4): a foreign or damaged session on the stick is left
off the collection page and named, and never blocks an export; a write-protected stick and a
stick that fills during the copy each get their own error page in plain words (the stick's
figures, not the SD card's "Storage full on the device")."""

from __future__ import annotations

import errno
import json
import os
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest
from test_output_rule import snapshot

from smartflash.appliance import export
from smartflash.appliance.export import (
    Exporter,
    Mount,
    StickFullError,
    StickReadOnlyError,
)
from smartflash.appliance.messages import DISK_FULL, describe
from smartflash.core.session import SessionStore

DEEP = "[" * 100_000 + "]" * 100_000     # 200 KB that exhausts a recursive parser


def _sessions(tmp: Path, n: int = 2, size: int = 2000) -> list[Path]:
    store = SessionStore(tmp / "data")
    for _ in range(n):
        s = store.create()
        for k in range(3):
            s.add_image(f"{k}.jpg", os.urandom(size), k)
        s.mark_complete()
    return store.sessions()


def _foreign(stick: Path, name: str, session: str | None, result: str | None) -> Path:
    folder = stick / "smartflash" / name
    (folder / "results").mkdir(parents=True)
    if session is not None:
        (folder / "session.json").write_text(session)
    if result is not None:
        (folder / "results" / "result.json").write_text(result)
    return folder


GOOD_SESSION = json.dumps({"created": "2026-01-01T00:00:00", "camera": {"model": "x"}})
SIZE = {"width": 4, "height": 3}
FOREIGN: dict[str, tuple[str | None, str | None, str]] = {
    "wrong-typed result.json": (GOOD_SESSION, json.dumps(
        {"method": "ls", "mask_pixels": "lots", "solved_pixels": 1.5, **SIZE}), "mask_pixels"),
    "result.json nested 100,000 deep": (GOOD_SESSION, DEEP, "nests more than 32 levels"),
    "session.json nested 100,000 deep": (DEEP, None, "nests more than 32 levels"),
    "session.json a list": ("[1, 2]", None, "must be an object"),
    "result.json a number": (GOOD_SESSION, "3.5", "must be an object"),
    "result.json not JSON": (GOOD_SESSION, "\x00\xff{", "not readable JSON"),
    "result.json without its size": (GOOD_SESSION, json.dumps({"method": "ls"}),
                                     "width is missing"),
    "near not an object": (GOOD_SESSION, json.dumps({"method": "near", "near": [1], **SIZE}),
                           "near"),
    "distance a string": (GOOD_SESSION, json.dumps({"method": "near",
                                                    "near": {"distance_mm": "far"}, **SIZE}),
                          "distance_mm"),
}


@pytest.mark.parametrize("name", list(FOREIGN))
def test_a_foreign_session_on_the_stick_is_named_and_never_blocks_the_export(tmp_path, name):
    sessions = _sessions(tmp_path)
    stick = Mount(tmp_path / "stick", "vfat", "/dev/sda1")
    stick.mount_point.mkdir()
    session, result, why = FOREIGN[name]
    foreign = _foreign(stick.mount_point, "someone-else", session, result)
    before = snapshot(foreign)
    report = Exporter().run(sessions, stick)
    assert sorted(report.sessions) == sorted(p.name for p in sessions)    # all exported
    assert list(report.foreign) == ["someone-else"] and why in report.foreign["someone-else"]
    assert "\n" not in report.foreign["someone-else"]
    assert "Stick: 1 unreadable:" in report.summary() and "someone-else" in report.summary()
    page = (stick.mount_point / "smartflash" / "index.html").read_text()
    assert page.count('class="session"') == len(sessions) and "someone-else" not in page
    assert snapshot(foreign) == before                                      # untouched


def test_a_readable_foreign_session_is_listed_not_named(tmp_path):
    sessions = _sessions(tmp_path, 1)
    stick = Mount(tmp_path / "stick", "vfat", "/dev/sda1")
    stick.mount_point.mkdir()
    _foreign(stick.mount_point, "theirs", GOOD_SESSION, json.dumps(
        {"method": "robust", "mask_pixels": 100, "solved_pixels": 50, **SIZE}))
    report = Exporter().run(sessions, stick)
    assert report.foreign == {}
    page = (stick.mount_point / "smartflash" / "index.html").read_text()
    assert 'data-session="theirs"' in page and "coverage 50.0" in page


def _page(err: BaseException) -> tuple[str, str]:
    message, action = describe(err)
    assert message != DISK_FULL[0]
    return message, action


def _fail_writes(monkeypatch, code: int, after: int) -> None:
    """os.write in the export fails with `code` once `after` bytes went to the stick."""
    real, done = os.write, [0]

    def write(fd: int, data) -> int:
        if done[0] >= after:
            raise OSError(code, os.strerror(code))
        done[0] += len(data)
        return real(fd, data)

    monkeypatch.setattr(export.os, "write", write)


def test_a_stick_filling_during_the_copy_says_so_with_its_figures(tmp_path, monkeypatch):
    sessions = _sessions(tmp_path, 2, size=400_000)
    stick = Mount(tmp_path / "stick", "vfat", "/dev/sda1")
    stick.mount_point.mkdir()
    _fail_writes(monkeypatch, errno.ENOSPC, after=1_000_000)
    with pytest.raises(StickFullError) as info:
        Exporter().run(sessions, stick)
    message, action = _page(info.value)
    assert message.startswith("Stick full: ") and "MB needed, " in message
    assert message.endswith(" MB free") and action == "Use a bigger stick"
    needed = float(message.split("Stick full: ")[1].split(" MB")[0])
    assert 0.2 <= needed <= 2.5                          # what was left to copy, in MB
    assert "\n" not in str(info.value) and "stick full" in str(info.value)
    assert all(p.exists() for p in sessions)


def test_a_write_protected_stick_says_so(tmp_path, monkeypatch):
    sessions = _sessions(tmp_path)
    stick = Mount(tmp_path / "stick", "vfat", "/dev/sda1")
    stick.mount_point.mkdir()
    real_mkdir = os.mkdir

    def mkdir(path, *args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), path)

    monkeypatch.setattr(export.os, "mkdir", mkdir)
    with pytest.raises(StickReadOnlyError) as info:
        Exporter().run(sessions, stick)
    monkeypatch.setattr(export.os, "mkdir", real_mkdir)
    assert _page(info.value) == ("Stick is write-protected: nothing copied",
                                 "Unlock it or use another")
    assert "write-protected" in str(info.value) and "\n" not in str(info.value)
    assert list(stick.mount_point.iterdir()) == [] and all(p.exists() for p in sessions)


def _mount(point: Path, options: str) -> Callable[[], None]:
    point.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(point)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip()})")
    return lambda: subprocess.run(["umount", "-l", str(point)], capture_output=True)


def test_a_read_only_mount_and_a_small_stick_for_real(tmp_path, monkeypatch):
    """Where this process may mount: a tmpfs mounted read-only, and a 1 MB one that fills
    while the copy runs (the free-space check before copying passed)."""
    sessions = _sessions(tmp_path, 2, size=400_000)
    locked = Mount(tmp_path / "locked", "vfat", "/dev/sda1")
    unmount = _mount(locked.mount_point, "ro,size=4m")
    try:
        with pytest.raises(StickReadOnlyError) as info:
            Exporter().run(sessions, locked)
        assert _page(info.value)[0] == "Stick is write-protected: nothing copied"
    finally:
        unmount()
    small = Mount(tmp_path / "small", "vfat", "/dev/sdb1")
    unmount = _mount(small.mount_point, "size=1m")
    try:
        monkeypatch.setattr(Exporter, "_check_space", staticmethod(lambda stick, items: None))
        with pytest.raises(StickFullError) as info:
            Exporter().run(sessions, small)
        assert _page(info.value)[0].startswith("Stick full: ")
        assert all(p.exists() for p in sessions)
    finally:
        unmount()
