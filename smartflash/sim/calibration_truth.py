"""How far an on-device LED calibration lies from the twin's truth, LED by LED.

Compared per LED (ring order) between a calibration file and the twin's rig-true.json: the
position (mm, camera frame, and its components: a common z offset shows there), the beam's
axis (deg) and mu (% of the true value), and the gain relative to the ring's mean (%; gains
are known only up to one scale). The demo writes these into quality.json so the calibration
targets (axis <= 0.5 deg, mu within 5 %, positions within 0.3 mm) can be checked.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _angle_deg(a: object, b: object) -> float | None:
    if a is None or b is None:
        return None
    a, b = np.asarray(a, float), np.asarray(b, float)
    cosine = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


def led_errors(calibration: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
    """{"leds": [per LED errors], "worst": the largest of each} of `calibration`'s LEDs
    against `truth`'s (both rig/calibration JSON objects)."""
    cal, true = calibration.get("leds") or [], truth.get("leds") or []
    gains = np.array([float(led.get("gain", 1.0)) for led in cal[:len(true)]])
    true_gains = np.array([float(led.get("gain", 1.0)) for led in true[:len(cal)]])
    rel = gains / gains.mean() / (true_gains / true_gains.mean()) if len(gains) else gains
    rows = []
    for k, (c, t) in enumerate(zip(cal, true, strict=False)):
        delta = np.asarray(c["position_mm"], float) - np.asarray(t["position_mm"], float)
        mu = (100.0 * (float(c["mu"]) / float(t["mu"]) - 1.0)
              if c.get("mu") is not None and t.get("mu") else None)
        rows.append({"led": k, "position_error_mm": round(float(np.linalg.norm(delta)), 4),
                     "position_delta_mm": [round(float(v), 4) for v in delta],
                     "axis_error_deg": (None if (a := _angle_deg(c.get("axis"), t.get("axis")))
                                        is None else round(a, 4)),
                     "mu_error_pct": None if mu is None else round(mu, 3),
                     "gain_error_pct": round(100.0 * (float(rel[k]) - 1.0), 3)})

    def worst(key: str) -> float | None:
        values = [abs(r[key]) for r in rows if r[key] is not None]
        return max(values) if values else None

    return {"leds": rows,
            "worst": {key: worst(key) for key in ("position_error_mm", "axis_error_deg",
                                                   "mu_error_pct", "gain_error_pct")},
            "mean_position_delta_mm": [round(float(v), 4) for v in np.mean(
                [r["position_delta_mm"] for r in rows], axis=0)] if rows else None}
