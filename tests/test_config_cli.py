"""`smartflash config`: defaults print, files check with a clear verdict."""

from __future__ import annotations

import tomllib

from smartflash.cli import main


def test_defaults_print_as_valid_toml(capsys):
    assert main(["config"]) == 0
    data = tomllib.loads(capsys.readouterr().out)
    assert data["leds"]["pins"] == [27, 17, 22, 23, 4, 14, 15, 18]


def test_check_reports_ok_and_errors(tmp_path, capsys):
    good = tmp_path / "good.toml"
    good.write_text("[leds]\nmax_on_s = 1.5\n")
    assert main(["config", "--check", str(good)]) == 0
    assert capsys.readouterr().out.strip() == f"{good}: OK"
    bad = tmp_path / "bad.toml"
    bad.write_text("[leds]\nmax_on = 1.5\n")
    assert main(["config", "--check", str(bad)]) == 2
    assert f"{bad}: unknown key leds.max_on" in capsys.readouterr().err
