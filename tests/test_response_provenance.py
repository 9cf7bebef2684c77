"""result.json records the response curve for every method that used it, and `batch
--resume` recomputes a session whose response, calibration, method or options changed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from batchdata import session_tree

from smartflash.batch.job import SOLVED, UP_TO_DATE, Job, run_job
from smartflash.pipeline.calibration.response import ResponseCurve
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.sim.camera_model import srgb_decode


def _calibration(path: Path, gamma: float = 1.0) -> Path:
    """A calibration file holding only a response curve (sRGB's inverse to the `gamma`)."""
    g = np.maximum(srgb_decode(np.arange(256) / 255.0).astype(np.float64) ** gamma, 1e-7)
    curve = ResponseCurve(np.stack([g, g, g], axis=1), g, top_code=250)
    path.write_text(json.dumps({"response": curve.to_json()}))
    return path


@pytest.fixture(scope="module")
def sessions(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("resp-prov") / "root"
    return session_tree(root, size=(96, 64))["sound"][:3]   # 2 appliance sessions, 1 plain


@pytest.mark.parametrize("method", ["ls", "robust"])
def test_every_method_records_the_response_it_used(sessions, tmp_path, method):
    calibration = _calibration(tmp_path / "resp.json")
    meta = solve_folder(sessions[0], out_dir=tmp_path / "out", method=method,
                        calibration=calibration).meta
    assert meta["calibration"]["file"] == str(calibration)
    assert meta["response"]["source"] == str(calibration)
    assert len(meta["response"]["sha256"]) == 64
    assert meta["response"]["method"] == "debevec-malik-1997-all-pixels"
    assert meta["linearisation"].startswith("8-bit codes through the camera's measured response")
    srgb = solve_folder(sessions[0], out_dir=tmp_path / "srgb", method=method).meta
    assert srgb["calibration"] is None and srgb["response"] is None


def test_resume_recomputes_when_the_response_calibration_method_or_options_change(
        sessions, tmp_path):
    """sRGB batch, then with a response: every session recomputed; the same again: none;
    back to sRGB: every one; another response in the calibration, another method, another
    option: every one."""
    out = tmp_path / "out"
    first = _calibration(tmp_path / "a.json")
    second = _calibration(tmp_path / "b.json", gamma=1.05)

    def batch(solve: dict) -> list[str]:
        return [run_job(Job(s, out / s.name, solve, resume=True))["status"] for s in sessions]

    n = len(sessions)
    assert batch({"method": "ls"}) == [SOLVED] * n
    assert batch({"method": "ls", "calibration": str(first)}) == [SOLVED] * n
    assert batch({"method": "ls", "calibration": str(first)}) == [UP_TO_DATE] * n
    assert batch({"method": "ls"}) == [SOLVED] * n
    assert batch({"method": "ls", "calibration": str(first)}) == [SOLVED] * n
    assert batch({"method": "ls", "calibration": str(second)}) == [SOLVED] * n
    assert batch({"method": "robust", "calibration": str(second)}) == [SOLVED] * n
    assert batch({"method": "robust", "calibration": str(second),
                  "auto_mask_mode": "none"}) == [SOLVED] * n
    assert batch({"method": "robust", "calibration": str(second),
                  "auto_mask_mode": "none"}) == [UP_TO_DATE] * n
