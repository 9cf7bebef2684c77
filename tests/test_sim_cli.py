"""`smartflash simulate render|gallery`: the folder layout, ground truth and rig.json."""

from __future__ import annotations

import numpy as np
import pytest

from smartflash.cli import main
from smartflash.core.rigfile import load_rig
from smartflash.sim import calibration_scenes, gallery
from smartflash.sim.camera_model import decode_image
from smartflash.sim.library import scene_names


def test_render_writes_the_solve_layout_with_truth(tmp_path, capsys):
    out = tmp_path / "v"
    assert main(["simulate", "render", "--scene", "paper-v", "--out", str(out),
                 "--size", "80x60", "--format", "linear", "--pose", "0,10,0,5,0,0",
                 "--gloss", "0.4,0.25", "--distortion=-0.1,0.02", "--ring-radius", "60",
                 "--ring-offset", "30", "--gain-spread", "0", "--mu", "2"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    names = {p.name for p in out.iterdir()}
    assert {f"{i}.png" for i in range(8)} | {"ambient.png", "gt_normal.npy", "gt_depth.npy",
                                             "gt_albedo.npy", "gt_points.npy", "mask.png",
                                             "lights.txt", "rig.json"} == names
    normal = np.load(out / "gt_normal.npy")
    depth = np.load(out / "gt_depth.npy")
    mask = decode_image((out / "mask.png").read_bytes()) > 0
    assert normal.dtype == np.float32 and normal.shape == (60, 80, 3)
    assert depth.shape == (60, 80) and 250 < depth[mask].mean() < 350
    np.testing.assert_allclose(np.linalg.norm(normal[mask], axis=1), 1.0, rtol=1e-5)
    assert np.all(normal[~mask] == 0)
    lights = np.loadtxt(out / "lights.txt")
    assert lights.shape == (8, 3)
    np.testing.assert_allclose(np.linalg.norm(lights, axis=1), 1.0)
    rig = load_rig(out / "rig.json")
    assert len(rig.leds) == 8 and rig.K[0, 2] == pytest.approx(39.5)
    assert rig.dist[:2].tolist() == [-0.1, 0.02]
    np.testing.assert_allclose(np.hypot(*rig.positions_mm[:, :2].T), 60.0)
    assert np.all(rig.positions_mm[:, 2] == 30.0) and np.all(rig.gains == 1.0)
    assert {led.mu for led in rig.leds} == {2.0}
    assert rig.extra["scene"]["name"] == "paper-v"
    assert rig.extra["scene"]["specular"]["ks"] == 0.4
    assert rig.extra["scene"]["centre_mm"] == pytest.approx([5.0, 0.0, 300.0])
    # lights.txt is the direction from the scene centre to each LED of rig.json.
    centre = np.array(rig.extra["scene"]["centre_mm"])
    v = rig.positions_mm - centre
    np.testing.assert_allclose(lights, v / np.linalg.norm(v, axis=1)[:, None] * [1, -1, -1],
                               atol=1e-8)
    frames = [decode_image((out / f"{i}.png").read_bytes()) for i in range(8)]
    ambient = decode_image((out / "ambient.png").read_bytes())
    assert all(f[mask].mean() > 5 * ambient[mask].mean() for f in frames)


def test_render_refuses_a_folder_with_the_other_format(tmp_path, capsys):
    args = ["simulate", "render", "--scene", "sphere", "--out", str(tmp_path), "--size", "32x24"]
    assert main(args) == 0
    assert main(args) == 0                        # the same format again: re-rendered
    assert main(args + ["--format", "linear"]) == 1
    assert "0.jpg" in capsys.readouterr().err
    assert not (tmp_path / "0.png").exists()


def test_help_lists_every_scene(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "render", "--help"])
    text = capsys.readouterr().out
    for name in [*scene_names(), "mirror", "chrome-sphere", "gain-card"]:
        assert name in text


def test_bad_arguments_fail_with_a_message(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "render", "--scene", "teapot", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["simulate", "render", "--scene", "sphere", "--out", str(tmp_path),
              "--size", "big"])
    assert "WxH" in capsys.readouterr().err
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    assert main(["simulate", "render", "--scene", "sphere", "--out", str(blocked),
                 "--size", "32x24"]) == 1
    assert str(blocked) in capsys.readouterr().err


def test_mirror_scene_dispatches_to_the_calibration_scenes(tmp_path, monkeypatch, capsys):
    calls = []

    def fake(out_dir, size, image_format, seed, spec, **poses):
        assert spec.camera.size == size and spec.rig.count == 8
        assert spec.rig.extra["axis_error_deg"] == 4.0 and np.ptp(spec.rig.mu) > 0
        calls.append((str(out_dir), poses, size, image_format, seed))
        return tmp_path

    for name in ("render_mirror_session", "render_sphere_session", "render_gain_session"):
        monkeypatch.setattr(calibration_scenes, name, fake)
    assert main(["simulate", "render", "--scene", "mirror", "--poses", "3", "--out",
                 str(tmp_path), "--size", "320x240", "--seed", "4"]) == 0
    assert main(["simulate", "render", "--scene", "chrome-sphere", "--poses", "2", "--out",
                 str(tmp_path), "--format", "linear"]) == 0
    assert main(["simulate", "render", "--scene", "gain-card", "--out", str(tmp_path)]) == 0
    assert calls == [(str(tmp_path), {"poses": 3}, (320, 240), "jpeg", 4),
                     (str(tmp_path), {"poses": 2}, (648, 432), "linear", 0),
                     (str(tmp_path), {}, (648, 432), "jpeg", 0)]
    monkeypatch.delattr(calibration_scenes, "render_mirror_session")
    assert main(["simulate", "render", "--scene", "mirror", "--out", str(tmp_path)]) == 1
    assert "render_mirror_session" in capsys.readouterr().err


def test_gallery_writes_every_scene_and_a_contact_sheet(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(gallery, "_mirror_strip", lambda camera: None)
    assert main(["simulate", "gallery", "--out", str(tmp_path), "--size", "48x32"]) == 0
    sheet = tmp_path / "gallery.png"
    assert capsys.readouterr().out.strip() == str(sheet)
    for name in scene_names():
        strip = decode_image((tmp_path / f"{name}.png").read_bytes())
        assert strip.shape == (32, 48 * 6, 3) and strip.max() > 0.2
    assert (tmp_path / "sphere-backdrop.png").exists()
    glossy = gallery.glossy_strips()
    for stem, *_ in glossy:
        assert decode_image((tmp_path / f"{stem}.png").read_bytes()).shape == (32, 48 * 6, 3)
    image = decode_image(sheet.read_bytes())
    rows = len(scene_names()) + len(glossy) + 1
    assert image.shape == ((32 + gallery.LABEL_PX) * rows, 48 * 6, 3)


def test_backdrop_is_lit_but_outside_the_mask(tmp_path):
    plain, walled = tmp_path / "plain", tmp_path / "walled"
    base = ["simulate", "render", "--scene", "can", "--size", "64x48", "--no-noise"]
    assert main(base + ["--out", str(plain)]) == 0
    assert main(base + ["--out", str(walled), "--backdrop", "0.4"]) == 0
    mask = decode_image((walled / "mask.png").read_bytes()) > 0
    assert np.array_equal(mask, decode_image((plain / "mask.png").read_bytes()) > 0)
    lit = decode_image((walled / "3.jpg").read_bytes())
    assert lit[~mask].mean() > 0.05 > decode_image((plain / "3.jpg").read_bytes())[~mask].mean()
    assert load_rig(walled / "rig.json").extra["scene"]["backdrop"]["albedo"] == 0.4
