"""The viewer page in real browsers: Chromium and Firefox open it from file://, WebGL and the
2D fallback draw the relit object, and the picture matches what normal . light predicts.

The prediction is made here from the full-size result files (normal.npy, albedo.png), with the
page's fixed tone mapping (linear albedo x max(0, n . l), then sRGB), and compared per
quadrant with the canvas as the browser shows it (a screenshot of the element). At 1:1 the
screen's pixels are compared with the result's own pixels; a link with the view in its hash
opens on the same picture.
"""

from __future__ import annotations

import base64
import json
import os

import cv2
import numpy as np
import pytest
from browser import (
    WEBGL_FLAGS,
    ChromiumPage,
    FirefoxPage,
    chromium,
    console_errors,
    output_folder,
    page_until,
    wait_until,
)

from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.viewer.page import write_viewer
from smartflash.sim.session import render_session

LONG_SIDE = 512  # below the 648 px of the session, so the reduction is exercised too
TILE_SIZE = 256  # 3 x 2 full-resolution tiles
MODES = {  # name: (how the browser starts, URL query, renderer the page must pick)
    "chromium-webgl": ({"flags": WEBGL_FLAGS}, "", "webgl"),
    "chromium-2d-forced": ({"flags": WEBGL_FLAGS}, "?renderer=2d", "2d"),
    "chromium-2d-no-webgl": ({"flags": ("--disable-webgl", "--disable-gpu")}, "", "2d"),
    # Firefox draws WebGL only with a display (Xvfb: Mesa's llvmpipe); headless for the rest
    "firefox-webgl": ({"display": True}, "", "webgl"),
    "firefox-2d-forced": ({}, "?renderer=2d", "2d"),
    "firefox-2d-no-webgl": ({"prefs": {"webgl.disabled": True}}, "", "2d"),
}
LIGHTS = ((-0.55, 0.45), (0.6, -0.3))  # (x, y) of the light, set by dragging


@pytest.fixture(scope="module")
def display():
    """One virtual X display for the module's Firefox WebGL runs (None without Xvfb)."""
    import shutil

    from bidi import VirtualDisplay

    if shutil.which("Xvfb") is None:
        yield None
        return
    screen = VirtualDisplay()
    yield screen.name
    screen.stop()


def open_page(mode: str, display: str | None):
    """The browser of `mode` (MODES), started."""
    how, _, _ = MODES[mode]
    if mode.startswith("chromium"):
        return ChromiumPage(*how["flags"])
    if how.get("display"):
        if display is None:
            if os.environ.get("CI"):
                pytest.fail("Xvfb not found; .ci/run installs xvfb")
            pytest.skip("Xvfb not found: Firefox has no WebGL headless")
        return FirefoxPage(display=display)
    return FirefoxPage(prefs=how.get("prefs"))


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    folder = render_session(tmp_path_factory.mktemp("viewer") / "sphere", "sphere")
    solve_folder(folder, method="ls", depth=True)
    # the calibration as the light calibration writes it: LED positions with 1-sigma (mm)
    rig = json.loads((folder / "rig.json").read_text())
    for k, led in enumerate(rig["leds"]):
        led["uncertainty_mm"] = [0.1 + 0.05 * k, 0.2, 0.5]
    (folder / "calibration.json").write_text(json.dumps(rig))
    write_viewer(folder / "results", calibration=folder / "calibration.json",
                 long_side=LONG_SIDE, tile_size=TILE_SIZE)
    return folder


def _srgb(linear: np.ndarray) -> np.ndarray:
    x = np.clip(linear, 0.0, 1.0)
    return 255.0 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def _linear(codes: np.ndarray) -> np.ndarray:
    v = codes / 255.0
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def predicted_quadrants(results, light) -> np.ndarray:
    """Mean grey (0-255) of each quadrant (TL, TR, BL, BR) of the relit full-size result."""
    normal = np.load(results / "normal.npy")
    solved = np.load(results / "inliers.npy") >= 3
    albedo = _linear(cv2.imread(str(results / "albedo.png"))[..., ::-1].astype(float))
    shade = np.clip(normal @ np.asarray(light), 0.0, None) * solved
    return quadrants(_srgb(albedo * shade[..., None]).mean(axis=2))


def quadrants(grey: np.ndarray) -> np.ndarray:
    h, w = grey.shape
    return np.array([grey[:h // 2, :w // 2].mean(), grey[:h // 2, w // 2:].mean(),
                     grey[h // 2:, :w // 2].mean(), grey[h // 2:, w // 2:].mean()])


def canvas_picture(page) -> np.ndarray:
    """The relit canvas as the browser shows it (a screenshot of its box), RGB."""
    image = cv2.imdecode(np.frombuffer(page.element_png("#relight"), np.uint8), cv2.IMREAD_COLOR)
    return image[..., ::-1].astype(float)


def next_frame(page, frames: int) -> None:
    """Wait until the page has drawn past frame `frames` with no tile loading, and the frame
    is on screen."""
    page_until(page, f"window.smartflashViewer.frames > {frames} && "
                     "window.smartflashViewer.loading === 0")
    page.js("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))")


def settled(page) -> None:
    """Wait until every tile asked for is drawn."""
    page_until(page, "window.smartflashViewer.ready && window.smartflashViewer.loading === 0")
    next_frame(page, page.js("window.smartflashViewer.frames") - 1)


def drag_light(page, x: float, y: float) -> list[float]:
    """Drag from the centre to where the light (x, y) is, as the page maps the pointer."""
    rect = page.js("document.getElementById('relight').getBoundingClientRect().toJSON()")
    half = min(rect["width"], rect["height"]) / 2
    frames = page.js("window.smartflashViewer.frames")
    first = (round(x * half / 2), round(-y * half / 2))
    page.drag("#relight", [first, (round(x * half) - first[0], round(-y * half) - first[1])])
    next_frame(page, frames)
    return page.js("window.smartflashViewer.light")


@pytest.mark.slow
@pytest.mark.parametrize("mode", list(MODES))
def test_relit_canvas_matches_normal_dot_light(session, display, mode):
    _, query, renderer = MODES[mode]
    results = session / "results"
    out = output_folder("viewer")
    page = open_page(mode, display)
    try:
        page.open((results / "viewer" / "index.html").as_uri() + query)
        assert page_until(page, "window.smartflashViewer && window.smartflashViewer.ready") \
            is True
        assert page.js("window.smartflashViewer.renderer.name") == renderer
        size = page.js("[document.getElementById('relight').clientWidth, "
                       "document.getElementById('relight').clientHeight]")
        assert abs(size[0] / size[1] - 648 / 432) < 0.01 and size[0] > 648  # fits the page
        settled(page)   # magnified past the 324 px overview: the full-resolution tiles
        assert page.js("window.smartflashViewer.tilesShown") == 6
        first = canvas_picture(page)
        assert first.max() > 100, "relit canvas is blank"
        page.save_screenshot(out / f"viewer-{mode}-camera-light.png")
        pictures = [first]
        for x, y in LIGHTS:
            light = drag_light(page, x, y)
            z = np.sqrt(1 - x * x - y * y)
            assert np.allclose(light, [x, y, z], atol=0.01), light
            picture = canvas_picture(page)
            pictures.append(picture)
            measured = quadrants(picture.mean(axis=2))
            expected = predicted_quadrants(results, light)
            # the full-resolution tiles are JPEG (normals quality 95): their ringing at the
            # sphere's limb moves a quadrant's mean by up to about a code
            np.testing.assert_allclose(measured, expected, atol=1.25,
                                       err_msg=f"light {light}: quadrants differ")
            page.save_screenshot(out / f"viewer-{mode}-light-{x:+.2f}{y:+.2f}.png")
        # a drag changes the image, and the two lights light opposite sides
        for a, b in zip(pictures, pictures[1:], strict=False):
            assert np.abs(a - b).mean() > 3.0
        tl, _, _, br = quadrants(pictures[1].mean(axis=2))
        assert tl > br
        # the specular mode adds a lobe: the picture gets brighter, and the legend says so
        assert page.js("document.getElementById('legend').textContent").startswith(
            "Lambertian relighting")
        frames = page.js("window.smartflashViewer.frames")
        page.click("button[data-mode=specular]")
        page.js("(() => { for (const [id, v] of [['shininess', 4], ['specular', 0.8]]) {"
                " const s = document.getElementById(id); s.value = v;"
                " s.dispatchEvent(new Event('input')); } return true; })()")
        next_frame(page, frames)
        specular = canvas_picture(page)
        assert specular.mean() > pictures[-1].mean() + 2.0
        legend = page.js("document.getElementById('legend').textContent")
        assert legend.startswith("Lambertian + Blinn-Phong specular relighting") \
            and "0.80 \u00d7 max(0, n\u00b7h)^4" in legend, legend
        # specular enhancement turns the colour down (diffuse 0.3) under the same lobe, and
        # unsharp masking of the normals changes the relief's shading but not its mean much
        for name, check in (("enhance", lambda p: p.mean() < specular.mean() - 2.0),
                            ("unsharp", lambda p: np.abs(p - pictures[-1]).mean() > 0.3
                             and abs(p.mean() - pictures[-1].mean()) < 6.0)):
            frames = page.js("window.smartflashViewer.frames")
            page.click(f"button[data-mode={name}]")
            next_frame(page, frames)
            picture = canvas_picture(page)
            assert check(picture), (name, picture.mean(), specular.mean())
            page.save_screenshot(out / f"viewer-{mode}-{name}.png")
        assert page.js("document.getElementById('legend').textContent").startswith(
            "Normal unsharp masking")
        resources = page.js(  # every script, style sheet and picture is local
            "Array.from(document.querySelectorAll('script[src], link[href], img[src]'))"
            ".map(e => e.src || e.href)")
        assert len(resources) > 3, resources
        assert all(r.startswith(("file:", "data:")) for r in resources), resources
        assert page.errors() == []
    finally:
        page.quit()


@pytest.mark.slow
def test_views_panels_and_frames(session):
    """Every map view shows its picture, the panels carry the result's figures and the strip
    holds the ambient frame and one frame per LED, linked to the captured files."""
    results = session / "results"
    meta = json.loads((results / "result.json").read_text())
    driver = chromium(*WEBGL_FLAGS)
    try:
        driver.get((results / "viewer" / "index.html").as_uri())
        wait_until(driver, "window.smartflashViewer.ready")
        for view in ("normal", "albedo"):   # drawn from the tiles like the relit picture
            frames = driver.execute_script("return window.smartflashViewer.frames")
            driver.find_element("css selector", f"button[data-view={view}]").click()
            wait_until(driver, f"window.smartflashViewer.frames > {frames}")
            assert not driver.find_element("id", "map").is_displayed()
        for view in ("depth", "residual", "coverage"):   # overview pictures, placed by the view
            driver.find_element("css selector", f"button[data-view={view}]").click()
            image = driver.find_element("id", "map")
            assert image.is_displayed()
            assert wait_until(driver, "document.getElementById('map').complete && "
                                      "document.getElementById('map').naturalWidth") == 324
            canvas = driver.find_element("id", "relight")
            assert abs(image.size["width"] - canvas.size["width"]) <= 1
        driver.find_element("css selector", "button[data-view=relight]").click()
        quality = driver.find_element("id", "quality").text
        coverage = meta["solved_pixels"] / meta["mask_pixels"]
        assert f"{100 * coverage:.1f} %" in quality
        assert "method ls" in quality
        frames = driver.find_elements("css selector", "#frames figure")
        assert len(frames) == 1 + len(meta["images"])
        assert frames[0].text.startswith("ambient")
        links = [f.find_element("tag name", "a").get_attribute("href") for f in frames]
        assert links[1] == (session / meta["images"][0]).as_uri()
        # the strip fits the page: no sideways scrolling, every frame inside the window
        width = driver.execute_script("return document.documentElement.clientWidth")
        assert driver.execute_script("return document.documentElement.scrollWidth") <= width
        assert all(f.rect["x"] + f.rect["width"] <= width for f in frames)
        # the full maps are linked, with their sizes
        downloads = {a.text: a.get_attribute("href")
                     for a in driver.find_elements("css selector", "#downloads a")}
        assert downloads["normal.npy"] == (results / "normal.npy").as_uri()
        assert downloads["albedo.png"] == (results / "albedo.png").as_uri()
        leds = driver.find_elements("css selector", "#leds circle")
        assert len(leds) >= len(meta["images"])
        ellipses = driver.find_elements("css selector", "#leds ellipse")
        assert len(ellipses) == len(meta["images"])   # one 1-sigma ellipse per LED
        widths = [float(e.get_attribute("rx")) for e in ellipses]
        assert widths == sorted(widths) and widths[-1] > widths[0]   # sigma_x grows with k
        note = driver.find_element("id", "leds-note").text
        assert "Ellipses: 1\u03c3 \u00d7" in note and "x right, y up" in note
        assert "down" not in note and "down" not in driver.find_element("id", "leds").text
        rows = driver.find_elements("css selector", "#led-table tr")
        assert len(rows) == 1 + len(meta["images"])
        assert rows[1].text.split()[4] == f"{np.sqrt(0.1 ** 2 + 0.2 ** 2 + 0.5 ** 2):.2f}"
        driver.save_screenshot(str(output_folder("viewer") / "viewer-page.png"))
        assert console_errors(driver) == []
    finally:
        driver.quit()


@pytest.fixture(scope="module")
def patterned(session, tmp_path_factory):
    """The sphere's result with detail at every pixel (normals and albedo ripple with a period
    of about 5 pixels), which the half-size overview cannot show."""
    import shutil

    results = tmp_path_factory.mktemp("pattern") / "results"
    shutil.copytree(session / "results", results, ignore=shutil.ignore_patterns("viewer"))
    solved = np.load(results / "inliers.npy") >= 3
    h, w = solved.shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    normal = np.dstack([0.35 * np.sin(1.3 * x), 0.35 * np.sin(1.1 * y), np.ones_like(x)])
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    np.save(results / "normal.npy", (normal * solved[..., None]).astype(np.float32))
    grey = np.round(128 + 60 * np.sin(1.2 * x + 0.7 * y)) * solved
    cv2.imwrite(str(results / "albedo.png"), np.dstack([grey] * 3).astype(np.uint8))
    write_viewer(results, session, long_side=LONG_SIDE, tile_size=TILE_SIZE)
    return results


def _coded_normals(results) -> np.ndarray:
    """normal.npy as the page's 8-bit codes (n + 1) / 2, RGB, 0 where unsolved."""
    normal = np.load(results / "normal.npy")
    solved = np.load(results / "inliers.npy") >= 3
    return np.round((normal + 1) * 127.5) * solved[..., None]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["chromium-webgl", "chromium-2d-forced"])
def test_one_to_one_shows_the_full_resolution_pixels(patterned, mode):
    """Zoomed (wheel, then 1:1) the normal view shows normal.npy's own pixels through the
    JPEG tiles: far closer to them than the overview's pixels, magnified, would be."""
    _, query, _ = MODES[mode]
    results = patterned
    page = open_page(mode, None)
    try:
        page.open((results / "viewer" / "index.html").as_uri() + query)
        settled(page)
        fit = page.js("window.smartflashViewer.zoom")
        page.wheel("#relight", -300)
        page_until(page, f"window.smartflashViewer.zoom > {fit * 1.2}")
        zoom = page.js("window.smartflashViewer.zoom")
        middle = page.js("window.smartflashViewer.toClient(324, 216)")
        page.pinch(middle, 60, 120)   # two fingers moved apart: about twice the zoom
        pinched = page_until(page, f"window.smartflashViewer.zoom > {zoom * 1.5} && "
                                   "window.smartflashViewer.zoom")
        assert pinched < zoom * 2.5
        page.click("#zoom-one")
        page.click("button[data-view=normal]")
        settled(page)
        assert page.js("window.smartflashViewer.zoom") == 1
        centre = page.js("window.smartflashViewer.centre")
        width, height = page.js("window.smartflashViewer.css()")
        x0, y0 = centre[0] - width / 2, centre[1] - height / 2
        assert x0 == round(x0) and y0 == round(y0)   # pixel edges on screen pixels
        shown = canvas_picture(page)
        page.save_screenshot(output_folder("viewer") / f"viewer-{mode}-one-to-one.png")
        truth = _coded_normals(results)
        h, w = truth.shape[:2]
        region = shown[max(0, -int(y0)):max(0, -int(y0)) + h, max(0, -int(x0)):max(0, -int(x0)) + w]
        top, left = max(0, int(y0)), max(0, int(x0))
        truth = truth[top:top + region.shape[0], left:left + region.shape[1]]
        solved = truth.sum(axis=2) > 0
        # the overview (1/2), magnified by pixel repetition: what a page without tiles shows
        small = cv2.resize(np.load(results / "normal.npy"), (w // 2, h // 2),
                           interpolation=cv2.INTER_AREA)
        small /= np.maximum(np.linalg.norm(small, axis=2, keepdims=True), 1e-6)
        magnified = np.round((np.repeat(np.repeat(small, 2, 0), 2, 1) + 1) * 127.5)
        magnified = magnified[top:top + region.shape[0], left:left + region.shape[1]]
        error = np.abs(region - truth)[solved].mean()
        coarse = np.abs(magnified - truth)[solved].mean()
        assert error < 3.0, error           # JPEG quality 95, 4:4:4
        assert error < 0.25 * coarse, (error, coarse)
        assert page.errors() == []
    finally:
        page.quit()


@pytest.mark.slow
def test_a_link_reproduces_the_view_and_a_snapshot_downloads_it(session):
    """The light, mode and view come from the URL's hash, the page keeps the hash up to date
    as one pans and relights, and the updated link opens on the same picture."""
    results = session / "results"
    url = (results / "viewer" / "index.html").as_uri()
    page = open_page("chromium-webgl", None)
    try:
        page.open(url + "#view=relight&mode=specular&light=-0.400,0.300&zoom=3.000"
                  "&centre=200.0,150.0&ks=0.70&shininess=30")
        settled(page)
        got = page.js("(s => [s.mode, s.light, s.zoom, s.centre, s.specular, s.shininess])"
                      "(window.smartflashViewer)")
        assert got[0] == "specular" and np.allclose(got[1][:2], [-0.4, 0.3])
        assert got[2] == 3 and got[3] == [200, 150] and got[4:] == [0.7, 30]
        assert "0.70 \u00d7 max(0, n\u00b7h)^30" in page.js(
            "document.getElementById('legend').textContent")
        # pan with the hand tool: the centre moves against the drag
        page.click("button[data-tool=pan]")
        start = page.js("window.smartflashViewer.toClient(200, 150)")
        page.drag_points([start, (start[0] + 30, start[1] + 15), (start[0] + 60, start[1] + 30)])
        settled(page)
        assert np.allclose(page.js("window.smartflashViewer.centre"), [180, 140], atol=0.5)
        page.click("button[data-mode=enhance]")
        page.click("button[data-tool=light]")
        frames = page.js("window.smartflashViewer.frames")
        page.drag("#relight", [(40, -30), (40, -30)])
        next_frame(page, frames)
        link = page.js("window.location.href")
        assert "mode=enhance" in link and "centre=180.0,140.0" in link
        before = canvas_picture(page)
        page.click("#snapshot")
        snap = page_until(page, "window.smartflashViewer.snapshot")
        assert snap["bytes"] > 1000 and snap["name"].endswith("-relight-enhance.png")
        assert [snap["width"], snap["height"]] == page.js("window.smartflashViewer.css()")
        uri = page.js("fetch(window.smartflashViewer.snapshot.url).then(r => r.blob()).then("
                      "b => new Promise(done => { const f = new FileReader(); "
                      "f.onload = () => done(f.result); f.readAsDataURL(b); }))")
        png = cv2.imdecode(np.frombuffer(base64.b64decode(uri.split(",", 1)[1]), np.uint8),
                           cv2.IMREAD_COLOR)[..., ::-1].astype(float)
        top = png.shape[0] // 2   # above the scale bar drawn into it
        assert np.abs(png[:top] - before[:top]).max() <= 1.0
        page.open("about:blank")
        page.open(link)
        settled(page)
        after = canvas_picture(page)
        assert np.abs(after - before).max() <= 1.0
        assert page.errors() == []
    finally:
        page.quit()
