"""Does each frame of a burst show its own LED's light? A check on the images alone.

A burst sequenced from sync pulses can be off by a frame (a lost or doubled pulse) without the
pulse count showing it. The images tell: a ring LED at azimuth phi around the lens lights the
side of the object toward it more strongly, on a plane (nearer, less oblique) as on a relief
(normals facing it). Dividing each lit frame by the mean of all lit frames cancels albedo,
texture and vignetting, which are common to every LED; what is left varies across the image in
the LED's direction. The brightness dipole of that ratio image,

    d_k = sum_p (r_k(p) - mean r_k) (u_p - u_c, v_p - v_c),   r_k = s_k / mean_j s_j,

points from the image centre toward LED k's azimuth in image coordinates (u right, v down: the
camera frame's x and y, so phi = atan2(y_led, x_led)). Frame k is accepted when its dipole is
nearer LED k's azimuth than any other LED's, its light (frame minus ambient) is at least half
the median lit frame's (a frame lit for only part of its exposure is darker), and every ambient
or extra frame is darker than every lit one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

MIN_SIGNAL_SHARE = 0.5     # of the median lit frame's mean light
OBJECT_SHARE = 0.05        # pixels lit above this share of the brightest mean light count


def _angle_between(a: float, b: float) -> float:
    return abs((a - b + np.pi) % (2 * np.pi) - np.pi)


def dipole_azimuths(lit: Sequence[np.ndarray], ambient: np.ndarray) -> np.ndarray:
    """Azimuth (radians, atan2(v, u)) of each lit frame's ratio-image dipole."""
    signal = np.stack([np.clip(np.asarray(f, np.float64) - ambient, 0, None) for f in lit])
    mean = signal.mean(axis=0)
    valid = mean > OBJECT_SHARE * mean.max()
    rows, cols = np.nonzero(valid)
    u, v = cols - cols.mean(), rows - rows.mean()
    azimuths = np.empty(len(lit))
    for k in range(len(lit)):
        ratio = signal[k][valid] / mean[valid]
        ratio = ratio - ratio.mean()
        azimuths[k] = np.arctan2(np.dot(ratio, v), np.dot(ratio, u))
    return azimuths


def check_frames(frames: Sequence[np.ndarray], leds: Sequence[int | None],
                 led_azimuths: Sequence[float]) -> list[str]:
    """Problems with a burst's linear grey `frames` (None in `leds`: an ambient or extra dark
    frame); empty when every frame shows the light it should. `led_azimuths[i]` is LED i's
    azimuth around the lens in image coordinates."""
    lit = [k for k, led in enumerate(leds) if led is not None]
    dark = [k for k, led in enumerate(leds) if led is None]
    if not lit or not dark:
        return ["a burst needs an ambient frame and lit frames to be checked"]
    ambient = np.mean([np.asarray(frames[k], np.float64) for k in dark[:1]], axis=0)
    means = {k: float(np.mean(frames[k])) for k in range(len(frames))}
    problems = []
    darkest_lit = min(means[k] for k in lit)
    for k in dark:
        if means[k] >= darkest_lit:
            problems.append(f"frame {k} should be dark (all LEDs off) but is as bright as a "
                            "lit frame")
    light = {k: means[k] - means[dark[0]] for k in lit}
    median = float(np.median(list(light.values())))
    for k in lit:
        if light[k] < MIN_SIGNAL_SHARE * median:
            problems.append(f"frame {k} (LED {leds[k]}) has {light[k] / median:.0%} of the "
                            "median frame's light: its LED was on for only part of it")
    if len({leds[k] for k in lit}) < 3:
        return problems    # too few directions to tell LEDs apart
    azimuths = dipole_azimuths([frames[k] for k in lit], ambient)
    for k, seen in zip(lit, azimuths, strict=True):
        nearest = min(range(len(led_azimuths)),
                      key=lambda i: _angle_between(seen, led_azimuths[i]))
        if nearest != leds[k]:
            problems.append(f"frame {k} is lit from LED {nearest}'s side, not LED {leds[k]}'s: "
                            "the burst is out of step with its sync pulses")
    return problems
