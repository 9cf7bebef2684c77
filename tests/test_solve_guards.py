"""Issue 12.4 (checksums before solving) and 12.6 (manifest paths): a session's images must
match their sha256, and every path the manifest names must be a regular file inside the
session folder."""

from __future__ import annotations

import json
import os
import threading

import numpy as np
import pytest
from test_photometry_scenes import render, ring_lights, sphere, write_folder

from smartflash.cli import main
from smartflash.core.session import SessionStore
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.errors import SolveInputError


@pytest.fixture
def session(tmp_path):
    """A complete appliance session (sha256 per image) of a rendered sphere."""
    normal, inside, _ = sphere(48)
    lights = ring_lights(8, 45.0)
    plain = write_folder(tmp_path / "plain", render(normal, inside, lights), lights, "jpg")
    s = SessionStore(tmp_path / "data").create()
    for k in range(8):
        s.add_image(f"{k}.jpg", (plain / f"{k}.JPG").read_bytes(), k)
    np.savetxt(s.path / "lights.txt", lights)
    s.mark_complete()
    return s.path


def _manifest(folder, **changes):
    path = folder / "session.json"
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


def _solve_error(folder, capsys) -> str:
    """The CLI's exit code must be 1 and its error one line, no traceback."""
    code = main(["solve", str(folder)])
    err = capsys.readouterr().err
    assert code == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_the_session_solves_when_intact(session):
    assert solve_folder(session).shape == (48, 48)


def test_a_flipped_byte_stops_the_solve_naming_the_file(session, capsys):
    data = bytearray((session / "4.jpg").read_bytes())
    data[len(data) // 2] ^= 0x10
    (session / "4.jpg").write_bytes(bytes(data))
    line = _solve_error(session, capsys)
    assert "4.jpg: sha256 does not match session.json" in line
    assert not (session / "results").exists()


def test_lights_file_dev_zero_is_refused_at_once(session, capsys):
    _manifest(session, lights_file="/dev/zero")
    assert "lights_file '/dev/zero' must be a file name inside the session folder" in \
        _solve_error(session, capsys)


@pytest.mark.parametrize("name", ["../lights.txt", "sub/../../x.txt", ""])
def test_manifest_paths_may_not_leave_the_folder(session, capsys, name):
    _manifest(session, lights_file=name)
    assert "must be a file name inside the session folder" in _solve_error(session, capsys)


def test_a_symlink_out_of_the_folder_is_refused(session, capsys, tmp_path):
    outside = tmp_path / "elsewhere.txt"
    np.savetxt(outside, ring_lights(8, 45.0))
    (session / "ring.txt").symlink_to(outside)
    _manifest(session, lights_file="ring.txt")
    assert "leads outside the session folder" in _solve_error(session, capsys)
    (session / "zero.txt").symlink_to("/dev/zero")
    _manifest(session, lights_file="zero.txt")
    assert "leads outside the session folder" in _solve_error(session, capsys)


def test_a_fifo_mask_file_does_not_hang(session):
    os.mkfifo(session / "mask.png")
    _manifest(session, mask_file="mask.png")
    errors: list[str] = []

    def solve() -> None:
        try:
            solve_folder(session)
        except SolveInputError as err:
            errors.append(str(err))

    worker = threading.Thread(target=solve, daemon=True)
    worker.start()
    worker.join(30)
    assert not worker.is_alive(), "the solve hangs on a FIFO"
    assert errors == [f"{session / 'mask.png'}: mask_file is not a regular file"]


def test_an_image_record_naming_a_device_is_refused(session, capsys):
    data = json.loads((session / "session.json").read_text())
    data["images"][2]["file"] = "../../../../../../dev/zero"
    (session / "session.json").write_text(json.dumps(data))
    assert "image '../../../../../../dev/zero' must be a file name inside" in \
        _solve_error(session, capsys)
