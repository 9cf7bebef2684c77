"""Benchmark of the viewer page's cost at the camera's full 18 MP (targets: <= 1.5 s added to
the solve, <= 15 MB a session).

Renders bench_solve's 8 synthetic 5184x3456 JPEGs (textured relief, noise), solves them with
`--method ls --depth` twice (float maps, the desktop's default, and the compact PNG maps, the
device's), so the viewer carries every map, shaded depth included, then writes
the viewer in this process as the appliance's solve worker does, right after the solve with
the result files in the page cache: the fastest of --repeats runs counts (the machine may be
shared). Prints the time, the viewer's size by file, and `smartflash report`'s wall time in a
fresh process (interpreter start and imports included). Usage:
    python bench/bench_viewer.py [--width 5184 --height 3456] [--keep DIR] [--repeats 3]
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from bench_solve import bench_folder, measure_cases, render

from smartflash.pipeline.viewer.page import write_viewer

TARGET_S = 1.5
TARGET_MB = 15.0


def time_viewer(results, folder, repeats: int) -> tuple[float, float, object]:
    """Fastest wall and CPU (all threads) of `repeats` write_viewer runs, and the last files."""
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        written = write_viewer(results, folder)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    print(f"  wall fastest {min(times):.2f} s of {repeats} (all: "
          f"{', '.join(f'{t:.2f}' for t in times)}), CPU {min(cpu):.2f} s (all threads); load "
          f"average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return min(times), min(cpu), written


def main() -> int:
    folder, repeats = bench_folder(__doc__, "bench-viewer-", 3, "7.JPG", render)
    rows = {}
    for name, flag in (("full maps (desktop)", "--full-maps"),
                       ("compact maps (device default)", "--compact")):
        results = folder / f"out-viewer{flag.replace('--', '-')}"
        if not (results / "result.json").is_file():
            subprocess.run([sys.executable, "-m", "smartflash", "solve", str(folder),
                            "--method", "ls", "--depth", flag, "--out", str(results)],
                           check=True, stderr=subprocess.DEVNULL)
        print(f"viewer of the 5184x3456 result, {name}:")
        rows[name] = time_viewer(results, folder, repeats)
    wall, cpu, written = rows["compact maps (device default)"]
    for path in written.files:
        print(f"  {path.name:12s} {path.stat().st_size / 1e6:7.2f} MB")
    size_mb = written.bytes / 1e6
    measure_cases([("smartflash report (fresh process, compact)",
                    [sys.executable, "-m", "smartflash", "report", str(folder), "--results",
                     str(written.folder.parent)])], repeats)
    worst = max(rows.values(), key=lambda r: r[0])
    print(f"viewer write = {worst[0]:.2f} s wall, {worst[1]:.2f} s CPU at worst  (target <= "
          f"{TARGET_S} s added to the solve)")
    print(f"viewer size  = {size_mb:.2f} MB  (target <= {TARGET_MB} MB)")
    return 0 if worst[0] <= TARGET_S and size_mb <= TARGET_MB else 1


if __name__ == "__main__":
    sys.exit(main())
