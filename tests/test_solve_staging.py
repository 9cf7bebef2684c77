"""Issue 12.5: a solve writes aside and replaces the previous results only when complete; a
full disk is named as such and leaves the previous results whole."""

from __future__ import annotations

import errno
import threading

import numpy as np
import pytest
from test_photometry_scenes import render, ring_lights, sphere, write_folder

from smartflash.cli import main
from smartflash.core.errors import Cancelled
from smartflash.pipeline.photometry import export
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.staging import SolveOutputError, staging_folder


@pytest.fixture
def folder(tmp_path):
    normal, inside, _ = sphere(48)
    lights = ring_lights(8, 45.0)
    return write_folder(tmp_path / "cap", render(normal, inside, lights), lights, "jpg")


def _snapshot(out):
    return {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}


def _disk_full_at(monkeypatch, name: str) -> None:
    real = export._save

    def save(path, writer, stage):
        if path.name == name:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, writer, stage)

    monkeypatch.setattr(export, "_save", save)
    real_mapped = export.MappedNpy.__init__

    def mapped(self, target, shape, dtype):  # a float map filled in its file: fallocate
        if target.name == name:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_mapped(self, target, shape, dtype)

    monkeypatch.setattr(export.MappedNpy, "__init__", mapped)


@pytest.mark.parametrize("method, failing", [("robust", "albedo.npy"), ("ls", "normal.png"),
                                             ("ls", "lights.lp")])
def test_a_full_disk_keeps_the_previous_preview_whole(folder, monkeypatch, capsys, method,
                                                      failing):
    """The issue's case: an ls preview is there, a full-size robust solve runs out of disk."""
    out = folder / "results"
    solve_folder(folder, preview_scale=2)
    before = _snapshot(out)
    _disk_full_at(monkeypatch, failing)
    assert main(["solve", str(folder), "--method", method]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{out}: disk full while writing the results" in err
    assert "previous results are kept" in err
    assert _snapshot(out) == before                        # untouched, result.json included
    assert not staging_folder(out).exists()


def test_a_cancelled_solve_keeps_the_previous_results(folder):
    out = folder / "results"
    solve_folder(folder)
    before = _snapshot(out)
    flag = threading.Event()

    def progress(fraction, message):
        if fraction > 0.5:
            flag.set()

    with pytest.raises(Cancelled):
        solve_folder(folder, method="robust", progress=progress, cancel=flag)
    assert _snapshot(out) == before and not staging_folder(out).exists()


def test_a_new_result_replaces_the_old_one_entirely(folder):
    out = folder / "results"
    solve_folder(folder, depth=True)
    assert (out / "depth.npy").is_file()
    (out / "preview").mkdir()
    (out / "preview" / "keep.txt").write_text("the appliance's preview")
    (out / "notes.txt").write_text("a person's file")
    result = solve_folder(folder, preview_scale=2)
    assert result.out_dir == out and result.files["normal"] == out / "normal.npy"
    assert not (out / "depth.npy").exists()               # stale: not of this result
    assert np.load(out / "normal.npy").shape == (24, 24, 3)
    assert (out / "preview" / "keep.txt").is_file() and (out / "notes.txt").is_file()
    assert not staging_folder(out).exists()


def test_a_staging_folder_left_by_a_killed_solve_is_replaced(folder):
    out = folder / "results"
    staging = staging_folder(out)
    staging.mkdir(parents=True)
    (staging / "normal.npy").write_bytes(b"half")
    solve_folder(folder)
    assert not staging.exists() and np.load(out / "normal.npy").shape == (48, 48, 3)


def test_out_that_is_a_file_is_one_error(folder, tmp_path):
    target = tmp_path / "a-file"
    target.write_text("x")
    with pytest.raises(SolveOutputError, match="a-file: exists and is not a folder"):
        solve_folder(folder, target)
