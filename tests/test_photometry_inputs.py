"""Bad solve input gives one clear line naming the file; folder layouts are read correctly."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from test_photometry_scenes import render, ring_lights, sphere, write_folder

from smartflash.cli import main
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.dataset import read_folder
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.lights import parse_lights, validate_lights


@pytest.fixture
def folder(tmp_path):
    normal, inside, _ = sphere(48)
    lights = ring_lights(8, 45.0)
    return write_folder(tmp_path / "cap", render(normal, inside, lights), lights, "jpg")


def _error(folder, **kwargs) -> str:
    with pytest.raises(SolveInputError) as info:
        solve_folder(folder, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_fewer_than_three_images(folder):
    for k in range(2, 8):
        (folder / f"{k}.JPG").unlink()
    np.savetxt(folder / "lights.txt", ring_lights(2))
    assert "need at least 3" in _error(folder)


def test_images_of_different_sizes(folder):
    cv2.imwrite(str(folder / "5.JPG"), np.zeros((40, 48, 3), np.uint8))
    message = _error(folder)
    assert "5.JPG" in message and "48x40" in message and "48x48" in message


def test_light_count_differs_from_image_count(folder):
    np.savetxt(folder / "lights.txt", ring_lights(7))
    message = _error(folder)
    assert "lights.txt" in message and "7 lights for 8 images" in message


def test_coplanar_lights_report_the_condition_number(folder):
    flat = ring_lights(8, 0.0)  # all in the image plane: z = 0
    np.savetxt(folder / "lights.txt", flat)
    message = _error(folder)
    assert "lights.txt" in message and "condition number" in message


def test_nearly_coplanar_lights(folder):
    np.savetxt(folder / "lights.txt", ring_lights(8, 0.2))
    assert "condition number" in _error(folder)


def test_nan_and_zero_lights(folder):
    lights = ring_lights(8)
    lights[2] = np.nan
    np.savetxt(folder / "lights.txt", lights)
    assert "light 2 is not finite" in _error(folder)
    lights[2] = 0.0
    np.savetxt(folder / "lights.txt", lights)
    assert "light 2 is a zero vector" in _error(folder)


def test_unparsable_lights_line(folder):
    (folder / "lights.txt").write_text("0 0 1\n0 1\n")
    assert "line 2: expected 3 numbers" in _error(folder)


def test_corrupt_image(folder):
    (folder / "3.JPG").write_bytes(b"not a jpeg at all" * 10)
    message = _error(folder)
    assert "3.JPG" in message and "corrupt" in message


def test_truncated_jpeg(folder):
    data = (folder / "4.JPG").read_bytes()
    (folder / "4.JPG").write_bytes(data[: len(data) // 2])
    message = _error(folder)
    assert "4.JPG" in message and "truncated" in message


def test_padded_jpeg_is_accepted(folder):
    data = (folder / "4.JPG").read_bytes()
    (folder / "4.JPG").write_bytes(data + b"\x00" * 5000)
    solve_folder(folder)


def test_empty_mask(folder):
    cv2.imwrite(str(folder / "mask.png"), np.zeros((48, 48), np.uint8))
    message = _error(folder)
    assert "mask.png" in message and "empty" in message


def test_mask_of_wrong_size(folder, tmp_path):
    cv2.imwrite(str(tmp_path / "m.png"), np.full((30, 48), 255, np.uint8))
    assert "m.png" in _error(folder, mask=tmp_path / "m.png")


def test_missing_index_and_missing_lights(folder):
    (folder / "lights.txt").unlink()
    assert "no lights file" in _error(folder)
    (folder / "2.JPG").unlink()
    with pytest.raises(SolveInputError, match="image for light 2 is missing"):
        read_folder(folder)


def test_lights_file_with_count_header_and_comments():
    text = "# ring\n3\n0 0 1\n1, 0, 1\n0 1 1  # last\n"
    lights = parse_lights(text, "l.txt")
    assert lights.shape == (3, 3)
    unit = validate_lights(lights, "l.txt", count=3)
    assert np.allclose(np.linalg.norm(unit, axis=1), 1.0)
    with pytest.raises(SolveInputError, match="declares 4 lights but lists 3"):
        parse_lights("4\n0 0 1\n1 0 1\n0 1 1\n", "l.txt")



def test_lights_file_saved_by_a_windows_editor(tmp_path):
    """A byte-order mark and CRLF line ends (Notepad's UTF-8) read as the plain text does."""
    from smartflash.pipeline.photometry.lights import read_lights

    path = tmp_path / "lights.txt"
    path.write_bytes("\ufeff0 0 1\r\n1 0 1\r\n0 1 1\r\n".encode())
    assert read_lights(path).tolist() == [[0, 0, 1], [1, 0, 1], [0, 1, 1]]

def test_extension_case_and_session_manifest(tmp_path):
    normal, inside, _ = sphere(48)
    lights = ring_lights(6, 40.0)
    images = render(normal, inside, lights, albedo=0.6)
    names = [f"led-{k}.jpg" for k in range(6)]
    folder = write_folder(tmp_path / "session", images, None, "jpg", names=names)
    cv2.imwrite(str(folder / "ambient.jpg"), np.full((48, 48, 3), 3, np.uint8))
    np.savetxt(folder / "ring.txt", lights)
    records = [{"file": "ambient.jpg", "led": None}]
    records += [{"file": name, "led": k} for k, name in reversed(list(enumerate(names)))]
    (folder / "session.json").write_text(json.dumps({"images": records,
                                                     "lights_file": "ring.txt"}))
    inputs = read_folder(folder)
    assert [p.name for p in inputs.images] == names and inputs.leds == list(range(6))
    assert inputs.ambient.name == "ambient.jpg" and inputs.lights_file.name == "ring.txt"
    result = solve_folder(folder)
    assert result.meta["ambient"] == "ambient.jpg"
    assert (folder / "results" / "normal.npy").is_file()


def test_session_manifest_errors(tmp_path):
    (tmp_path / "session.json").write_text("{bad json")
    with pytest.raises(SolveInputError, match="session.json: not readable JSON"):
        read_folder(tmp_path)
    (tmp_path / "session.json").write_text(json.dumps({"images": [{"file": "a.jpg",
                                                                   "led": "x"}]}))
    with pytest.raises(SolveInputError, match=r"images\[0\].led"):
        read_folder(tmp_path)


def test_cli_exit_codes_and_one_line_error(folder, tmp_path, capsys):
    assert main(["solve", str(folder), "--out", str(tmp_path / "o"), "--method", "robust"]) == 0
    assert (tmp_path / "o" / "normal.png").is_file()
    assert "solved 48x48 (robust)" in capsys.readouterr().err
    np.savetxt(folder / "bad.txt", ring_lights(5))
    assert main(["solve", str(folder), "--lights", str(folder / "bad.txt")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.txt" in err[0] and "5 lights for 8 images" in err[0]


def test_cli_in_a_subprocess_reports_a_missing_folder(tmp_path):
    out = subprocess.run([sys.executable, "-m", "smartflash", "solve", str(tmp_path / "none")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "none: not a folder" in lines[0]


def test_cli_parser_lists_the_engines_choices_without_importing_it():
    from smartflash.cli import solve as cli_solve
    from smartflash.pipeline.photometry.api import ALL_METHODS
    from smartflash.pipeline.photometry.mask import AUTO_MODES

    assert cli_solve.METHODS == ALL_METHODS and cli_solve.AUTO_MASK_MODES == AUTO_MODES
    code = ("import sys; from smartflash.cli import build_parser; build_parser('solve'); "
            "print(sorted(m for m in ('numpy', 'cv2', 'smartflash.pipeline.photometry') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
