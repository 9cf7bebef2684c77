"""16-bit files of 10-, 12- and 14-bit sensors stored unscaled: they clip at 1023, 4095 or
16383, never at the 16-bit rule's 0.98 x 65535 (load.sensor_clip)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from test_photometry_scenes import angular_error_deg, render, ring_lights, sphere

from smartflash.pipeline.photometry import load
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.load import decode_image


def _write(path, grey_codes: np.ndarray) -> None:
    cv2.imwrite(str(path), np.dstack([grey_codes] * 3).astype(np.uint16))


@pytest.mark.parametrize("top", load.SENSOR_CLIP_CODES)
def test_a_pile_on_a_sensor_s_top_code_is_marked_saturated(tmp_path, top):
    codes = np.tile(np.linspace(0, top, 64), (48, 1)).round()
    codes[:, 60:] = top  # 4 x 48 pixels clipped
    _write(tmp_path / "0.png", codes)
    decoded = decode_image(tmp_path / "0.png")
    assert decoded.saturated is not None
    assert np.array_equal(decoded.saturated > 0, codes >= np.ceil(0.98 * top))
    preview = decode_image(tmp_path / "0.png", 4)  # a reduced block with a clipped pixel
    assert preview.saturated.shape == preview.grey.shape == (12, 16)
    assert preview.saturated[:, 15].all() and not preview.saturated[:, :14].any()


@pytest.mark.parametrize("case", ["below", "few", "sixteen-bit", "flat"])
def test_no_clip_is_seen_where_none_is(tmp_path, case):
    """A top code that is no sensor's full scale, a few pixels on it, or a plateau elsewhere."""
    codes = np.tile(np.linspace(0, 4000, 64), (48, 1)).round()
    if case == "few":
        codes[:3, -1] = 4095
    elif case == "sixteen-bit":
        codes = codes * 16  # the brightest at 64000: the usual 0.98 x 65535 rule
    elif case == "flat":
        codes[:, 40:] = 3000  # many pixels on the top code, which is no sensor's
    _write(tmp_path / "0.png", codes)
    assert decode_image(tmp_path / "0.png").saturated is None


def test_a_12_bit_camera_s_clipped_samples_leave_the_fit(tmp_path, monkeypatch):
    """A matte sphere exposed so that the parts facing a light clip at 4095: the clipped
    samples are dropped and the normals come from the others, as for any clipped camera."""
    normal, inside, _ = sphere(96)
    lights = ring_lights(elevation_deg=55.0)
    folder = tmp_path / "twelve-bit"
    folder.mkdir()
    for k, image in enumerate(render(normal, inside, lights, albedo=0.8, seed=3)):
        _write(folder / f"{k}.png", np.minimum(np.round(image * 1.45 * 4095), 4095))
    np.savetxt(folder / "lights.txt", lights)
    core = inside & (normal[..., 2] > 0.3)

    def error(out: str) -> float:
        result = solve_folder(folder, tmp_path / out, method="ls")
        return float(angular_error_deg(np.load(result.files["normal"]), normal, core).mean())

    seen = error("seen")
    monkeypatch.setattr(load, "SENSOR_CLIP_CODES", ())
    unseen = error("unseen")
    print(f"12-bit clipped sphere: ls {seen:.2f} deg with the clip seen, {unseen:.2f} not")
    assert seen < 0.1 and unseen > 1.0  # measured 0.01 and 1.94 deg
