"""The ordering power-loss durability rests on (issue 12): every file a rename (or link)
publishes is fsynced before it, and the folder it lands in is fsynced after it. SIGKILL cannot
test this (a killed process leaves its page cache to the kernel), so the os calls are wrapped
and their order asserted, for the session store, atomic writes, a solve's results and the
stick export. Files are told apart by inode, since a file is fsynced under its temporary name
and published under another."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from test_photometry_scenes import render, ring_lights, sphere, write_folder

from smartflash.appliance.export import Exporter, Mount
from smartflash.core.atomic import atomic_write_json
from smartflash.core.session import SessionStore
from smartflash.pipeline.photometry.api import solve_folder


@dataclass
class Trace:
    """fsyncs (by inode) and publishes (renames and links: the file's inode, the target
    folder's inode), in call order."""

    events: list[tuple] = field(default_factory=list)

    def problems(self) -> list[str]:
        out = []
        for i, event in enumerate(self.events):
            if event[0] != "publish":
                continue
            _, file_inode, folder_inode, name = event
            before = {e[1] for e in self.events[:i] if e[0] == "fsync"}
            after = {e[1] for e in self.events[i + 1:] if e[0] == "fsync"}
            if file_inode not in before:
                out.append(f"{name}: published before it was fsynced")
            if folder_inode not in after:
                out.append(f"{name}: its folder was not fsynced after it was published")
        return out

    @property
    def publishes(self) -> int:
        return sum(1 for e in self.events if e[0] == "publish")


def _inode(st: os.stat_result) -> tuple[int, int]:
    return st.st_dev, st.st_ino


@pytest.fixture
def trace(monkeypatch):
    """Wrap os.fsync, os.replace, os.rename and os.link for the test's duration."""
    t = Trace()
    real = {name: getattr(os, name) for name in ("fsync", "replace", "rename", "link")}

    def fsync(fd):
        t.events.append(("fsync", _inode(os.fstat(fd))))
        return real["fsync"](fd)

    def publisher(name):
        def publish(src, dst, *, src_dir_fd=None, dst_dir_fd=None, **kwargs):
            info = os.stat(src, dir_fd=src_dir_fd, follow_symlinks=False)
            parent = (os.fstat(dst_dir_fd) if dst_dir_fd is not None
                      else os.stat(Path(dst).parent))
            result = real[name](src, dst, src_dir_fd=src_dir_fd, dst_dir_fd=dst_dir_fd,
                                **kwargs)
            t.events.append(("publish", _inode(info), _inode(parent), str(dst)))
            return result
        return publish

    monkeypatch.setattr(os, "fsync", fsync)
    for name in ("replace", "rename", "link"):
        monkeypatch.setattr(os, name, publisher(name))
    return t


def test_the_tracer_catches_a_missing_fsync(trace, tmp_path):
    """The check can fail: a rename of an unsynced file, into an unsynced folder."""
    (tmp_path / "a.tmp").write_text("x")
    os.replace(tmp_path / "a.tmp", tmp_path / "a")
    assert trace.problems() == [f"{tmp_path / 'a'}: published before it was fsynced",
                                f"{tmp_path / 'a'}: its folder was not fsynced after it was "
                                "published"]


def test_atomic_writes(trace, tmp_path):
    atomic_write_json(tmp_path / "x.json", {"a": 1})
    assert trace.publishes == 1 and trace.problems() == []


def test_a_capture_session(trace, tmp_path):
    session = SessionStore(tmp_path).create()
    for k in range(3):
        session.add_image(f"{k}.jpg", os.urandom(1000), k)
    session.mark_complete()
    assert trace.publishes >= 3 + 3 + 2 and trace.problems() == []


def test_a_solve_publishing_its_results(trace, tmp_path):
    normal, inside, _ = sphere(32)
    lights = ring_lights(8, 45.0)
    folder = write_folder(tmp_path / "cap", render(normal, inside, lights), lights, "jpg")
    solve_folder(folder, depth=True)
    solve_folder(folder, method="robust")          # replaces the first result
    assert trace.publishes >= 20 and trace.problems() == []
    assert np.load(folder / "results" / "normal.npy").shape == (32, 32, 3)


def test_the_stick_export(trace, tmp_path):
    session = SessionStore(tmp_path / "data").create()
    for k in range(3):
        session.add_image(f"{k}.jpg", os.urandom(3000), k)
    session.mark_complete()
    (tmp_path / "stick").mkdir()
    trace.events.clear()
    Exporter().run([session.path], Mount(tmp_path / "stick", "vfat", "/dev/sda1"))
    assert trace.publishes >= 4 and trace.problems() == []
