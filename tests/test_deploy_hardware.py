"""Every printable part renders to a closed STL with Debian's openscad; BOM and wiring agree."""

from __future__ import annotations

import csv
import re
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from smartflash.core.config import load_config

REPO = Path(__file__).resolve().parents[1]
HARDWARE = REPO / "hardware"
PARTS = sorted(HARDWARE.glob("*.scad"))          # hardware/lib/ holds includes, not parts
FAST = ["-D", "$fn=16"]                          # coarse circles: same shapes, quick render

needs_openscad = pytest.mark.skipif(shutil.which("openscad") is None,
                                    reason="openscad missing (CI installs Debian's openscad)")


def render(part: Path, out: Path, *defines: str) -> subprocess.CompletedProcess[str]:
    args = [a for d in defines for a in ("-D", d)]
    return subprocess.run(["openscad", "-o", str(out), *FAST, *args, str(part)],
                          capture_output=True, text=True, timeout=120)


def triangles(stl: Path) -> list[tuple[tuple[str, str, str], ...]]:
    """Triangles of an ASCII STL, vertices as the exact text openscad wrote."""
    out, current = [], []
    for line in stl.read_text().splitlines():
        words = line.split()
        if words[:1] == ["vertex"]:
            current.append(tuple(words[1:4]))
            if len(current) == 3:
                out.append(tuple(current))
                current = []
    return out


def open_edges(tris) -> int:
    """Edges not shared by exactly two triangles: 0 for a closed, manifold surface."""
    edges = Counter(frozenset(pair) for t in tris for pair in ((t[0], t[1]), (t[1], t[2]),
                                                               (t[2], t[0])))
    return sum(count != 2 for count in edges.values())


def extent(tris, axis: int) -> float:
    values = [float(v[axis]) for t in tris for v in t]
    return max(values) - min(values)


def test_parts_are_listed():
    names = {p.stem for p in PARTS}
    assert {"lens_ring", "hotshoe_base", "hotshoe_deck", "hotshoe_lid"} <= names


@needs_openscad
@pytest.mark.slow
@pytest.mark.parametrize("part", PARTS, ids=lambda p: p.stem)
def test_part_renders_to_a_closed_stl(part, tmp_path):
    stl = tmp_path / f"{part.stem}.stl"
    result = render(part, stl)
    assert result.returncode == 0, result.stderr
    assert "WARNING" not in result.stderr, result.stderr
    tris = triangles(stl)
    assert len(tris) > 100
    assert open_edges(tris) == 0
    assert "Volumes:         2" in result.stderr    # one solid (CGAL counts the outside too)


@needs_openscad
@pytest.mark.slow
def test_lens_ring_follows_its_parameters(tmp_path):
    stl = tmp_path / "ring.stl"
    result = render(HARDWARE / "lens_ring.scad", stl, "filter_thread_d=77", "led_circle_r=52",
                    "thread_length=4")
    assert result.returncode == 0, result.stderr
    tris = triangles(stl)
    # outer radius: LED circle + the star's pocket (20.4/2) + margin (3); thickness: the
    # pocket (star 1.6 + optic 11 - 4 proud) + floor 3 = 11.6, plus the thread's 4
    assert extent(tris, 0) == pytest.approx(2 * (52 + 10.2 + 3), rel=1e-3)
    assert extent(tris, 2) == pytest.approx(15.6, abs=0.05)
    # the thread's crest sits at the thread diameter less the clearance
    crest = max(float(x) ** 2 + float(y) ** 2 for t in tris for x, y, z in t if float(z) > 12.1)
    assert crest ** 0.5 == pytest.approx(77 / 2 - 0.15, abs=0.05)


@needs_openscad
@pytest.mark.slow
def test_lens_ring_cross_polarised_kit_adds_keyed_film_recesses(tmp_path):
    stl = tmp_path / "kit.stl"
    result = render(HARDWARE / "lens_ring.scad", stl, "polariser=true", "film_size=23")
    assert result.returncode == 0, result.stderr
    assert "WARNING" not in result.stderr, result.stderr
    tris = triangles(stl)
    assert open_edges(tris) == 0
    # outer radius: LED circle + half the film recess (23 / 2) + margin 3, and the tick at
    # 3 o'clock stands 2 mm proud of the rim
    points = {(float(x), float(y), float(z)) for t in tris for x, y, z in t}
    assert min(y for x, y, z in points) == pytest.approx(-(45 + 11.5 + 3), abs=0.01)
    assert extent(tris, 0) == pytest.approx(45 + 11.5 + 3 + 45 + 11.5 + 3 + 2, rel=1e-3)
    # the LED 0 recess's key flat: at y = 45 + 11.5 - 2, 0.5 mm deep
    assert any(abs(y - 54.5) < 0.01 and abs(z - 0.5) < 0.01 for x, y, z in points)
    too_big = render(HARDWARE / "lens_ring.scad", tmp_path / "no.stl", "polariser=true",
                     "film_size=40")
    assert too_big.returncode != 0 and "neighbouring windows would merge" in too_big.stderr


@needs_openscad
def test_lens_ring_seats_lean_toward_the_axis(tmp_path):
    """LED 0's pocket (12 o'clock, +y) leans with the LED's aim, atan(45 / 255) = 10 deg: its
    floor's inner edge lies deeper (toward the lens) than its outer edge by the pocket's
    width times sin(10 deg); with aim_distance=0 the floor is flat."""
    def floor_edges(*defines):
        stl = tmp_path / "seat.stl"
        assert render(HARDWARE / "lens_ring.scad", stl, *defines).returncode == 0
        points = {(float(x), float(y), float(z)) for t in triangles(stl) for x, y, z in t}
        inner = [z for x, y, z in points if abs(x) < 0.5 and 30 < y < 38 and 5 < z < 11]
        outer = [z for x, y, z in points if abs(x) < 0.5 and 52 < y < 57 and 5 < z < 11]
        return float(np.mean(inner)), float(np.mean(outer))

    inner, outer = floor_edges()
    assert inner - outer == pytest.approx(20.4 * np.sin(np.arctan(45 / 255)), abs=0.3)
    inner, outer = floor_edges("aim_distance=0")
    assert inner == pytest.approx(outer, abs=0.01) == pytest.approx(8.6, abs=0.01)


@needs_openscad
def test_lens_ring_refuses_leds_that_cut_into_the_thread(tmp_path):
    result = render(HARDWARE / "lens_ring.scad", tmp_path / "bad.stl", "filter_thread_d=82")
    assert result.returncode != 0 and "led_circle_r too small" in result.stderr


def test_bom_totals_add_up():
    with open(HARDWARE / "bom.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert {"part", "quantity", "unit_cost", "total"} <= set(rows[0])
    items = [r for r in rows if r["part"] != "TOTAL"]
    for row in items:
        assert float(row["total"]) == pytest.approx(int(row["quantity"]) * float(row["unit_cost"]),
                                                    abs=0.005), row["part"]
    (total,) = [r for r in rows if r["part"] == "TOTAL"]
    assert float(total["total"]) == pytest.approx(sum(float(r["total"]) for r in items),
                                                  abs=0.01)
    by_part = {r["part"]: int(r["quantity"]) for r in items}
    leds = len(load_config(HARDWARE / "new-build.toml").leds.pins)
    for needed in ("white power LED", "optic", "LED driver", "R_SET resistor", "EN resistor",
                   "EN pull-down"):
        (quantity,) = [q for p, q in by_part.items() if p.startswith(needed)]
        assert quantity == leds, needed


BCM_TO_HEADER = {2: 3, 3: 5, 4: 7, 5: 29, 6: 31, 7: 26, 8: 24, 9: 21, 10: 19, 11: 23, 12: 32,
                 13: 33, 14: 8, 15: 10, 16: 36, 17: 11, 18: 12, 19: 35, 20: 38, 21: 40, 22: 15,
                 23: 16, 24: 18, 25: 22, 26: 37, 27: 13}


def wiring_rows(title: str) -> list[list[str]]:
    """The table rows under the heading `title` in hardware/wiring.md."""
    text = (HARDWARE / "wiring.md").read_text()
    section = text.split(f"## {title}", 1)[1].split("\n## ", 1)[0]
    return [[c.strip() for c in line.strip("|").split("|")]
            for line in section.splitlines()
            if line.startswith("|") and re.match(r"\|\s*\d", line)]


@pytest.mark.parametrize("title,config", [
    ("Pin map for a new build", HARDWARE / "new-build.toml"),
    ("Prototype pin map", None),
])
def test_wiring_tables_match_the_configs(title, config, monkeypatch):
    from smartflash.core import config as config_module

    monkeypatch.delenv(config_module.ENV_VAR, raising=False)
    monkeypatch.setattr(config_module, "SYSTEM_CONFIG", Path("/nonexistent/config.toml"))
    pins = load_config(config).leds.pins
    rows = wiring_rows(title)
    assert [int(r[0]) for r in rows] == list(range(len(pins)))
    assert [int(r[1]) for r in rows] == list(pins)
    assert [int(r[2]) for r in rows] == [BCM_TO_HEADER[p] for p in pins]


def test_the_xsync_wiring_names_the_configured_pin_and_its_header_pin():
    pin = load_config(None).capture.xsync_pin
    section = (HARDWARE / "wiring.md").read_text().split("## X-sync input", 1)[1]
    section = section.split("\n## ", 1)[0]
    assert f"| XSYNC | J1.{BCM_TO_HEADER[pin]} (BCM {pin})," in section
    assert "xsync_pin_d" in (HARDWARE / "lib" / "hotshoe_box.scad").read_text()
    for config in (None, HARDWARE / "new-build.toml", HARDWARE / "prototype-leds.toml"):
        loaded = load_config(config)
        assert loaded.capture.xsync_pin not in loaded.leds.pins
