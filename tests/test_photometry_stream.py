"""Streaming writes: rows handed out in order as bands finish, files identical to np.save,
nothing left behind when the solve stops."""

from __future__ import annotations

import errno
import threading

import numpy as np
import pytest
from test_photometry_scenes import render, ring_lights, sphere, write_folder

from smartflash.core.errors import Cancelled
from smartflash.pipeline.photometry import export
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.stream import RowWatermark, StreamAborted


def test_watermark_is_the_contiguous_prefix():
    rows = RowWatermark(band_rows=10, height=35)
    rows.done(1)
    rows.done(3)
    assert rows.rows == 0
    rows.done(0)
    assert rows.rows == 20
    rows.done(2)
    assert rows.rows == 35


def test_last_rows_wait_for_the_seal():
    rows = RowWatermark(band_rows=4, height=8)
    got = []
    reader = threading.Thread(target=lambda: (rows.wait(8), got.append(True)))
    reader.start()
    rows.done(0)
    rows.done(1)
    reader.join(0.2)
    assert reader.is_alive() and not got
    rows.seal()
    reader.join(2)
    assert got == [True]


def test_abort_leaves_no_file(tmp_path):
    array = np.zeros((300, 5), np.float32)
    normal = np.zeros((300, 5, 3), np.float32)
    rows = RowWatermark(band_rows=10, height=300)
    errors = []

    def run(job):
        try:
            job()
        except StreamAborted as err:
            errors.append(err)

    mapped = export.MappedNpy(tmp_path / "a.npy", array.shape, array.dtype)
    jobs = [lambda: mapped.finish(rows.wait),
            lambda: export.write_normal_png(tmp_path / "n.png", normal,
                                            np.zeros((300, 5), np.uint8), rows.wait)]
    threads = [threading.Thread(target=run, args=(job,)) for job in jobs]
    for thread in threads:
        thread.start()
    for index in range(5):
        rows.done(index)
    rows.abort()
    for thread in threads:
        thread.join(5)
    assert len(errors) == 2
    assert list(tmp_path.iterdir()) == []


def test_a_mapped_npy_filled_in_place_has_np_saves_bytes(tmp_path):
    rng = np.random.default_rng(4)
    array = rng.normal(size=(300, 7, 3)).astype(np.float32)
    mapped = export.MappedNpy(tmp_path / "m.npy", array.shape, np.float32)
    assert not mapped.array.any()                          # unsolved pixels read as zeros
    rows = RowWatermark(band_rows=11, height=300)
    done = []
    writer = threading.Thread(target=lambda: done.append(mapped.finish(rows.wait)))
    writer.start()
    for index in reversed(range(-(-300 // 11))):
        mapped.array[index * 11:(index + 1) * 11] = array[index * 11:(index + 1) * 11]
        rows.done(index)
    rows.seal()
    writer.join(5)
    final = done[0].commit()
    np.save(tmp_path / "ref.npy", array)
    assert final.read_bytes() == (tmp_path / "ref.npy").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npy", "ref.npy"]


def test_a_mapped_npy_on_a_full_disk_fails_at_once_and_leaves_nothing(tmp_path,
                                                                       monkeypatch):
    """The blocks are reserved up front: a full disk is an OSError, not a SIGBUS when the
    solver first writes a page."""
    def full(fd, offset, size):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(export.os, "posix_fallocate", full)
    with pytest.raises(OSError) as err:
        export.MappedNpy(tmp_path / "m.npy", (64, 64, 3), np.float32)
    assert err.value.errno == errno.ENOSPC
    assert list(tmp_path.iterdir()) == []


def test_a_mapped_npy_whose_rows_never_come_is_removed(tmp_path):
    mapped = export.MappedNpy(tmp_path / "m.npy", (40, 5), np.float32)
    rows = RowWatermark(band_rows=10, height=40)
    rows.abort()
    with pytest.raises(StreamAborted):
        mapped.finish(rows.wait)
    assert list(tmp_path.iterdir()) == []


def test_cancel_during_the_solve_leaves_no_result_files(tmp_path):
    normal, inside, _ = sphere(96)
    lights = ring_lights()
    folder = write_folder(tmp_path / "in", render(normal, inside, lights), lights)
    cancel = threading.Event()

    def progress(fraction, message):
        if "solved rows" in message:
            cancel.set()

    with pytest.raises(Cancelled):
        solve_folder(folder, out_dir=tmp_path / "out", progress=progress, cancel=cancel)
    assert not [p for p in (tmp_path / "out").glob("*") if p.is_file()]
    full = solve_folder(folder, out_dir=tmp_path / "ok")
    saved = np.load(full.files["normal"])
    solved = np.load(full.files["inliers"]) >= 3
    assert saved.shape == (96, 96, 3) and solved[inside].mean() > 0.9
    assert np.allclose(np.linalg.norm(saved[solved], axis=-1), 1, atol=1e-5)
    assert not saved[~solved].any()
