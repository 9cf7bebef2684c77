"""Result files: normal/albedo PNGs, .npy maps, depth and PLY mesh, RTI .lp, result.json."""

from __future__ import annotations

import io
import json

import cv2
import numpy as np
import pytest
from test_photometry_scenes import render, ring_lights, sphere, write_folder

from smartflash.pipeline.photometry import export
from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.png import write_png


@pytest.mark.parametrize("level", [0, 1, 6])
@pytest.mark.parametrize("shape,dtype", [((300, 7, 3), np.uint16), ((129, 33), np.uint8),
                                         ((5, 4, 4), np.uint8),
                                         ((260, 400, 3), np.uint16)])  # > 64 KiB a band
def test_png_writer_round_trips_through_opencv(level, shape, dtype):
    rng = np.random.default_rng(1)
    image = rng.integers(0, np.iinfo(dtype).max, shape, dtype=dtype, endpoint=True)
    buf = io.BytesIO()
    write_png(buf, image, level)
    back = cv2.imdecode(np.frombuffer(buf.getvalue(), np.uint8), cv2.IMREAD_UNCHANGED)
    if back.ndim == 3:
        back = cv2.cvtColor(back, cv2.COLOR_BGR2RGB if shape[2] == 3 else cv2.COLOR_BGRA2RGBA)
    assert back.dtype == dtype and np.array_equal(back, image)


def _read_ply(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    nv = int(next(line for line in header if line.startswith("element vertex")).split()[-1])
    nf = int(next(line for line in header if line.startswith("element face")).split()[-1])
    vertex = np.frombuffer(data, "<f4", nv * 6, end).reshape(nv, 6)
    faces = np.frombuffer(data, np.dtype([("n", "u1"), ("v", "<i4", (3,))]), nf, end + nv * 24)
    assert end + nv * 24 + nf * 13 == len(data)
    return header, vertex, faces


def test_solve_writes_every_output(tmp_path):
    size = 96
    normal, inside, _ = sphere(size)
    lights = ring_lights(8, 45.0)
    folder = write_folder(tmp_path / "in", render(normal, inside, lights, albedo=0.6), lights)
    result = solve_folder(folder, depth=True, mesh=True)
    out = result.out_dir
    assert out == folder / "results"
    est = np.load(out / "normal.npy")
    assert est.dtype == np.float32 and est.shape == (size, size, 3)
    png = cv2.imread(str(out / "normal.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16
    rgb = png[..., ::-1].astype(float) / 65535
    solved = np.any(est != 0, axis=2)
    assert np.allclose(rgb[solved], (est[solved] + 1) / 2, atol=1e-4)
    assert np.all(png[~solved] == 0)
    # Green up: the top of the sphere has larger green than the bottom.
    assert rgb[10, size // 2, 1] > 0.85 and rgb[size - 11, size // 2, 1] < 0.15
    alb = cv2.imread(str(out / "albedo.png"), cv2.IMREAD_UNCHANGED)
    assert alb.shape == (size, size, 3) and alb.dtype == np.uint8
    assert np.load(out / "albedo.npy").dtype == np.float32
    res = np.load(out / "residual.npy")
    assert res.shape == (size, size) and np.median(res[solved]) < 1e-3
    # Depth of a sphere: the centre is nearest (smallest z), the rim about a radius further.
    depth = np.load(out / "depth.npy")
    c = size // 2
    assert depth[c, c] == depth[solved].min() or depth[c, c] < np.percentile(depth[solved], 1)
    radius = 0.42 * size
    assert 0.7 * radius < np.ptp(depth[solved]) < 1.1 * radius
    header, vertex, faces = _read_ply(out / "mesh.ply")
    assert "format binary_little_endian 1.0" in header
    assert vertex.shape[0] == solved.sum() and faces.size > vertex.shape[0]
    assert np.allclose(np.linalg.norm(vertex[:, 3:], axis=1), 1, atol=1e-5)
    assert faces["v"].max() < vertex.shape[0] and np.all(faces["n"] == 3)
    lp = (out / "lights.lp").read_text().splitlines()
    assert lp[0] == "8" and lp[1].split()[0] == "../0.png"
    assert np.allclose([float(x) for x in lp[3].split()[1:]], lights[2], atol=1e-6)
    meta = json.loads((out / "result.json").read_text())
    assert meta["method"] == "ls" and meta["solved_pixels"] == int(solved.sum())
    assert not list(out.glob(".*.tmp"))


def test_preview_is_reduced(tmp_path):
    normal, inside, _ = sphere(128)
    lights = ring_lights()
    folder = write_folder(tmp_path / "in", render(normal, inside, lights), lights, "jpg")
    result = solve_folder(folder, preview_scale=4, out_dir=tmp_path / "p")
    assert np.load(result.files["normal"]).shape == (32, 32, 3)
    assert result.meta["preview_scale"] == 4


@pytest.mark.parametrize("method", ["ls", "robust"])
def test_compact_results_hold_the_maps_in_a_fraction_of_the_bytes(tmp_path, method):
    normal, inside, _ = sphere(160)
    lights = ring_lights(8, 45.0)
    folder = write_folder(tmp_path / "in", render(normal, inside, lights, albedo=0.6,
                                                  noise=0.004), lights)
    full = solve_folder(folder, tmp_path / "full", method=method, depth=True)
    compact = solve_folder(folder, tmp_path / "compact", method=method, depth=True,
                           full_maps=False)
    names = {p.name for p in compact.out_dir.iterdir() if not p.name.startswith(".")}
    assert names == {"normal.png", "albedo.png", "residual.png", "inliers.png", "depth.png",
                     "lights.lp", "result.json"}
    assert np.array_equal(cv2.imread(str(compact.out_dir / "inliers.png"), cv2.IMREAD_UNCHANGED),
                          np.load(full.files["inliers"]))
    assert compact.meta["full_maps"] is False and full.meta["full_maps"] is True
    est = np.load(full.files["normal"])
    back, source = export.read_normal_map(compact.out_dir)
    assert source.name == "normal.png"
    assert np.abs(back - est).max() < 1e-4 and np.all(back[~np.any(est != 0, axis=2)] == 0)
    residual = np.load(full.files["residual"])
    solved = np.load(full.files["inliers"]) >= 3
    coded = export.read_residual_png(compact.out_dir / "residual.png")
    assert np.all(np.isnan(coded[~solved]))
    small = solved & (residual < 0.25)
    assert np.abs(coded[small] - residual[small]).max() <= 0.0005 + 1e-6
    info = compact.meta["depth_png"]
    code = cv2.imread(str(compact.out_dir / "depth.png"), cv2.IMREAD_UNCHANGED)
    z = info["offset"] + (code.astype(float) - 1) * info["step"]
    truth = np.load(full.files["depth"])
    assert np.all(code[~solved] == 0)
    assert np.abs(z[solved] - truth[solved]).max() <= abs(info["step"])
    # near is bright: the nearest solved point white, the farthest dark grey above the
    # background's 0 (issue 31: a sphere looked like a hole)
    assert code[solved][np.argmin(truth[solved])] == 65535
    assert code[solved][np.argmax(truth[solved])] == export.DEPTH_FAR_CODE
    assert compact.meta["residual_median"] == pytest.approx(abs=1e-6, expected=
        float(np.median(residual[::4, ::4][solved[::4, ::4] & (residual[::4, ::4] > 0)])))
    size = lambda out: sum(p.stat().st_size for p in out.iterdir())  # noqa: E731
    assert size(compact.out_dir) < 0.4 * size(full.out_dir)
    assert compact.thumbnail.shape == (160, 160, 3)
