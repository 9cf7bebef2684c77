"""A headless Chromium for the page tests: Debian's `chromium` and `chromium-driver` through
Selenium, with software WebGL (SwiftShader) so the result does not depend on the release.

Without the browser the tests skip, except under CI (CI set), where .ci/run installs it and a
missing browser is a failure. Screenshots go to `output_folder()`: SMARTFLASH_TEST_OUT, else
test-out/ in the repository, for a person to look at.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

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
        pytest.fail(f"{reason}; .ci/run installs chromium, chromium-driver and selenium")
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


def console_errors(driver) -> list[str]:
    """Browser log entries at error level (console.error, uncaught exceptions, failed loads)."""
    return [entry["message"] for entry in driver.get_log("browser")
            if entry["level"] == "SEVERE"]
