"""More images than a flag word holds (RTI domes, up to the 1000 of .lp) and .lp input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from test_photometry_scenes import angular_error_deg, render, sphere, to_srgb8

from smartflash.pipeline.photometry.api import solve_folder
from smartflash.pipeline.photometry.errors import SolveInputError
from smartflash.pipeline.photometry.lights import parse_lp
from smartflash.pipeline.photometry.stack import load_stack


def dome(count: int, seed: int = 0) -> np.ndarray:
    """`count` directions spread over the upper hemisphere above 20 deg elevation."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(np.sin(np.radians(20)), 1.0, count)
    phi = rng.uniform(0, 2 * np.pi, count)
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def write_lp_folder(folder, images, lights, kind="png16", prefix="IMG "):
    """Images named with spaces, listed in an .lp file in reverse order of their names."""
    folder.mkdir(parents=True)
    names = [f"{prefix}{k:04d}.{'jpg' if kind == 'jpg' else 'png'}" for k in range(len(images))]
    for name, img in zip(names, images, strict=True):
        if kind == "jpg":
            cv2.imwrite(str(folder / name), to_srgb8(img), [cv2.IMWRITE_JPEG_QUALITY, 95])
        else:
            cv2.imwrite(str(folder / name), np.round(np.clip(img, 0, 1) * 65535)
                        .astype(np.uint16))
    order = list(range(len(images)))[::-1]
    lines = [str(len(images))] + [f"{names[k]} {lights[k][0]:.7f} {lights[k][1]:.7f} "
                                  f"{lights[k][2]:.7f}" for k in order]
    (folder / "dome.lp").write_text("\n".join(lines) + "\n")
    return folder / "dome.lp"


def test_parse_lp_keeps_spaces_in_names_and_checks_the_count():
    names, lights = parse_lp("2\nIMG 01 a.jpg 0 0 1\n\nb.jpg 0.5 0 0.8\n", "x.lp")
    assert names == ["IMG 01 a.jpg", "b.jpg"] and lights.shape == (2, 3)
    with pytest.raises(SolveInputError, match="declares 3 images but lists 2"):
        parse_lp("3\na.jpg 0 0 1\nb.jpg 0 1 1\n", "x.lp")
    with pytest.raises(SolveInputError, match="line 2: not a number"):
        parse_lp("1\na.jpg 0 z 1\n", "x.lp")
    with pytest.raises(SolveInputError, match="first line must be the image count"):
        parse_lp("a.jpg 0 0 1\n", "x.lp")


@pytest.mark.parametrize("count", [96, 300])
def test_many_lights_solve_as_well_as_eight(tmp_path, count):
    normal, inside, _ = sphere(64)
    lights = dome(count)
    images = render(normal, inside, lights, albedo=0.6, noise=0.003, seed=1)
    lp = write_lp_folder(tmp_path / "dome", images, lights,
                         kind="jpg" if count > 257 else "png16")
    for method in ("ls", "robust"):
        result = solve_folder(lp.parent, tmp_path / method, method=method, lights=lp)
        est = np.load(result.files["normal"])
        inliers = np.load(result.files["inliers"])
        assert inliers.dtype == (np.uint16 if count > 255 else np.uint8)
        core = inside & (normal[..., 2] > 0.3)
        assert inliers[core].min() >= 0.25 * count
        assert angular_error_deg(est, normal, core).mean() < 1.0, method
        assert result.meta["images"][0] == f"IMG {count - 1:04d}." + (
            "jpg" if count > 257 else "png")


def test_a_glossy_dome_is_fixed_by_robust(tmp_path):
    normal, inside, _ = sphere(64)
    lights = dome(120, seed=2)
    images = render(normal, inside, lights, albedo=0.5, specular=0.5, shininess=30,
                    noise=0.002, seed=2)
    lp = write_lp_folder(tmp_path / "dome", images, lights)
    errors = {}
    for method in ("ls", "robust"):
        est = np.load(solve_folder(lp.parent, tmp_path / method, method=method,
                                   lights=lp).files["normal"])
        errors[method] = angular_error_deg(est, normal, inside & (normal[..., 2] > 0.3)).mean()
    assert errors["robust"] <= 0.5 * errors["ls"], errors


def test_colour_sum_does_not_overflow_past_257_images(tmp_path):
    """300 white 8-bit frames: a uint16 sum of codes (300 x 255) would wrap."""
    folder = tmp_path / "white"
    folder.mkdir()
    paths = []
    for k in range(300):
        path = folder / f"{k}.png"
        cv2.imwrite(str(path), np.full((8, 8, 3), 250, np.uint8))
        paths.append(path)
    stack = load_stack(paths, keep_peak=False)
    assert stack.sentinel and stack.colour.min() > 0.9 * 65535 * (250 / 255) ** 2.2


def test_near_refuses_more_than_64_images(tmp_path):
    normal, inside, _ = sphere(16)
    lights = dome(70)
    lp = write_lp_folder(tmp_path / "dome", render(normal, inside, lights), lights)
    with pytest.raises(SolveInputError, match="at most 64 images"):
        solve_folder(lp.parent, method="near", lights=lp, calibration=tmp_path / "rig.json")


def test_an_lp_naming_a_missing_image_names_it(tmp_path):
    normal, inside, _ = sphere(16)
    lights = dome(8)
    lp = write_lp_folder(tmp_path / "dome", render(normal, inside, lights), lights)
    (lp.parent / "IMG 0003.png").unlink()
    with pytest.raises(SolveInputError, match="IMG 0003.png: image file not found"):
        solve_folder(lp.parent, lights=lp)


def test_lp_names_written_by_other_tools_find_the_folder_s_images(tmp_path):
    """RTIBuilder writes the absolute Windows paths of the machine that built the project;
    other tools write names below the folder with backslashes, or leading out of it."""
    from smartflash.pipeline.photometry.dataset import read_folder

    project = tmp_path / "coin"
    (project / "jpeg-exports").mkdir(parents=True)
    for name in ("IMG 0001.jpg", "IMG 0002.jpg", "IMG 0003.jpg"):
        (project / "jpeg-exports" / name).write_bytes(b"")
    (tmp_path / "jpeg-exports").mkdir()  # where ../jpeg-exports leads from coin/: never read
    (tmp_path / "jpeg-exports" / "IMG 0003.jpg").write_bytes(b"")
    lines = ["3", r"C:\RTI\coin\jpeg-exports\IMG 0002.jpg 0 0.5 0.8",
             r"jpeg-exports\IMG 0001.jpg 0.5 0 0.8", "../jpeg-exports/IMG 0003.jpg 0 -0.5 0.8"]
    lp = project / "coin.lp"
    lp.write_text("\r\n".join(lines) + "\r\n")
    exports = project / "jpeg-exports"
    expected = [exports / "IMG 0002.jpg", exports / "IMG 0001.jpg", exports / "IMG 0003.jpg"]
    assert read_folder(project, lights=lp).images == expected  # the project folder
    assert read_folder(exports, lights=lp).images == expected  # or the images' own folder
    for name in ("..", "a/..", "./"):
        lp.write_text(f"1\n{name} 0 0 1\n")
        with pytest.raises(SolveInputError, match=f"coin.lp: the image name '{name}' names no"):
            read_folder(project, lights=lp)
    lp.write_text("1\n/elsewhere/IMG 0009.jpg 0 0 1\n")
    with pytest.raises(SolveInputError, match=r"coin/IMG 0009.jpg: image file not found "
                                              r"\(coin.lp names '/elsewhere/IMG 0009.jpg'\)"):
        read_folder(project, lights=lp)


def test_lp_text_as_windows_tools_write_it(tmp_path):
    """A byte-order mark, CRLF lines and Windows-1252 names (an accented file name)."""
    from smartflash.pipeline.photometry.lights import read_lp

    lp = tmp_path / "bom.lp"
    lp.write_bytes("\ufeff2\r\nmédaille 1.jpg 0 0 1\r\nb.jpg 0.5 0 0.8\r\n".encode())
    assert read_lp(lp)[0] == ["médaille 1.jpg", "b.jpg"]
    lp.write_bytes("2\r\nmédaille 1.jpg 0 0 1\r\nb.jpg 0.5 0 0.8\r\n".encode("cp1252"))
    names, lights = read_lp(lp)
    assert names == ["médaille 1.jpg", "b.jpg"] and lights[1].tolist() == [0.5, 0, 0.8]


def test_an_lp_that_is_not_a_regular_file_is_refused(tmp_path):
    import os

    from smartflash.pipeline.photometry.lights import read_lights

    fifo = tmp_path / "dome.lp"
    os.mkfifo(fifo)
    with pytest.raises(SolveInputError, match="dome.lp: lights file is not a regular file"):
        read_lights(fifo)
    (tmp_path / "zero.lp").symlink_to("/dev/zero")
    with pytest.raises(SolveInputError, match="not a regular file"):
        read_lights(tmp_path / "zero.lp")
