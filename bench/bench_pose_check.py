"""How soon each mirror pose's verdict comes: seconds from the pose's last stored frame to
"pose k OK" or the refusal (target: at most 2 s), on the twin, for the scripted run of
tests/test_pose_check.py (a pose without tilting the mirror, one with an LED hidden, one with
the board out of view, then the poses that pass), at two sensor sizes.

The appliance logs each verdict ("pose 2 OK: verdict 0.01 s after its last frame", "pose 2
refused 0.04 s after its last frame"); this script runs `smartflash run --simulate --script`
and reads them back. Usage: python bench/bench_pose_check.py [--sizes 648x432,1296x864]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time

SCRIPT = ("hold:mode, wait:guiding, tilt:mirror, press:shutter, wait:guiding, "
          "press:shutter, wait:guiding, tilt:mirror, hide:led:5, press:shutter, wait:guiding, "
          "show:led:5, move:board:out, press:shutter, wait:guiding, move:board:in, "
          "press:shutter, wait:gain_guide, hold:mode, wait:idle")
VERDICT = re.compile(r"pose (\d+) (OK: verdict|refused) ([\d.]+) s after its last frame")
TARGET_S = 2.0


def run(size: str) -> tuple[list[tuple[int, str, float]], float]:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "smartflash", "run", "--simulate",
                               "--out", out, "--size", size, "--poses", "2", "--script",
                               SCRIPT, "--timeout", "120"], capture_output=True, text=True,
                              check=False)
        seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{size}: run failed ({done.returncode}):\n{done.stderr[-2000:]}")
    found = [(int(m[1]), "OK" if m[2].startswith("OK") else "refused", float(m[3]))
             for m in VERDICT.finditer(done.stderr)]
    return found, seconds


def bench() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="648x432,1296x864")
    args = parser.parse_args()
    print("size        pose  verdict  s after last frame")
    worst = 0.0
    for size in args.sizes.split(","):
        found, seconds = run(size)
        for pose, verdict, latency in found:
            worst = max(worst, latency)
            print(f"{size:<11} {pose:>4}  {verdict:<7}  {latency:6.2f}")
        print(f"{size:<11} whole scripted calibration {seconds:.1f} s, "
              f"{sum(v == 'refused' for _, v, _ in found)} refused, "
              f"{sum(v == 'OK' for _, v, _ in found)} kept")
    print(f"worst verdict {worst:.2f} s after the pose's last frame (target {TARGET_S:g} s): "
          f"{'met' if worst <= TARGET_S else 'MISSED'}")


if __name__ == "__main__":
    bench()
