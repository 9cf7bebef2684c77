"""The command line: every subcommand discovered, only the chosen one imported."""

from __future__ import annotations

import subprocess
import sys

from smartflash.cli import build_parser, command_modules, main


def test_every_module_is_a_subcommand(capsys):
    commands = command_modules()
    assert {"capture", "solve", "run", "simulate", "calibrate", "leds-off"} <= set(commands)
    assert commands["leds-off"] == "leds_off"
    parser = build_parser()
    subparsers = next(a for a in parser._actions if a.dest == "command")
    assert set(subparsers.choices) == set(commands)


def test_a_subcommand_imports_only_its_own_module():
    code = ("import sys; from smartflash.cli import main; main(['config', '--check']); "
            "print(sorted(m for m in sys.modules if m.startswith('smartflash.cli.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip().splitlines()[-1]
    assert out == "['smartflash.cli.config']"


def test_no_command_prints_help(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out
