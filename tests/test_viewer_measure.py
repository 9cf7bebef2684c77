"""Measuring in the viewer: the twin's relief plate, solved with its calibration (near lights,
depth in mm), measured by dragging lines in headless Chromium.

The plate's engraving has a straight groove 104 mm long (sim/library.py `_engraving`: from
8 to 112 mm across the 120 mm plate, 70 mm below its top edge, so at plate y = -30 mm); the
test drags along it from where the scene's pose and the true K put its ends in the image,
and the page's length, back-projected through the calibration at the measured depth, must be
within 2 % of 104 mm. A short line across the groove shows its dip in the depth profile.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from browser import WEBGL_FLAGS, ChromiumPage, FirefoxPage, output_folder, page_until

from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.viewer.page import write_viewer
from smartflash.sim.session import render_session

GROOVE_MM = ((-52.0, -30.0), (52.0, -30.0))   # the line's ends on the plate (x right, y up)
ACROSS_MM = ((10.0, -26.0), (10.0, -34.0))    # 8 mm across the groove


@pytest.fixture(scope="module")
def relief(tmp_path_factory):
    folder = render_session(tmp_path_factory.mktemp("measure") / "relief", "relief")
    solve_folder(folder, folder / "results", method="near", calibration=folder / "rig.json")
    write_viewer(folder / "results", calibration=folder / "rig.json", tile_size=256)
    return folder


def image_point(rig: dict, plate_mm: tuple[float, float]) -> tuple[float, float]:
    """Where a point of the plate's surface is in the image: the page's continuous pixel
    coordinates (pixel i spans [i, i + 1), so OpenCV's centre convention + 0.5)."""
    pose = rig["scene"]["object_to_camera"]
    p = np.asarray(pose["R"]) @ np.array([plate_mm[0], plate_mm[1], 0.0]) \
        + np.asarray(pose["t_mm"])
    K = np.asarray(rig["K"])
    return (K[0, 0] * p[0] / p[2] + K[0, 2] + 0.5, K[1, 1] * p[1] / p[2] + K[1, 2] + 0.5)


def drag_line(page, rig: dict, ends) -> dict:
    """Drag the measuring tool from one plate point to the other; the page's measurement."""
    a, b = (page.js(f"window.smartflashViewer.toClient({x}, {y})")
            for x, y in (image_point(rig, end) for end in ends))
    steps = [(a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t) for t in (0, 0.5, 1)]
    page.drag_points(steps)
    return page_until(page, "window.smartflashViewer.measure")


@pytest.mark.slow
@pytest.mark.parametrize("browser", ["chromium", "firefox"])   # Firefox headless
def test_a_length_along_the_relief_groove_is_within_2_percent(relief, browser):
    rig = json.loads((relief / "rig.json").read_text())
    page = ChromiumPage(*WEBGL_FLAGS) if browser == "chromium" else FirefoxPage()
    try:
        page.open((relief / "results" / "viewer" / "index.html").as_uri())
        page_until(page, "window.smartflashViewer.ready && window.smartflashViewer.loading === 0"
                         " && window.smartflashViewer.depthReady")
        scale = page.js("window.smartflashViewer.scaleBar")
        assert scale["units"] == "mm" and scale["css"] > 20
        assert "mm" in page.js("document.getElementById('scalebar-label').textContent")
        page.click("button[data-tool=measure]")
        measured = drag_line(page, rig, GROOVE_MM)
        truth = float(np.hypot(*np.subtract(GROOVE_MM[1], GROOVE_MM[0])))
        assert measured["units"] == "mm"
        assert abs(measured["length"] - truth) <= 0.02 * truth, measured["length"]
        readout = page.js("document.getElementById('measure-readout').textContent")
        assert f"Length {measured['length']:.2f} mm" in readout
        page.save_screenshot(output_folder("viewer") / f"viewer-{browser}-measure-groove.png")
        # across the groove: the length, and the dip of the profile in the middle
        across = drag_line(page, rig, ACROSS_MM)
        assert abs(across["length"] - 8.0) <= 0.02 * 8.0, across["length"]
        heights = np.array([p[1] if p else np.nan
                            for p in page.js("window.smartflashViewer.profile")])
        middle = np.nanmin(heights[80:121])
        rim = np.nanmedian(np.r_[heights[:40], heights[-40:]])
        assert rim - middle > 0.15, (rim, middle)   # 0.6 mm deep, 1.2 mm wide
        page.save_screenshot(output_folder("viewer") / f"viewer-{browser}-measure-profile.png")
        # the values under the pointer: normal, albedo and the depth in mm
        x, y = page.js("window.smartflashViewer.toClient(324, 150)")
        page.drag_points([(x, y), (x + 1, y)])
        text = page.js("document.getElementById('pointer').textContent")
        assert "normal (" in text and "albedo sRGB (" in text and " mm" in text, text
        depth = page.js("window.smartflashViewer.pointer.depth")
        assert abs(depth - 300.0) < 3.0, depth   # the plate is 300 mm from the camera
        assert page.errors() == []
    finally:
        page.quit()
