"""The browsers of the page tests: Debian's `chromium` and `chromium-driver` through Selenium,
with software WebGL (SwiftShader) so the result does not depend on the release, and Debian's
`firefox-esr` over its own WebDriver BiDi (bidi.py). `ChromiumPage` and `FirefoxPage` give a
test the same few calls in both.

Without a browser the tests skip, except under CI (CI set), where .ci/run installs it and a
missing browser is a failure. Screenshots go to `output_folder()`: SMARTFLASH_TEST_OUT, else
test-out/ in the repository, for a person to look at.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from pathlib import Path
from typing import Any

import pytest

BROWSERS = ("chromium", "chromium-browser", "google-chrome")
WEBGL_FLAGS = ("--use-gl=swiftshader", "--enable-unsafe-swiftshader")
ROOT = Path(__file__).resolve().parents[1]


def output_folder(*parts: str) -> Path:
    folder = Path(os.environ.get("SMARTFLASH_TEST_OUT", ROOT / "test-out"), *parts)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _missing(reason: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"{reason}; .ci/run installs chromium, chromium-driver, firefox-esr, xvfb "
                    "and selenium")
    pytest.skip(reason)


def chromium(*flags: str, size: tuple[int, int] = (1400, 1700)):
    """A Selenium driver of headless Chromium with `flags`; the browser log is kept."""
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        _missing("selenium is not installed")
    binary = next((shutil.which(name) for name in BROWSERS if shutil.which(name)), None)
    driver_path = shutil.which("chromedriver")
    if binary is None or driver_path is None:
        _missing("chromium or chromedriver not found")
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in ("--headless", "--no-sandbox", "--disable-dev-shm-usage",
                 f"--window-size={size[0]},{size[1]}", "--force-device-scale-factor=1",
                 *flags):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=options, service=Service(driver_path))


def wait_until(driver, script: str, timeout_s: float = 20.0):
    """Poll a JavaScript expression until it is truthy; its value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = driver.execute_script(f"return {script};")
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {script}")


def page_until(page, script: str, timeout_s: float = 20.0):
    """wait_until for a ChromiumPage or FirefoxPage; an error of the browser while a page
    is being replaced (a click that navigates) counts as not yet."""
    deadline = time.monotonic() + timeout_s
    error: Exception | None = None
    while time.monotonic() < deadline:
        try:
            value = page.js(script)
        except Exception as err:  # noqa: BLE001  (Selenium's or BiDi's, whichever browser)
            error, value = err, None
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {script} (last error: {error})")


def console_errors(driver) -> list[str]:
    """Browser log entries at error level (console.error, uncaught exceptions, failed loads)."""
    return [entry["message"] for entry in driver.get_log("browser")
            if entry["level"] == "SEVERE"]


class ChromiumPage:
    """The calls a page test makes, on headless Chromium with `flags` (Selenium)."""

    name = "chromium"

    def __init__(self, *flags: str, size: tuple[int, int] = (1400, 1700)) -> None:
        self.driver = chromium(*flags, size=size)

    def open(self, url: str) -> None:
        self.driver.get(url)

    def js(self, expression: str) -> Any:
        """The value of a JavaScript expression (awaited if a promise)."""
        return self.driver.execute_script(f"return {expression};")

    def element_png(self, css: str) -> bytes:
        return self.driver.find_element("css selector", css).screenshot_as_png

    def click(self, css: str) -> None:
        self.driver.find_element("css selector", css).click()

    def drag(self, css: str, moves: list[tuple[int, int]]) -> None:
        """Press at the element's centre, move by each (dx, dy) in turn, release."""
        from selenium.webdriver.common.action_chains import ActionChains

        chain = ActionChains(self.driver).move_to_element(
            self.driver.find_element("css selector", css)).click_and_hold()
        for dx, dy in moves:
            chain = chain.move_by_offset(dx, dy)
        chain.release().perform()

    def drag_points(self, points: list[tuple[float, float]]) -> None:
        """Press at the first viewport point (CSS pixels), move through the others, release."""
        from selenium.webdriver.common.action_chains import ActionChains

        chain = ActionChains(self.driver)
        pointer = chain.w3c_actions.pointer_action
        pointer.move_to_location(round(points[0][0]), round(points[0][1]))
        pointer.pointer_down()
        for x, y in points[1:]:
            pointer.move_to_location(round(x), round(y))
        pointer.pointer_up()
        chain.perform()

    def pinch(self, centre: tuple[float, float], start: float, end: float, steps: int = 6
              ) -> None:
        """Two touch points on a horizontal line through `centre` (viewport CSS pixels),
        `start` apart, moved apart to `end`, lifted."""
        from selenium.webdriver.common.actions import interaction
        from selenium.webdriver.common.actions.action_builder import ActionBuilder

        builder = ActionBuilder(self.driver)
        fingers = [builder.add_pointer_input(interaction.POINTER_TOUCH, f"finger{k}")
                   for k in (1, 2)]
        for k in range(steps + 1):
            half = (start + (end - start) * k / steps) / 2
            for finger, side in zip(fingers, (-1, 1), strict=True):
                finger.create_pointer_move(x=round(centre[0] + side * half),
                                           y=round(centre[1]), origin="viewport")
                if k == 0:
                    finger.create_pointer_down(button=0)
        for finger in fingers:
            finger.create_pointer_up(button=0)
        builder.perform()

    def wheel(self, css: str, delta_y: int) -> None:
        """One mouse-wheel turn of `delta_y` over the element's centre."""
        from selenium.webdriver.common.action_chains import ActionChains, ScrollOrigin

        origin = ScrollOrigin.from_element(self.driver.find_element("css selector", css))
        ActionChains(self.driver).scroll_from_origin(origin, 0, delta_y).perform()

    def save_screenshot(self, path: Path) -> None:
        self.driver.save_screenshot(str(path))

    def errors(self) -> list[str]:
        return console_errors(self.driver)

    def quit(self) -> None:
        self.driver.quit()


class FirefoxPage:
    """The calls a page test makes, on Firefox over WebDriver BiDi (bidi.py): headless, or on
    the X `display` (a VirtualDisplay) where the test needs WebGL."""

    name = "firefox"

    def __init__(self, prefs: dict[str, Any] | None = None, display: str | None = None,
                 size: tuple[int, int] = (1400, 1700)) -> None:
        from bidi import Firefox, firefox_binary

        binary = firefox_binary()
        if binary is None:
            _missing("firefox not found (Debian's firefox-esr)")
        try:
            import websocket  # noqa: F401  (websocket-client)
        except ImportError:
            _missing("websocket-client is not installed")
        self.browser = Firefox(binary, size, prefs, display)

    def open(self, url: str) -> None:
        self.browser.navigate(url)

    def js(self, expression: str) -> Any:
        return self.browser.evaluate(expression)

    def _rect(self, css: str) -> dict[str, float]:
        return self.js(f"(() => {{ const r = document.querySelector({css!r})"
                       ".getBoundingClientRect(); return {x: r.x, y: r.y, width: r.width, "
                       "height: r.height}; })()")

    def element_png(self, css: str) -> bytes:
        """The element's box, at whole pixels where the layout snaps it (a box at y = 110.6
        is drawn from row 111)."""
        rect = self._rect(css)
        return self.browser.screenshot({"x": round(rect["x"]), "y": round(rect["y"]),
                                        "width": round(rect["width"]),
                                        "height": round(rect["height"])})

    def _centre(self, css: str) -> tuple[int, int]:
        """The element's in-view centre point (WebDriver: the floor of its box's middle)."""
        rect = self._rect(css)
        return (math.floor(rect["x"] + rect["width"] / 2),
                math.floor(rect["y"] + rect["height"] / 2))

    def click(self, css: str) -> None:
        x, y = self._centre(css)
        self.browser.pointer([{"type": "pointerMove", "x": x, "y": y},
                              {"type": "pointerDown", "button": 0},
                              {"type": "pointerUp", "button": 0}])

    def drag(self, css: str, moves: list[tuple[int, int]]) -> None:
        """As ChromiumPage.drag."""
        x, y = self._centre(css)
        actions = [{"type": "pointerMove", "x": x, "y": y},
                   {"type": "pointerDown", "button": 0}]
        for dx, dy in moves:
            x, y = x + dx, y + dy
            actions.append({"type": "pointerMove", "x": x, "y": y})
        self.browser.pointer([*actions, {"type": "pointerUp", "button": 0}])

    def drag_points(self, points: list[tuple[float, float]]) -> None:
        """As ChromiumPage.drag_points."""
        actions = [{"type": "pointerMove", "x": round(points[0][0]), "y": round(points[0][1])},
                   {"type": "pointerDown", "button": 0}]
        actions += [{"type": "pointerMove", "x": round(x), "y": round(y)} for x, y in points[1:]]
        self.browser.pointer([*actions, {"type": "pointerUp", "button": 0}])

    def save_screenshot(self, path: Path) -> None:
        path.write_bytes(self.browser.screenshot())

    def errors(self) -> list[str]:
        return self.browser.errors()

    def quit(self) -> None:
        self.browser.quit()
