"""Configuration: defaults, precedence, and one clear error per kind of mistake."""

from __future__ import annotations

import pytest

from smartflash.core.config import ConfigError, load_config


def write(tmp_path, text: str):
    path = tmp_path / "config.toml"
    path.write_text(text)
    return path


def test_defaults_are_the_prototype_wiring(monkeypatch):
    monkeypatch.delenv("SMARTFLASH_CONFIG", raising=False)
    config = load_config()
    assert config.leds.pins == (27, 17, 22, 23, 4, 14, 15, 18)
    assert config.leds.max_on_s == 2.0
    assert config.leds.max_simultaneous == 1
    assert config.oled.i2c_address == 0x3C
    assert config.camera.image_format == "raw+jpeg"
    assert config.capture.mode == "full" and config.capture.auto_exposure == "fine"


def test_solve_and_capture_defaults_keep_the_device_results_compact():
    config = load_config(None)
    assert config.solve.near_method == "robust" and config.solve.full_maps is False
    assert config.capture.cross_polarised is False


def test_user_file_overrides_key_by_key(tmp_path):
    config = load_config(write(tmp_path, "[leds]\nmax_on_s = 1\n[oled]\ndriver = 'sh1106'\n"))
    assert config.leds.max_on_s == 1.0 and isinstance(config.leds.max_on_s, float)
    assert config.oled.driver == "sh1106"
    assert config.leds.pins == (27, 17, 22, 23, 4, 14, 15, 18)  # untouched keys keep defaults
    assert config.source == str(tmp_path / "config.toml")


def test_environment_variable_is_used(tmp_path, monkeypatch):
    monkeypatch.setenv("SMARTFLASH_CONFIG", str(write(tmp_path, "[solve]\nmethod = 'ls'\n")))
    assert load_config().solve.method == "ls"


def test_explicit_path_beats_environment(tmp_path, monkeypatch):
    other = tmp_path / "other.toml"
    other.write_text("[solve]\nmethod = 'ls'\n")
    monkeypatch.setenv("SMARTFLASH_CONFIG", str(other))
    assert load_config(write(tmp_path, "[solve]\nmethod = 'robust'\n")).solve.method == "robust"


@pytest.mark.parametrize("text, expected", [
    ("[leds]\nsettle = 0.1\n", "unknown key leds.settle"),
    ("[ledz]\npins = [1]\n", "unknown section [ledz]"),
    ("[leds]\nmax_on_s = 'two'\n", "leds.max_on_s must be a number"),
    ("[leds]\npins = 27\n", "leds.pins must be a list"),
    ("[leds]\nactive_high = 1\n", "leds.active_high must be true or false"),
    ("[leds]\nmax_on_s = 100\n", "leds.max_on_s = 100.0 is out of range"),
    ("[oled]\ndriver = 'ssd1309'\n", "oled.driver = 'ssd1309' is not allowed"),
    ("[leds]\npins = [27, 17, 27]\n", "leds.pins[2] = 27 is already used by leds.pins[0]"),
    ("[buttons]\nshutter_pin = 17\n", "buttons.shutter_pin = 17 is already used by leds.pins[1]"),
    ("[leds]\npins = [27, 3]\n", "leds.pins[1] = 3 clashes with I2C"),
    ("[leds]\npins = [27, 40]\n", "leds.pins[1] = 40 is not a BCM GPIO"),
    ("[leds]\npins = []\n", "leds.pins is empty"),
    ("[leds\npins = []\n", "not valid TOML"),
    ("[calibration.board]\nsquare = 20\n", "unknown key calibration.board.square; keys of "
                                            "[calibration.board] are:"),
    ("[calibration]\nboard = 3\n", "'calibration.board' must be a table"),
    ("[calibration.board]\nsquares_x = 2\n", "calibration.board.squares_x = 2 is out of range"),
    ("[leds]\nmax_on_s = {a = 1}\n", "leds.max_on_s must be a value, not a table"),
    ("[solve]\nnear_method = 'near'\n", "solve.near_method = 'near' is not allowed"),
    ("[capture]\ncross_polarised = 1\n", "capture.cross_polarised must be true or false"),
])
def test_bad_values_name_the_file_and_key(tmp_path, text, expected):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(str(path))
    assert expected in message


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.toml")


def test_to_dict_round_trips_values():
    data = load_config().to_dict()
    assert data["leds"]["pins"] == [27, 17, 22, 23, 4, 14, 15, 18]
    assert data["camera"]["capture_target"] == "sdram"


def test_board_table_overrides_and_feeds_the_calibration(tmp_path):
    from smartflash.pipeline.calibration.board import spec_from_config

    config = load_config(write(tmp_path, "[calibration.board]\nsquare_mm = 25\n"
                                         "mirror_thickness_mm = 3\n"))
    spec = spec_from_config(config)
    assert spec.square_mm == 25.0 and spec.mirror_thickness_mm == 3.0
    assert spec.squares_x == 13 and config.calibration.poses == 6
    assert config.to_dict()["calibration"]["board"]["square_mm"] == 25.0
