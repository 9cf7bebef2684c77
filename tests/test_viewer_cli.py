"""`smartflash solve --viewer` and `smartflash report SESSION`: the viewer of the current
result, its size limit, and one clear line on bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from smartflash.cli import main
from smartflash.pipeline.photometry.export import RESIDUAL_STEP
from smartflash.sim.session import render_session


def viewer_data(results) -> dict:
    text = (results / "viewer" / "data.js").read_text()
    return json.loads(text[len("window.SMARTFLASH_VIEWER = "):-2])


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    return render_session(tmp_path_factory.mktemp("cli") / "sphere", "sphere")


def test_solve_viewer_then_report_shows_the_current_result(rendered, tmp_path):
    out = tmp_path / "res"
    assert main(["solve", str(rendered), "--out", str(out), "--viewer"]) == 0
    first = viewer_data(out)
    assert first["quality"]["method"] == "ls" and first["size"] == [648, 432]
    assert "depth" not in first["maps"]
    for name in ("index.html", "viewer.js", "viewer.css", "thumb.jpg"):
        assert (out / "viewer" / name).stat().st_size > 0
    # solved again (another method, with depth): the report shows the new result
    assert main(["solve", str(rendered), "--out", str(out), "--method", "robust",
                 "--depth"]) == 0
    assert main(["report", str(rendered), "--results", str(out), "--long-side", "300"]) == 0
    second = viewer_data(out)
    assert second["quality"]["method"] == "robust" and second["size"] == [216, 144]  # 648x432 / 3
    assert second["maps"]["depth"].startswith("data:image/jpeg;base64,")
    assert [f["name"] for f in second["frames"]] == ["ambient.jpg"] + \
        [f"{k}.jpg" for k in range(8)]
    assert all(f["uri"].startswith("data:image/jpeg;base64,") for f in second["frames"])


def test_report_errors_are_one_line(rendered, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["report", str(empty)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "result.json" in err and "solve the session first" in err
    out = tmp_path / "res"
    assert main(["solve", str(rendered), "--out", str(out)]) == 0
    (out / "normal.npy").write_bytes(b"not an array")
    capsys.readouterr()
    assert main(["report", str(rendered), "--results", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "normal.npy" in err and "Traceback" not in err
    np.save(out / "normal.npy", np.zeros((4, 4), np.float32))
    assert main(["report", str(rendered), "--results", str(out)]) == 1
    assert "not an H x W x 3 normal map" in capsys.readouterr().err
    assert main(["report", str(rendered), "--long-side", "10"]) == 2


def _tiles(results) -> list[np.ndarray]:
    """Every tile's two pictures, decoded, in name order."""
    import re

    out = []
    for path in sorted((results / "viewer" / "tiles").glob("*.js")):
        out += [_picture(uri) for uri in re.findall(r'"(data:[^"]+)"', path.read_text())]
    return out


def _picture(uri: str) -> np.ndarray:
    import base64

    import cv2

    data = base64.b64decode(uri.split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED).astype(int)


def test_compact_results_give_the_viewer_the_same_pictures(rendered, tmp_path):
    """The device's compact PNG maps and the desktop's float maps make the same viewer."""
    full, compact = tmp_path / "full", tmp_path / "compact"
    assert main(["solve", str(rendered), "--out", str(full), "--full-maps", "--depth"]) == 0
    assert main(["solve", str(rendered), "--out", str(compact), "--compact", "--depth"]) == 0
    assert not (compact / "normal.npy").exists() and (compact / "normal.png").is_file()
    for out in (full, compact):
        assert main(["report", str(rendered), "--results", str(out)]) == 0
    a, b = viewer_data(full), viewer_data(compact)
    normal_a, normal_b = _picture(a["maps"]["normal"]), _picture(b["maps"]["normal"])
    assert np.array_equal(normal_a[..., 3], normal_b[..., 3])        # same solved pixels
    assert np.abs(normal_a - normal_b).max() <= 1                     # within one 8-bit code
    for name in ("residual", "depth", "coverage"):
        assert np.abs(_picture(a["maps"][name]) - _picture(b["maps"][name])).mean() < 2.0, name
    assert a["legends"]["residual"]["median"] == \
        pytest.approx(b["legends"]["residual"]["median"], abs=0.001)


@pytest.mark.parametrize("options", [{"method": "ls", "full_maps": True, "depth": True},
                                     {"method": "robust", "full_maps": False, "depth": True},
                                     {"method": "near", "full_maps": False}],
                         ids=["ls-full", "robust-compact", "near-compact"])
def test_maps_reduced_in_memory_make_the_viewer_the_files_make(rendered, tmp_path, options):
    """The solve's hand-over (SolveResult.viewer, no file decoded again) and the result
    files (smartflash report) give the same pictures and figures."""
    from smartflash.pipeline.photometry.api import solve_folder
    from smartflash.pipeline.viewer.page import write_viewer

    if options["method"] == "near":
        options = {**options, "calibration": rendered / "rig.json"}
    out = tmp_path / "res"
    result = solve_folder(rendered, out, viewer_side=300, **options)
    assert result.viewer is not None and result.viewer.size == (216, 144)
    write_viewer(out, rendered, long_side=300, reduced=result.viewer)
    memory, memory_tiles = viewer_data(out), _tiles(out)
    assert result.viewer.full_normal is None       # the full-size arrays are let go
    write_viewer(out, rendered, long_side=300)
    files = viewer_data(out)
    # the full-resolution tiles from the solve's arrays and from the files: the same pixels
    # but for the 16-bit PNG's rounding and the JPEG coding of it
    assert memory["tiles"] == files["tiles"] and memory["tiles"]["count"] == 2
    for mine, theirs in zip(memory_tiles, _tiles(out), strict=True):
        assert np.abs(mine - theirs).mean() < (0.01 if options["full_maps"] else 0.5)
    a, b = _picture(memory["maps"]["normal"]), _picture(files["maps"]["normal"])
    assert np.array_equal(a[..., 3], b[..., 3])                       # same solved pixels
    assert np.abs(a - b).max() <= 1                                   # within one 8-bit code
    albedo_a, albedo_b = _picture(memory["maps"]["albedo"]), _picture(files["maps"]["albedo"])
    assert albedo_a.mean() > 40
    assert np.abs(albedo_a - albedo_b).mean() < 1.0                   # JPEG and 8-bit codes
    # compact: residual.png's 0.1 % steps are 255 x 0.001 / top colour-map entries; their
    # rounding is a quarter step on average (the memory's floats are not rounded)
    top = files["legends"]["residual"]["top"]
    step = 0.0 if options["full_maps"] else 255 * RESIDUAL_STEP / top
    for name, tolerance in (("residual", 2.0 + step / 4), ("depth", 2.0), ("coverage", 2.0)):
        assert np.abs(_picture(memory["maps"][name]) - _picture(files["maps"][name])).mean() \
            < tolerance, name
    for key in ("median", "p90", "top"):
        assert memory["legends"]["residual"][key] == \
            pytest.approx(files["legends"]["residual"][key], rel=0.02, abs=0.001), key
    p90 = memory["quality"].pop("residual_p90")     # compact: residual.png has 0.1 % steps
    assert p90 == pytest.approx(files["quality"].pop("residual_p90"), abs=0.001)
    assert memory["quality"] == files["quality"]
    assert memory["size"] == files["size"] and memory["lights"] == files["lights"]
    # the frames strip from the pictures the decode made, like the files decoded again
    assert set(result.viewer.frames) == {"ambient.jpg", *(f"{k}.jpg" for k in range(8))}
    for mine, theirs in zip(memory["frames"], files["frames"], strict=True):
        assert mine["name"] == theirs["name"] and mine["href"] == theirs["href"]
        a, b = _picture(mine["uri"]).astype(np.uint8), _picture(theirs["uri"])
        a = cv2.resize(a, (b.shape[1], b.shape[0]), interpolation=cv2.INTER_AREA)
        assert np.abs(a - b).mean() < 2.0, mine["name"]
        assert b.mean() > (2 if mine["led"] is None else 20), mine["name"]
