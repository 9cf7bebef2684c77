"""Session format 2: frames of several files with roles, several frames per LED, the capture
record; format-1 sessions and plain folders keep loading; frames are averaged in linear space."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pytest
from ledcheck import all_low, max_simultaneous_on
from test_photometry_scenes import angular_error_deg, render, ring_lights, sphere, write_folder

from smartflash.core.session import (
    FORMAT_VERSION,
    SessionError,
    SessionStore,
    frames_of,
    read_manifest,
    verify_session,
)
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.dataset import read_folder
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.stack import load_stack
from smartflash.rig.camera_api import CapturedFile
from smartflash.rig.capture import CycleSettings, run_capture_cycle
from smartflash.rig.leds import LedRing

PINS = [27, 17, 22, 23, 4, 14, 15, 18]


class PairCamera:
    """A camera double that makes a CR2 and a JPG per exposure, as a Canon in RAW+JPEG."""

    def __init__(self, ring: LedRing) -> None:
        self.ring, self.count, self.store, self.lit = ring, 0, {}, []

    def capture(self) -> tuple[CapturedFile, ...]:
        time.sleep(0.001)  # a real exposure takes time: the timing record's camera part is > 0
        self.count += 1
        self.lit.append(self.ring.states())
        names = (f"capt{self.count:04d}.cr2", f"capt{self.count:04d}.jpg")
        for name in names:
            self.store[name] = f"{name} lit {self.lit[-1]}".encode()
        return tuple(CapturedFile("/", n) for n in names)

    def download(self, captured: CapturedFile) -> bytes:
        return self.store[captured.name]

    def delete(self, captured: CapturedFile) -> None:
        del self.store[captured.name]


@pytest.fixture
def ring(mock_factory):
    ring = LedRing(PINS, pin_factory=mock_factory, max_on_s=0.4)
    ring.arm()
    yield ring
    ring.close()


def test_raw_jpeg_pairs_several_frames_and_a_subset_of_leds(ring, tmp_path, mock_factory):
    camera = PairCamera(ring)
    settings = CycleSettings(settle_s=0.001, leds=(0, 2, 4, 6), frames_per_led=2, mode="fast")
    session = run_capture_cycle(ring, camera, SessionStore(tmp_path).create(), settings)
    manifest = read_manifest(session.path)
    assert manifest["format_version"] == FORMAT_VERSION == 2
    timing = manifest["capture"].pop("timing")
    assert manifest["capture"] == {"mode": "fast", "leds": [0, 2, 4, 6], "frames_per_led": 2,
                                   "ambient_frames": 2}
    # the capture time per frame: 10 exposures (not 20 files), the camera's part within it
    assert timing["frames"] == 10
    assert 0.0 < timing["camera_s"] <= timing["per_frame_s"]
    names = [r["file"] for r in manifest["images"]]
    assert names[:4] == ["ambient-0.cr2", "ambient-0.jpg", "ambient-1.cr2", "ambient-1.jpg"]
    assert names[4:8] == ["0-0.cr2", "0-0.jpg", "0-1.cr2", "0-1.jpg"]
    assert len(names) == 2 * 2 * 5 and not camera.store
    assert {r["role"] for r in manifest["images"]} == {"raw", "jpeg"}
    assert verify_session(session.path) == []
    frames = frames_of(manifest)
    assert [(f.led, f.index) for f in frames] == [(None, 0), (None, 1)] + [
        (k, r) for k in (0, 2, 4, 6) for r in (0, 1)]
    assert frames[2].files == {"raw": "0-0.cr2", "jpeg": "0-0.jpg"}
    # Each exposure saw exactly its own LED; LEDs 1, 3, 5, 7 never fired.
    assert camera.lit[2] == [i == 0 for i in range(8)] and camera.lit[4][2]
    assert not any(state[k] for state in camera.lit for k in (1, 3, 5, 7))
    assert max_simultaneous_on(mock_factory, PINS) == 1 and all_low(mock_factory, PINS)
    timings = [r["timings"] for r in manifest["images"] if r["led"] is not None]
    assert all(t["led_on_s"] > 0 and "download_s" in t for t in timings)


def test_format_1_manifest_reads_as_single_frames():
    old = {"format_version": 1, "images": [{"file": "ambient.jpg", "led": None},
                                           {"file": "0.jpg", "led": 0}, {"file": "1.JPG",
                                                                         "led": 1}]}
    frames = frames_of(old)
    assert [(f.led, f.index, f.files) for f in frames] == [
        (None, 0, {"jpeg": "ambient.jpg"}), (0, 0, {"jpeg": "0.jpg"}), (1, 0, {"jpeg": "1.JPG"})]


@pytest.mark.parametrize("records, message", [
    ([{"file": "0.jpg", "led": 0}, {"file": "0b.jpg", "led": 0}], "LED 0 frame 0 has two jpeg"),
    ([{"file": "0.jpg", "led": 0, "frame": -1}], r"images\[0\].frame"),
    ([{"file": "0.txt", "led": 0}], "no image role"),
    ([{"file": "0.jpg", "led": True}], r"images\[0\].led"),
])
def test_bad_frame_records(records, message):
    with pytest.raises(SessionError, match=message):
        frames_of({"images": records})


def test_unsafe_or_non_image_names_are_refused(tmp_path):
    session = SessionStore(tmp_path).create()
    with pytest.raises(SessionError, match="not an image file"):
        session.add_image("notes.txt", b"x", 0)


def _session(folder, records, capture=None):
    manifest = {"format_version": 2, "images": records}
    if capture:
        manifest["capture"] = capture
    (folder / "session.json").write_text(json.dumps(manifest))


def test_plain_folder_prefers_the_linear_file_of_a_pair(tmp_path):
    normal, inside, _ = sphere(48)
    lights = ring_lights(6, 40.0)
    images = render(normal, inside, lights)
    folder = write_folder(tmp_path / "pair", images, lights, "jpg")
    write_folder(folder, images, None, "png16")   # 0.png beside 0.JPG, ...
    inputs = read_folder(folder)
    assert inputs.role == "image" and [p.suffix for p in inputs.images] == [".png"] * 6
    assert read_folder(folder, ("jpeg", "image")).images[0].name == "0.JPG"
    cv2.imwrite(str(folder / "0.tif"), np.zeros((48, 48), np.uint16))
    with pytest.raises(SolveInputError, match="several images for light 0: 0.png, 0.tif"):
        read_folder(folder)


def test_frames_without_a_common_file_type_are_refused(tmp_path):
    for name in ("0.jpg", "1.jpg", "2.png"):
        cv2.imwrite(str(tmp_path / name), np.zeros((8, 8), np.uint8))
    _session(tmp_path, [{"file": "0.jpg", "led": 0}, {"file": "1.jpg", "led": 1},
                        {"file": "2.png", "led": 2}])
    with pytest.raises(SolveInputError, match="share no file type"):
        read_folder(tmp_path)


def test_several_frames_per_led_are_averaged_in_linear_space(tmp_path):
    """Four noisy JPEG frames per light: the mean of their linearised values, not of their
    codes; the normals improve on one frame by about the square root of four."""
    normal, inside, _ = sphere(64)
    lights = ring_lights(8, 40.0)
    folder = tmp_path / "s"
    folder.mkdir()
    records, per_frame = [], []
    for r in range(4):
        images = render(normal, inside, lights, noise=0.02, seed=r + 1)
        per_frame.append(images)
        for k, image in enumerate(images):
            name = f"{k}-{r}.png"
            cv2.imwrite(str(folder / name), _srgb8(image))
            records.append({"file": name, "led": k, "frame": r, "role": "image"})
    np.savetxt(folder / "lights.txt", lights)
    _session(folder, records, {"mode": "fine", "leds": list(range(8)), "frames_per_led": 4})
    inputs = read_folder(folder)
    assert [len(f) for f in inputs.frames] == [4] * 8
    stack = load_stack(inputs.frames)
    codes = np.stack([cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in inputs.frames[3]])
    linear = ((codes / 255.0 + 0.055) / 1.055) ** 2.4
    linear = np.where(codes / 255.0 <= 0.04045, codes / 255.0 / 12.92, linear)
    expected = linear.mean(axis=0) * 65535
    assert np.abs(stack.image(3).astype(float) - expected).max() <= 1.0
    averaged = solve_folder(folder, out_dir=tmp_path / "avg", auto_mask_mode="none",
                            mask=_mask(tmp_path, inside))
    one = write_folder(tmp_path / "one", per_frame[0], lights, "png8")
    single = solve_folder(one, out_dir=tmp_path / "single", mask=_mask(tmp_path, inside))
    errors = [angular_error_deg(np.load(r.out_dir / "normal.npy"), normal, inside).mean()
              for r in (averaged, single)]
    assert errors[0] < 0.65 * errors[1], errors


def _srgb8(image):
    v = np.clip(image, 0, 1)
    s = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def _mask(folder, inside):
    path = folder / "mask.png"
    cv2.imwrite(str(path), inside.astype(np.uint8) * 255)
    return path


def test_saturation_in_any_frame_flags_the_pixel(tmp_path):
    frames = []
    for r in range(2):
        image = np.full((16, 16), 0.4 if r else 0.5)
        image[4, 4] = 1.0 if r == 0 else 0.5   # clipped in frame 0 only
        path = tmp_path / f"f{r}.png"
        cv2.imwrite(str(path), np.round(image * 65535).astype(np.uint16))
        frames.append(path)
    stack = load_stack([frames, frames, frames])
    assert stack.flags[4, 4] == 0b111 and stack.flags[5, 5] == 0
