"""A result's two quality figures, for the OLED, the batch report and the viewer.

- coverage: solved pixels / mask pixels (result.json's counts): how much of the object the
  lights could solve (at least 3 usable samples per pixel);
- residual: median over the solved pixels of the RMS fit residual relative to the albedo
  (result.json's residual_median, else residual.npy or residual.png): how far the images
  depart from the method's model (shadows, highlights, wrong lights). Taken over every 4th
  pixel of every 4th row, which reads an 18 MP map in milliseconds and moves the median by
  far less than its own spread.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from smartflash.pipeline.photometry.export import read_residual_png

STEP = 4


def quality_figures(result_dir: Path, meta: dict[str, Any]) -> dict[str, float | None]:
    """{"coverage": fraction or None, "residual": fraction or None} of the result in
    `result_dir` whose result.json is `meta`."""
    masked = int(meta.get("mask_pixels", 0))
    solved = int(meta.get("solved_pixels", 0))
    coverage = solved / masked if masked else None
    residual = meta.get("residual_median")
    path = Path(result_dir) / "residual.npy"
    compact = Path(result_dir) / "residual.png"
    if solved and residual is None and (path.is_file() or compact.is_file()):
        sample = (np.asarray(np.load(path, mmap_mode="r")[::STEP, ::STEP]) if path.is_file()
                  else read_residual_png(compact)[::STEP, ::STEP])
        used = sample[sample > 0]
        if used.size:
            residual = float(np.median(used))
    return {"coverage": coverage, "residual": residual}
