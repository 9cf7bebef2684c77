"""Issue 12.8: `config --check` refuses combinations that pass each key's range but cannot
work together (and `run` refuses them before anything moves)."""

from __future__ import annotations

import pytest

from smartflash.cli import main

CASES = {
    "settle longer than the watchdog": (
        "[leds]\nsettle_s = 1.0\nmax_on_s = 0.2\n", "more than leds.max_on_s = 0.2 s allows"),
    "settle longer than the watchdog, camera's own shutter": (
        "[leds]\nsettle_s = 1.0\nmax_on_s = 0.2\n[camera]\nshutter_speed = \"\"\n",
        "more than leds.max_on_s = 0.2 s allows"),
    "markers larger than squares": (
        "[calibration.board]\nsquare_mm = 10.0\nmarker_mm = 12.0\n",
        "[calibration.board] marker_mm (12.0) must be between 0 and square_mm (10.0)"),
    "window wider than the board": (
        "[calibration.board]\nsquares_x = 5\nwindow_squares_x = 7\n",
        "window_squares_x = 7 must leave a border"),
    "unknown dictionary": (
        "[calibration.board]\ndictionary = \"DICT_9X9_7\"\n",
        "unknown ArUco dictionary 'DICT_9X9_7'"),
    "not a dictionary at all": (
        "[calibration.board]\ndictionary = \"CharucoBoard\"\n", "unknown ArUco dictionary"),
    "dictionary too small for the board": (
        "[calibration.board]\nsquares_x = 21\nsquares_y = 15\ndictionary = \"DICT_4X4_50\"\n"
        "window_squares_x = 5\nwindow_squares_y = 5\n",
        "21 x 15 squares need 157 markers, DICT_4X4_50 has 50"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_config_check_refuses_combinations_that_cannot_work(tmp_path, capsys, name):
    text, expected = CASES[name]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["config", "--check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and expected in err, err


def test_run_refuses_them_before_anything_moves(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(CASES["settle longer than the watchdog"][0])
    assert main(["run", "--simulate", "--config", str(path), "--out", str(tmp_path / "o"),
                 "--script", "wait idle"]) == 2
    assert not (tmp_path / "o").exists()


def test_the_defaults_and_a_sane_file_pass(tmp_path, capsys):
    path = tmp_path / "ok.toml"
    path.write_text("[leds]\nsettle_s = 0.1\n[calibration.board]\nsquares_x = 11\n"
                    "squares_y = 7\nwindow_squares_x = 3\nwindow_squares_y = 3\n")
    assert main(["config", "--check", str(path)]) == 0
    assert "OK" in capsys.readouterr().out
