"""Every converted file opened by a reader we did not write (issue 31): OpenEXR and tifffile
read the float maps back equal to the solve's, trimesh (and pymeshlab where installed) load
the meshes with their texture and units, the Khronos glTF validator finds no error, and the
RTI folder's .lp names JPEGs that are there."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from smartflash.cli import main
from smartflash.pipeline.formats.convert import ConvertOptions, convert
from smartflash.pipeline.formats.source import FormatsError
from smartflash.pipeline.photometry.api import solve_folder

NODE_MODULES = Path(__file__).parent / "node" / "node_modules"


@pytest.fixture(scope="module")
def distant(tmp_path_factory):
    """The twin's relief plate under distant lights, solved with the full maps and depth,
    converted with every format."""
    root = tmp_path_factory.mktemp("distant")
    scene = root / "relief"
    assert main(["simulate", "render", "--scene", "relief", "--out", str(scene),
                 "--size", "240x160", "--distant", "--room-lux", "300"]) == 0
    solve_folder(scene, scene / "results", depth=True)
    out = root / "out"
    convert(scene / "results", out, ConvertOptions(triangles=4000))
    return scene, out


@pytest.fixture(scope="module")
def near(tmp_path_factory):
    root = tmp_path_factory.mktemp("near")
    scene = root / "relief"
    assert main(["simulate", "render", "--scene", "relief", "--out", str(scene),
                 "--size", "240x160"]) == 0
    solve_folder(scene, scene / "results", method="near", calibration=scene / "rig.json",
                 full_maps=False)
    out = root / "out"
    convert(scene / "results", out, ConvertOptions(formats=("depth", "glb", "obj", "stl"),
                                                  triangles=4000))
    return scene, out


def about(out: Path, name: str) -> dict:
    return json.loads((out / "formats.json").read_text())["about"][name]


def test_openexr_reads_the_normals_back_bit_for_bit(distant):
    import OpenEXR

    scene, out = distant
    normal = np.load(scene / "results" / "normal.npy")
    with OpenEXR.File(str(out / "normal.exr")) as exr:
        back = exr.channels()["RGB"].pixels
    assert back.dtype == np.float32 and np.array_equal(back, normal)


def test_the_alpha_png_holds_normal_png_and_the_mask(distant):
    scene, out = distant
    rgba = cv2.imread(str(out / "normal_alpha.png"), cv2.IMREAD_UNCHANGED)
    rgb = cv2.imread(str(scene / "results" / "normal.png"), cv2.IMREAD_UNCHANGED)
    solved = np.load(scene / "results" / "inliers.npy") >= 3
    assert rgba.dtype == np.uint16 and rgba.shape[2] == 4
    assert np.array_equal(rgba[..., 3] == 65535, solved) and np.all(rgba[~solved, 3] == 0)
    assert np.abs(rgba[..., :3][solved].astype(int) - rgb[solved]).max() <= 1


def test_green_down_flips_only_green(distant, tmp_path):
    scene, out = distant
    convert(scene / "results", tmp_path, ConvertOptions(formats=("normal",), green_down=True))
    up = cv2.imread(str(out / "normal_alpha.png"), cv2.IMREAD_UNCHANGED).astype(int)
    down = cv2.imread(str(tmp_path / "normal_alpha.png"), cv2.IMREAD_UNCHANGED).astype(int)
    solved = up[..., 3] > 0
    assert np.array_equal(down[..., 1][solved], 65535 - up[..., 1][solved])  # G (BGRA)
    assert np.array_equal(down[..., [0, 2, 3]], up[..., [0, 2, 3]])
    assert "DirectX" in about(tmp_path, "normal_alpha.png")["convention"]


def test_tifffile_and_openexr_read_the_depth_in_its_stated_units(distant):
    import OpenEXR
    import tifffile

    scene, out = distant
    depth = np.load(scene / "results" / "depth.npy")
    solved = np.load(scene / "results" / "inliers.npy") >= 3
    tif = tifffile.imread(out / "depth.tif")
    with OpenEXR.File(str(out / "depth.exr")) as exr:
        exr_depth = exr.channels()["Y"].pixels
    for back in (tif, exr_depth):
        assert back.dtype == np.float32
        assert np.array_equal(back[solved], depth[solved]) and np.all(np.isnan(back[~solved]))
    assert about(out, "depth.tif")["units"].startswith("pixel widths")


def test_depth_png_shows_near_bright_and_the_background_apart(distant):
    from PIL import Image

    scene, out = distant
    view = np.asarray(Image.open(out / "depth.png"))
    depth = np.load(scene / "results" / "depth.npy")
    solved = np.load(scene / "results" / "inliers.npy") >= 3
    assert view.shape[2] == 2 and np.array_equal(view[..., 1] == 255, solved)
    near_half = solved & (depth < np.median(depth[solved]))
    assert view[..., 0][near_half].mean() > view[..., 0][solved & ~near_half].mean() + 20


def test_the_linear_albedo_keeps_its_scale(distant):
    import OpenEXR

    scene, out = distant
    albedo = np.load(scene / "results" / "albedo.npy")
    solved = np.load(scene / "results" / "inliers.npy") >= 3
    with OpenEXR.File(str(out / "albedo.exr")) as exr:
        rgb = exr.channels()["RGB"].pixels
    luminance = rgb @ np.array([0.299, 0.587, 0.114], np.float32)
    assert np.abs(luminance[solved] - albedo[solved]).max() < 1e-3 * albedo[solved].max()
    coded = cv2.imread(str(out / "albedo_linear.png"), cv2.IMREAD_UNCHANGED)[..., ::-1]
    scale = about(out, "albedo_linear.png")["scale"]
    assert coded.dtype == np.uint16
    assert np.abs(coded[solved] / 65535 * scale - rgb[solved]).max() <= scale / 65535


def test_trimesh_loads_the_glb_obj_and_stl_with_texture_and_units(distant):
    import trimesh

    scene, out = distant
    glb = trimesh.load(out / "mesh.glb")
    (mesh,) = glb.geometry.values()
    assert mesh.visual.material.baseColorTexture.size == (240, 160)
    obj = trimesh.load(out / "mesh.obj")
    assert obj.visual.material.image.size == (240, 160) and len(obj.faces) <= 4100
    # pixel widths written as mm, and mm / 1000 in the metres of glTF
    assert np.allclose(mesh.extents * 1000, obj.extents, rtol=1e-4)
    cols = np.nonzero((np.load(scene / "results" / "inliers.npy") >= 3).any(axis=0))[0]
    assert obj.extents[0] == pytest.approx(cols.max() - cols.min(), abs=3)
    stl = trimesh.load(out / "mesh.stl")
    assert stl.is_watertight and stl.is_winding_consistent and stl.volume > 0
    assert stl.extents[:2] == pytest.approx(obj.extents[:2], rel=1e-6)


def test_the_near_result_meshes_are_in_mm(near):
    import trimesh

    scene, out = near
    truth = np.load(scene / "gt_points.npy")
    mask = cv2.imread(str(scene / "mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    width_mm = np.ptp(truth[..., 0][mask])
    obj = trimesh.load(out / "mesh.obj")
    assert obj.extents[0] == pytest.approx(width_mm, rel=0.03)
    assert about(out, "depth.tif")["units"].startswith("mm")
    (glb,) = trimesh.load(out / "mesh.glb").geometry.values()
    assert glb.extents[0] == pytest.approx(width_mm / 1000, rel=0.03)


def test_pymeshlab_loads_the_glb_obj_and_stl(distant):
    pymeshlab = pytest.importorskip("pymeshlab")
    scene, out = distant
    diagonals = {}
    for name in ("mesh.glb", "mesh.obj", "mesh.stl"):
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(out / name))
        mesh = ms.current_mesh()
        assert mesh.face_number() >= 3900
        if name != "mesh.stl":
            assert mesh.has_wedge_tex_coord() and mesh.texture_number() == 1
        diagonals[name] = mesh.bounding_box().diagonal()
    assert diagonals["mesh.glb"] * 1000 == pytest.approx(diagonals["mesh.obj"], rel=1e-4)


def test_decimation_keeps_the_shape(distant):
    """The 4000-triangle mesh against the full grid it came from (about 30 k triangles):
    pymeshlab's symmetric Hausdorff distance within 0.1 % of the bounding box's diagonal
    (the issue's target for an 18 MP result at its default 300 k triangles)."""
    pymeshlab = pytest.importorskip("pymeshlab")
    from smartflash.pipeline.formats import mesh
    from smartflash.pipeline.formats.source import read_results

    scene, _ = distant
    full = mesh.grid_surface(read_results(scene / "results"))
    small = mesh.decimate(full, 4000)
    assert len(small.faces) <= 4000 < len(full.faces) / 5
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(full.vertices, full.faces))
    ms.add_mesh(pymeshlab.Mesh(small.vertices, small.faces))
    a = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True,
                                  samplenum=len(full.vertices))
    b = ms.get_hausdorff_distance(sampledmesh=1, targetmesh=0, samplevert=True,
                                  sampleface=True, samplenum=4 * len(small.vertices))
    diagonal = np.linalg.norm(np.ptp(full.vertices, axis=0))
    assert max(a["max"], b["max"]) < 0.001 * diagonal, (a["max"], b["max"], diagonal)


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_the_khronos_validator_finds_no_error_in_the_glb(distant):
    if not (NODE_MODULES / "gltf-validator").is_dir():
        pytest.skip("gltf-validator is not installed (.ci/run installs it into tests/node)")
    scene, out = distant
    script = ("const v = require('gltf-validator'); const fs = require('fs');"
              "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])))"
              ".then(r => console.log(JSON.stringify(r.issues)))"
              ".catch(e => { console.error(e); process.exit(1); });")
    done = subprocess.run(["node", "-e", script, str(out / "mesh.glb")], capture_output=True,
                          text=True, timeout=60, cwd=NODE_MODULES.parent,
                          env={"NODE_PATH": str(NODE_MODULES), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 0, done.stderr
    issues = json.loads(done.stdout)
    assert issues["numErrors"] == 0, issues["messages"]


def test_the_rti_folder_names_its_jpegs_and_subtracts_the_ambient(distant):
    scene, out = distant
    lines = (out / "rti" / "lights.lp").read_text().splitlines()
    assert int(lines[0]) == 8 and len(lines) == 9
    meta = json.loads((scene / "results" / "result.json").read_text())
    for line, direction in zip(lines[1:], meta["lights"], strict=True):
        name, *xyz = line.split()
        image = cv2.imread(str(out / "rti" / name))
        assert image is not None and image.shape == (160, 240, 3)
        assert np.allclose([float(v) for v in xyz], direction, atol=1e-6)


def test_the_rti_images_are_the_leds_light_alone(tmp_path):
    """The same relief in a lit room (500 lux) and in the dark: once each LED's image has the
    ambient frame subtracted the two exports agree, while the frames themselves do not."""
    from smartflash.pipeline.formats.ptm import srgb_decode

    linear = {}
    for lux in (0, 500):
        scene = tmp_path / f"lux{lux}"
        assert main(["simulate", "render", "--scene", "relief", "--out", str(scene),
                     "--size", "240x160", "--distant", "--no-noise",
                     "--room-lux", str(lux)]) == 0
        solve_folder(scene, scene / "results")
        out = tmp_path / f"out{lux}"
        convert(scene / "results", out, ConvertOptions(formats=("rti",)))
        white = about(out, "rti/led-00.jpg")["white_linear"]
        frame = srgb_decode(cv2.imread(str(scene / "0.jpg")) / 255.0)
        led = srgb_decode(cv2.imread(str(out / "rti" / "led-00.jpg")) / 255.0) * white
        linear[lux] = frame, led
    frame_gap = np.abs(linear[500][0] - linear[0][0]).mean() / linear[0][0].mean()
    export_gap = np.abs(linear[500][1] - linear[0][1]).mean() / linear[0][1].mean()
    assert frame_gap > 0.05 and export_gap < frame_gap / 4, (frame_gap, export_gap)


def test_a_file_it_did_not_write_is_not_replaced(distant, tmp_path):
    scene, _ = distant
    (tmp_path / "normal.exr").write_bytes(b"mine")
    with pytest.raises(FormatsError, match="not written by smartflash convert"):
        convert(scene / "results", tmp_path, ConvertOptions(formats=("normal",)))
    assert (tmp_path / "normal.exr").read_bytes() == b"mine"
    again = tmp_path / "again"
    convert(scene / "results", again, ConvertOptions(formats=("normal",)))
    convert(scene / "results", again, ConvertOptions(formats=("normal",)))  # its own: fine


def test_the_command_line_lists_every_format_with_its_tool(capsys):
    with pytest.raises(SystemExit):
        main(["convert", "--help"])
    text = capsys.readouterr().out
    for word in ("normal.exr", "mesh.glb", "mesh.stl", "smartflash.ptm", "RTIViewer",
                 "RTIBuilder", "Blender", "ImageJ", "PrusaSlicer", "--green-down"):
        assert word in text


def test_from_a_stick_the_exported_calibration_is_found_by_its_sha256(near, tmp_path):
    """On a stick the rig file result.json names lies on the device; the copy the export put
    in smartflash/calibration/ is recognised by its sha256, so the meshes come out in mm."""
    import trimesh

    scene, out = near
    stick = tmp_path / "smartflash"
    shutil.copytree(scene, stick / "20260101-120000")
    (stick / "calibration").mkdir()
    shutil.copy(scene / "rig.json", stick / "calibration" / "latest.json")
    result = stick / "20260101-120000" / "results" / "result.json"
    meta = json.loads(result.read_text())
    meta["calibration"]["file"] = "/var/lib/smartflash/data/calibration/latest.json"
    result.write_text(json.dumps(meta))
    main(["convert", str(result.parent), "--out", str(tmp_path / "x"), "--formats", "obj",
          "--triangles", "4000"])
    mine = trimesh.load(tmp_path / "x" / "mesh.obj")
    assert mine.extents == pytest.approx(trimesh.load(out / "mesh.obj").extents, rel=1e-6)


def test_frames_of_one_led_are_averaged_in_linear_light(tmp_path):
    """Two 16-bit (linear) frames of one LED: the RTI image's value is their mean, and an
    ambient frame's mean comes off (rti._mean, the step session_frames takes per LED)."""
    from smartflash.pipeline.formats import rti
    from smartflash.pipeline.photometry.load import DEFAULT_OPTIONS

    values = {"a.png": 0.2, "b.png": 0.4, "ambient.png": 0.05}
    for name, value in values.items():
        image = np.full((32, 48, 3), round(value * 65535), np.uint16)
        image[..., 0] //= 2  # a blue tint (BGR): colour kept, not only the luma
        cv2.imwrite(str(tmp_path / name), image)
    mean = rti._mean([tmp_path / "a.png", tmp_path / "b.png"], 1, (48, 32), DEFAULT_OPTIONS)
    ambient = rti._mean([tmp_path / "ambient.png"], 1, (48, 32), DEFAULT_OPTIONS)
    rgb = (mean - ambient)[16, 24]
    assert rgb == pytest.approx([0.25, 0.25, 0.125], abs=2e-4)  # RGB order


def test_a_folder_that_is_no_result_is_one_line_and_exit_1(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["convert", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "result.json: not found" in err
    assert not (tmp_path / "o").exists()
    assert main(["convert", str(tmp_path / "empty"), "--out", str(tmp_path / "o"),
                 "--triangles", "-1"]) == 2


@pytest.mark.parametrize("hostile", ["deep result.json", "wrong-typed result.json",
                                     "formats.json a FIFO"])
def test_a_hostile_results_folder_is_one_line_and_exit_1(tmp_path, capsys, hostile):
    """convert reads a stick's copies too: its documents through the bounded reader."""
    results, out = tmp_path / "r", tmp_path / "o"
    results.mkdir()
    meta = {"method": "ls", "width": 4, "height": 4, "images": ["0.jpg"]}
    if hostile == "deep result.json":
        (results / "result.json").write_text("[" * 100_000 + "]" * 100_000)
    elif hostile == "wrong-typed result.json":
        (results / "result.json").write_text(json.dumps({**meta, "width": "wide"}))
    else:
        (results / "result.json").write_text(json.dumps(meta))
        out.mkdir()
        os.mkfifo(out / "formats.json")
    assert main(["convert", str(results), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    assert ("formats.json" if hostile.startswith("formats") else "result.json") in err, err


def test_a_result_without_depth_gets_it_integrated_for_the_meshes(distant, tmp_path):
    """A solve without --depth (the device's uncalibrated default): convert integrates the
    normals as `solve --depth` would, so the depth files and meshes still come out."""
    import tifffile

    scene, _ = distant
    plain = tmp_path / "results"
    solve_folder(scene, plain)
    assert not (plain / "depth.npy").exists()
    convert(plain, tmp_path / "out", ConvertOptions(formats=("depth", "stl"), triangles=2000,
                                                   session=scene))
    depth = tifffile.imread(tmp_path / "out" / "depth.tif")
    truth = np.load(scene / "results" / "depth.npy")
    solved = np.isfinite(depth)
    assert np.allclose(depth[solved], truth[solved], atol=1e-3 * np.ptp(truth[solved]))


def test_the_twins_ptm_extrapolates_to_a_wider_ring(tmp_path):
    """End to end on the twin: the PTM of the lens ring (lights 10 deg off the axis) relights
    LEDs of a ring 150 mm wide (30 deg off), rendered separately; beyond the captured
    elevation the PTM extrapolates (README), here within 6-7 % RMS of the frame's range,
    each frame's brightness matched by one factor (the wider ring's LEDs are farther)."""
    from ptm_reader import read_ptm, relight

    from smartflash.pipeline.formats.ptm import srgb8, srgb_decode

    for name, extra in (("ring", []), ("wide", ["--ring-radius", "150"])):
        assert main(["simulate", "render", "--scene", "relief", "--out", str(tmp_path / name),
                     "--size", "240x160", "--distant", "--no-noise", *extra]) == 0
    solve_folder(tmp_path / "ring", tmp_path / "ring" / "results")
    out = tmp_path / "out"
    convert(tmp_path / "ring" / "results", out, ConvertOptions(formats=("ptm",)))
    ptm = read_ptm(out / "rti" / "smartflash.ptm")
    record = json.loads((out / "formats.json").read_text())["about"]["rti/smartflash.ptm"]
    assert record["basis_rank"] == 5
    lights = np.loadtxt(tmp_path / "wide" / "lights.txt")
    mask = cv2.imread(str(tmp_path / "ring" / "mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    ambient = srgb_decode(cv2.imread(str(tmp_path / "wide" / "ambient.jpg"))[..., ::-1] / 255)
    for k in (0, 3, 6):
        frame = srgb_decode(cv2.imread(str(tmp_path / "wide" / f"{k}.jpg"))[..., ::-1] / 255)
        frame = np.clip(frame - ambient, 0, None)
        got = relight(ptm, lights[k])
        linear = srgb_decode(np.clip(got, 0, 255) / 255)
        match = np.sum(linear[mask] * frame[mask]) / np.sum(frame[mask] ** 2)
        truth = srgb8(frame * match).astype(float)
        rms = np.sqrt(np.mean((got[mask] - truth[mask]) ** 2))
        assert rms < 0.08 * (truth[mask].max() - truth[mask].min()), (k, rms)


@pytest.mark.parametrize("stop_at", [1, 2, 3, 4, 5])
def test_a_run_killed_midway_leaves_files_the_next_run_replaces(distant, tmp_path,
                                                                 monkeypatch, stop_at):
    """Killed at a rename (a file's, or the manifest's before it), a second run still
    replaces every file the first left: each is in formats.json before it is in place (a
    kill may leave a hidden temporary file, as every atomic write does)."""
    from smartflash.pipeline.formats import output

    scene, _ = distant
    options = ConvertOptions(formats=("normal", "depth"))
    convert(scene / "results", tmp_path, options)
    calls = {"n": 0}
    real = output.os.replace

    def dying(src, dst):
        calls["n"] += 1
        if calls["n"] == stop_at:
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(output.os, "replace", dying)
    flipped = ConvertOptions(formats=("normal", "depth"), green_down=True)  # other bytes
    with pytest.raises(KeyboardInterrupt):
        convert(scene / "results", tmp_path, flipped)
    monkeypatch.setattr(output.os, "replace", real)
    written = convert(scene / "results", tmp_path, flipped)
    from smartflash.core.atomic import sha256_file

    files = json.loads((tmp_path / "formats.json").read_text())["files"]
    assert {name: sha256_file(tmp_path / name) for name in files} == files
    assert set(files) == set(written) - {"formats.json"}
