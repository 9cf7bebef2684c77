"""result.json's provenance record (provenance.py): the inputs' sha256 checked against
session.json, the options and the calibration hash, and no stale result.json beside maps it
does not describe."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from batchdata import corrupt, fill

from smartflash.core.atomic import sha256_file
from smartflash.core.session import SessionStore
from smartflash.pipeline.photometry.api import expected_provenance, solve_folder
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.provenance import same_provenance
from smartflash.sim.session import render_session


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    return render_session(tmp_path_factory.mktemp("prov") / "r", "sphere", size=(160, 108))


def test_session_result_records_the_manifests_checksums(rendered, tmp_path):
    session = fill(SessionStore(tmp_path).create(), rendered)
    result = solve_folder(session)
    meta = json.loads(result.files["result"].read_text())
    manifest = json.loads((session / "session.json").read_text())
    assert meta["inputs"] == {**{r["file"]: r["sha256"] for r in manifest["images"]},
                              "lights.txt": sha256_file(session / "lights.txt")}
    assert meta["method"] == "ls" and meta["calibration"] is None
    assert meta["options"]["auto_mask"] == "threshold" and meta["options"]["depth"] is False
    assert same_provenance(meta, expected_provenance(session))
    assert not same_provenance(meta, expected_provenance(session, depth=True))
    assert not same_provenance(meta, expected_provenance(session, method="robust"))
    assert not same_provenance(meta, expected_provenance(session, full_maps=False))
    corrupt(session / "5.jpg")
    with pytest.raises(SolveInputError) as err:
        solve_folder(session)
    assert str(err.value) == (f"{session / '5.jpg'}: sha256 does not match "
                              "session.json (damaged or changed since the capture)")
    # refused before anything was written: the earlier result still stands
    assert json.loads(result.files["result"].read_text()) == meta


def test_plain_layout_records_images_lights_and_mask(rendered, tmp_path):
    folder = shutil.copytree(rendered, tmp_path / "plain")
    meta = solve_folder(folder).meta
    names = {f"{k}.jpg" for k in range(8)} | {"ambient.jpg", "lights.txt", "mask.png"}
    assert set(meta["inputs"]) == names
    assert meta["inputs"]["mask.png"] == sha256_file(folder / "mask.png")


def test_near_records_the_calibration_hash(rendered, tmp_path):
    rig = tmp_path / "rig.json"
    shutil.copy(rendered / "rig.json", rig)
    record = expected_provenance(rendered, method="near", calibration=rig)
    assert record["calibration"] == {"file": str(rig), "sha256": sha256_file(rig)}
    assert "lights.txt" not in record["inputs"]  # near takes its lights from the calibration
    moved = tmp_path / "elsewhere.json"
    shutil.copy(rig, moved)
    assert same_provenance(record, expected_provenance(rendered, method="near",
                                                       calibration=moved))
    data = json.loads(moved.read_text())
    data["leds"][0]["gain"] *= 1.01
    moved.write_text(json.dumps(data))
    assert not same_provenance(record, expected_provenance(rendered, method="near",
                                                           calibration=moved))


def test_a_failed_solve_leaves_the_result_json_of_the_maps_beside_it(rendered, tmp_path):
    folder = shutil.copytree(rendered, tmp_path / "plain")
    out = tmp_path / "out"
    solve_folder(folder, out)
    before = (out / "result.json").read_bytes(), np.load(out / "normal.npy")
    background = tmp_path / "background.png"
    cv2.imwrite(str(background), 255 - cv2.imread(str(folder / "mask.png"), 0))
    # every frame dark over that mask: refused before solving (sanity.py); the old results stay
    with pytest.raises(SolveInputError, match="every frame is clipped or too dark"):
        solve_folder(folder, out, mask=background, depth=True)
    assert (out / "result.json").read_bytes() == before[0]  # --resume trusts it
    assert np.array_equal(np.load(out / "normal.npy"), before[1])


@pytest.mark.parametrize("image_format, frames, expected", [
    ("jpeg", 1, "8-bit codes through the inverse sRGB curve (IEC 61966-2-1)"),
    ("linear", 1, "16-bit or float values, read as linear"),
    ("raw", 2, "RAW photosites less the black level, over the white level; white balance "),
])
def test_result_records_how_the_frames_were_made_linear(tmp_path, image_format, frames,
                                                        expected):
    folder = render_session(tmp_path / "in", "sphere", size=(96, 64), image_format=image_format,
                            frames_per_led=frames)
    result = solve_folder(folder)
    how = json.loads(result.files["result"].read_text())["linearisation"]
    assert how.startswith(expected), how
    if image_format == "raw":  # one white balance for the session, and the frames' mean
        assert "(R, G, B); the linear mean of 2 frames" in how, how
        assert len(how.split("white balance ")[1].split(" (R")[0].split(", ")) == 3
    # the twin's sessions have an all-LEDs-off frame
    assert how.endswith("; the ambient frame subtracted"), how
