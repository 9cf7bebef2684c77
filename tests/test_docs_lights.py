"""docs/lights.md agrees with the code: its worked example is what the appliance writes for
the nominal ring, and the format it describes is what the solver reads."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from smartflash.appliance.solving import lights_for
from smartflash.core.config import load_config
from smartflash.pipeline.photometry.lights import parse_lights

DOC = Path(__file__).resolve().parents[1] / "docs" / "lights.md"


def test_the_worked_example_is_the_nominal_ring():
    text = DOC.read_text()
    block = re.search(r"uncalibrated\ndevice:\n\n((?:    .*\n){8})", text).group(1)
    example = parse_lights(block, "docs/lights.md")
    directions, source = lights_for(load_config().rig, 8, None, 8)
    assert source == "nominal"
    assert np.allclose(example, directions, atol=1e-6)
    assert "0.000000 0.173785 0.984784" in text          # LED 0 worked by hand
    assert np.degrees(np.arccos(directions[:, 2])).round(1).tolist() == [10.0] * 8


def test_the_format_rules_hold():
    lights = parse_lights("# comment\n0, 0, 2\n\n1 0 1  # after\n0 1 1\n", "x")
    assert lights.shape == (3, 3) and lights[0].tolist() == [0.0, 0.0, 2.0]
