"""Benchmark of the viewer page's cost at the camera's full 18 MP (targets: <= 1.5 s added to
the solve, <= 15 MB a session).

Renders bench_solve's 8 synthetic 5184x3456 JPEGs (textured relief, noise) and solves them in
this process with `--method ls --depth` as the appliance's solve worker does, twice (float
maps, the desktop's default, and the compact PNG maps, the device's), asking the solve for the
maps reduced for the viewer (`viewer_side`), then writes the viewer from them. What the viewer
adds to the solve: the frames' small pictures made while decoding (maps.frame_picture, CPU of
the decode threads that made them, counted as wall too), the reduction inside the writing
step (timed around viewer.reduced.from_solution and Reduced.add_depth) and write_viewer; wall
and CPU (all threads: process time) are printed for each, write_viewer as the fastest of
--repeats runs (the machine may be shared). Then the viewer's size by file, write_viewer
from the result files (what `smartflash report` does after the fact) and `smartflash
report`'s wall time in a fresh process. Last, the page in headless Chromium (Debian's
chromium and chromedriver through Selenium, software WebGL as the tests use; skipped without
them): the time from navigation to its first relit frame (target <= 2 s), and at 1:1 in the
middle of the picture the time until the full-resolution tiles it needs are drawn. Usage:
    python bench/bench_viewer.py [--width 5184 --height 3456] [--keep DIR] [--repeats 3]
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from bench_solve import bench_folder, measure_cases, render

from smartflash.pipeline.photometry import api, stack
from smartflash.pipeline.viewer import reduced
from smartflash.pipeline.viewer.page import DEFAULT_LONG_SIDE, write_viewer

TARGET_S = 1.5
TARGET_MB = 15.0
TARGET_FIRST_FRAME_S = 2.0


class Clock:
    """Wall and CPU seconds spent inside the wrapped functions; CPU of the whole process, or
    of the calling thread (`thread`: for calls made while other threads work)."""

    def __init__(self, thread: bool = False) -> None:
        self.wall = self.cpu = 0.0
        self.cpu_time = time.thread_time if thread else time.process_time

    def wrap(self, fn: Callable) -> Callable:
        def timed(*args, **kwargs):
            t, c = time.perf_counter(), self.cpu_time()
            try:
                return fn(*args, **kwargs)
            finally:
                self.wall += time.perf_counter() - t
                self.cpu += self.cpu_time() - c
        return timed


def fastest(run: Callable[[], object], repeats: int) -> tuple[float, float, object]:
    """Fastest wall and CPU of `repeats` runs, and the last run's value."""
    walls, cpus, value = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        value = run()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return min(walls), min(cpus), value


def solve_with_viewer(folder: Path, out: Path, full_maps: bool, repeats: int
                      ) -> tuple[float, float, float, float, object]:
    """Solve `folder` into `out` asking for the reduced maps, then write the viewer from
    them; (frame pictures' CPU, reduction wall, reduction CPU, solve wall, the fastest
    write_viewer's figures)."""
    clock, pictures = Clock(), Clock(thread=True)
    original = (api.from_solution, reduced.Reduced.add_depth, stack.frame_picture)
    api.from_solution = clock.wrap(original[0])
    reduced.Reduced.add_depth = clock.wrap(original[1])
    stack.frame_picture = pictures.wrap(original[2])
    try:
        t = time.perf_counter()
        result = api.solve_folder(folder, out, method="ls", depth=True, full_maps=full_maps,
                                  viewer_side=DEFAULT_LONG_SIDE)
        solve_s = time.perf_counter() - t
    finally:
        api.from_solution, reduced.Reduced.add_depth, stack.frame_picture = original
    kept = (result.viewer.full_normal, result.viewer.full_inliers)   # write_viewer drops them

    def write() -> object:
        result.viewer.full_normal, result.viewer.full_inliers = kept
        return write_viewer(out, folder, reduced=result.viewer)

    page = fastest(write, repeats)
    return pictures.cpu, clock.wall, clock.cpu, solve_s, page


def browser_figures(viewer: Path, repeats: int) -> float | None:
    """First relit frame (s, fastest of `repeats` page loads) in headless Chromium, and the
    1:1 tiles' time, printed; None without a browser."""
    import shutil

    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        print("page in Chromium: skipped (selenium not installed)")
        return None
    binary, driver_path = shutil.which("chromium"), shutil.which("chromedriver")
    if binary is None or driver_path is None:
        print("page in Chromium: skipped (chromium or chromedriver not found)")
        return None
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in ("--headless", "--no-sandbox", "--disable-dev-shm-usage",
                 "--window-size=1400,1000", "--force-device-scale-factor=1",
                 "--use-gl=swiftshader", "--enable-unsafe-swiftshader"):
        options.add_argument(flag)
    driver = webdriver.Chrome(options=options, service=Service(driver_path))

    def until(script: str, timeout_s: float = 60.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = driver.execute_script(f"return {script};")
            if value:
                return value
            time.sleep(0.02)
        raise RuntimeError(f"page: timed out waiting for {script}")

    firsts = []
    try:
        for _ in range(repeats):
            driver.get("about:blank")
            driver.get((viewer / "index.html").as_uri())
            firsts.append(until("window.smartflashViewer && "
                                "window.smartflashViewer.firstFrameMs") / 1000)
        renderer = driver.execute_script("return window.smartflashViewer.renderer.name")
        t = time.perf_counter()
        driver.find_element("id", "zoom-one").click()
        until("window.smartflashViewer.tilesShown > 0 && window.smartflashViewer.loading === 0")
        tiles_s = time.perf_counter() - t
        shown = driver.execute_script("return window.smartflashViewer.tilesShown")
        errors = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
    print(f"page in headless Chromium ({renderer}): first relit frame {min(firsts):.2f} s "
          f"(fastest of {repeats}: {', '.join(f'{v:.2f}' for v in firsts)}); at 1:1, "
          f"{shown} tiles drawn {tiles_s:.2f} s after the click; console errors: {len(errors)}")
    return min(firsts)


def main() -> int:
    folder, repeats = bench_folder(__doc__, "bench-viewer-", 3, "7.JPG", render)
    worst = (0.0, 0.0)
    written = None
    for name, full_maps in (("full maps (desktop)", True), ("compact maps (device)", False)):
        out = folder / ("out-viewer-full" if full_maps else "out-viewer-compact")
        pictures, red_wall, red_cpu, solve_s, (wall, cpu, written) = solve_with_viewer(
            folder, out, full_maps, repeats)
        print(f"{name}: solve {solve_s:.2f} s wall (pictures and reduction inside it)")
        print(f"  frame pictures in the decode                  CPU {pictures:5.2f} s")
        print(f"  reduction in the writing step  wall {red_wall:5.2f} s   CPU {red_cpu:5.2f} s")
        print(f"  write_viewer (fastest of {repeats})     wall {wall:5.2f} s   CPU {cpu:5.2f} s")
        added = (pictures + red_wall + wall, pictures + red_cpu + cpu)
        print(f"  added to the solve             wall {added[0]:5.2f} s   CPU {added[1]:5.2f} s"
              f"   (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
        worst = max(worst, added)
        files_wall, files_cpu, _ = fastest(lambda out=out: write_viewer(out, folder), repeats)
        print(f"  write_viewer from the files    wall {files_wall:5.2f} s   CPU {files_cpu:5.2f} s"
              "   (smartflash report, after the fact)")
    assert written is not None
    for path in written.files:
        if path.parent.name != "tiles":
            print(f"  {path.name:12s} {path.stat().st_size / 1e6:7.2f} MB")
    size_mb = written.bytes / 1e6
    measure_cases([("smartflash report (fresh process, compact)",
                    [sys.executable, "-m", "smartflash", "report", str(folder), "--results",
                     str(written.folder.parent)])], repeats)
    print(f"viewer added = {worst[0]:.2f} s wall, {worst[1]:.2f} s CPU at worst  (target <= "
          f"{TARGET_S} s added to the solve)")
    print(f"viewer size  = {size_mb:.2f} MB  (target <= {TARGET_MB} MB), of which "
          f"{sum(p.stat().st_size for p in written.files if p.parent.name == 'tiles') / 1e6:.2f}"
          f" MB in {sum(p.parent.name == 'tiles' for p in written.files)} full-resolution tiles")
    first = browser_figures(written.folder, repeats)
    if first is not None:
        print(f"first frame  = {first:.2f} s  (target <= {TARGET_FIRST_FRAME_S} s, headless "
              f"Chromium, software WebGL, load average {os.getloadavg()[0]:.1f})")
    return 0 if worst[0] <= TARGET_S and size_mb <= TARGET_MB \
        and (first is None or first <= TARGET_FIRST_FRAME_S) else 1


if __name__ == "__main__":
    sys.exit(main())
