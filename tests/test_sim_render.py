"""The twin's renderer against radiometry and geometry computed here by hand.

Every expected value below is recomputed from the definitions (ray through a pixel, ray/sphere
quadratic, E * rho * cos(theta) / r^2 * cos^mu, a densely sampled shadow segment), never with
the renderer's own functions.
"""

from __future__ import annotations

import numpy as np
import pytest

from smartflash.sim.backdrop import WithBackdrop
from smartflash.sim.camera_model import CameraModel
from smartflash.sim.heightfield import GridField, HeightFieldScene
from smartflash.sim.library import glossy_sphere, make_scene, paper_v, relief_plate, scene_names
from smartflash.sim.library import sphere as sphere_scene
from smartflash.sim.render import (
    Renderer,
    ground_truth,
    light_vectors,
    render_scene,
    scene_light_directions,
)
from smartflash.sim.scenes import Pose
from smartflash.sim.simrig import SimRig

CAM = CameraModel(160, 120, 220.0, 220.0, 79.5, 59.5)


def hand_ray(u: float, v: float, cam: CameraModel = CAM) -> np.ndarray:
    d = np.array([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0])
    return d / np.linalg.norm(d)


def hand_sphere_hit(d: np.ndarray, c: np.ndarray, r: float) -> np.ndarray:
    b = d @ c
    t = b - np.sqrt(b * b - (c @ c - r * r))
    return t * d


def hand_lambert(p, n, rig: SimRig, k: int, albedo: float) -> float:
    v = rig.positions_mm[k] - p
    r = np.linalg.norm(v)
    cos_theta = max(n @ v / r, 0.0)
    aniso = max(rig.axes[k] @ (-v / r), 0.0) ** rig.mu[k]
    lux = rig.intensity_cd * rig.gains[k] * aniso / (r / 1000.0) ** 2     # I / d^2, d in m
    return albedo * lux * cos_theta / np.pi                               # cd/m^2


@pytest.mark.parametrize("mu", [1.0, 3.0])
def test_sphere_pixels_equal_inverse_square_lambert(mu):
    rig = SimRig.ring(mu=mu, gain_spread=0.1, seed=3)
    centre = np.array([6.0, -4.0, 300.0])
    scene = sphere_scene(distance_mm=300.0, radius_mm=40.0, albedo=0.7, offset_mm=(6, -4, 0))
    renderer = Renderer(scene, rig, CAM)
    for u, v in [(80, 60), (62, 48), (101, 71), (70, 77), (88, 42)]:
        p = hand_sphere_hit(hand_ray(u, v), centre, 40.0)
        n = (p - centre) / 40.0
        for k in range(rig.count):
            expected = hand_lambert(p, n, rig, k, 0.7)
            assert renderer.led_image(k)[v, u] == pytest.approx(expected, rel=1e-5, abs=1e-7)


def test_twice_as_far_quarters_the_irradiance():
    # One isotropic LED at the optical centre: scaling the scene by 2 keeps every angle and
    # doubles every distance, so each pixel must read exactly a quarter.
    rig = SimRig(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), np.ones(1), mu=0.0,
                 intensity_cd=50.0)
    near = Renderer(sphere_scene(150.0, 30.0, 0.8, offset_mm=(10, 5, 0)), rig, CAM).render([1])
    far = Renderer(sphere_scene(300.0, 60.0, 0.8, offset_mm=(20, 10, 0)), rig, CAM).render([1])
    mask = near > 0
    assert mask.sum() > 1000 and np.array_equal(mask, far > 0)
    np.testing.assert_allclose(far[mask] / near[mask], 0.25, rtol=1e-5)


def test_weights_add_linearly_with_room_light():
    rig = SimRig.ring()
    scene = sphere_scene(albedo=0.5)
    renderer = Renderer(scene, rig, CAM, room_lux=300.0)
    gt = ground_truth(scene, CAM)
    dark = renderer.render(np.zeros(8))
    np.testing.assert_allclose(dark[gt.mask], 0.5 * 300.0 / np.pi, rtol=1e-6)   # rho E / pi
    assert np.all(dark[~gt.mask] == 0)
    w = np.array([0.5, 0, 1, 0, 0, 0, 0.25, 0])
    mixed = renderer.render(w)
    expected = dark + 0.5 * renderer.led_image(0) + renderer.led_image(2) \
        + 0.25 * renderer.led_image(6)
    np.testing.assert_allclose(mixed, expected, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(render_scene(scene, rig, CAM, w, room_lux=300.0), mixed,
                               rtol=1e-6)


def test_row_bands_equal_the_whole_frame():
    rig = SimRig.ring()
    scene = make_scene("blocks")
    w = np.eye(8)[3] + 0.5 * np.eye(8)[6]
    whole = Renderer(scene, rig, CAM, room_lux=20.0).render(w)
    bands = Renderer(scene, rig, CAM, room_lux=20.0, band_rows=7,
                     basis_max_pixels=0).render(w)
    np.testing.assert_allclose(bands, whole, rtol=1e-6, atol=1e-7)


def _tower_scene() -> HeightFieldScene:
    """A plate with one round tower: radius 10 mm, 20 mm tall, 0.4 mm rounded edge."""
    cell, half = 0.2, (60.0, 40.0)
    xs = np.arange(-half[0], half[0] + cell / 2, cell)
    ys = np.arange(half[1], -half[1] - cell / 2, -cell)
    x, y = np.meshgrid(xs, ys)
    t = np.clip((10.0 - np.hypot(x, y)) / 0.4, 0, 1)
    heights = 20.0 * t * t * (3 - 2 * t)
    grid = GridField(heights, *half)
    return HeightFieldScene(Pose.facing(300.0), "tower",
                            surface=grid.surface(lambda a, b: np.full(len(a), 0.5)))


def _hand_blocked(p_obj: np.ndarray, led_obj: np.ndarray) -> bool | None:
    """Sample the segment densely: True through the tower's core, False clear of it, None for
    a graze of the rounded edge."""
    s = np.linspace(0.0, 25.0 / (led_obj[2] - p_obj[2]), 20001)[1:]
    q = p_obj + s[:, None] * (led_obj - p_obj)
    r, z = np.hypot(q[:, 0], q[:, 1]), q[:, 2]
    if np.any((r < 9.5) & (z < 19.9)):
        return True
    if np.all((r > 10.1) | (z > 20.1)):
        return False
    return None


def test_cast_shadow_darkens_only_the_blocked_leds():
    rig = SimRig.ring(gain_spread=0.0)
    scene = _tower_scene()
    cam = CameraModel(200, 160, 900.0, 900.0, 99.5, 79.5)     # 0.33 mm per pixel
    renderer = Renderer(scene, rig, cam)
    leds_obj = (rig.positions_mm - np.array([0, 0, 300.0])) * np.array([1, -1, -1])
    single = 0
    checked = 0
    for radius in (10.8, 11.5, 12.5, 13.5):
        for phi in np.radians(np.arange(0, 360, 15)):
            # The pixel nearest the plate point, then the plate point that pixel really sees.
            x, y = radius * np.cos(phi), radius * np.sin(phi)
            u = int(round(cam.fx * x / 300.0 + cam.cx))
            v = int(round(cam.fy * -y / 300.0 + cam.cy))
            d = hand_ray(u, v, cam)
            p_cam = d * 300.0 / d[2]
            p_obj = np.array([p_cam[0], -p_cam[1], 0.0])
            if np.hypot(*p_obj[:2]) < 10.5:
                continue
            blocked = [_hand_blocked(p_obj, leds_obj[k]) for k in range(rig.count)]
            if None in blocked:
                continue
            for k in range(rig.count):
                value = renderer.led_image(k)[v, u]
                expected = hand_lambert(p_cam, np.array([0.0, 0.0, -1.0]), rig, k, 0.5)
                assert value == pytest.approx(0.0 if blocked[k] else expected, rel=1e-4), \
                    (radius, np.degrees(phi), k)
            checked += 1
            single += sum(blocked) == 1
    assert checked > 50       # the rest graze the rounded edge and are left out
    assert single >= 5    # points in the shadow of exactly one LED: dark only in its image


def test_blocks_scene_has_shadows_that_move_with_the_led():
    rig = SimRig.ring()
    renderer = Renderer(make_scene("blocks"), rig, CAM)
    gt = ground_truth(renderer.scene, CAM)
    lit_facing = np.stack([renderer.led_image(k) for k in range(8)])
    n_dark = [(gt.mask & (img == 0) & (gt.normal[..., 2] > 0.99)).sum() for img in lit_facing]
    # Flat, upward-facing plate pixels can only be dark by a cast shadow; each LED has some,
    # in different places.
    assert min(n_dark) > 10
    assert not np.array_equal(lit_facing[0] == 0, lit_facing[4] == 0)


def test_ground_truth_of_sphere_and_fold():
    gt = ground_truth(sphere_scene(300.0, 40.0), CAM)
    centre = np.array([0, 0, 300.0])
    for u, v in [(80, 60), (65, 50)]:
        p = hand_sphere_hit(hand_ray(u, v), centre, 40.0)
        np.testing.assert_allclose(gt.normal[v, u], (p - centre) / 40.0 * [1, -1, -1],
                                   atol=1e-6)
        assert gt.depth[v, u] == pytest.approx(p[2], rel=1e-6)
    np.testing.assert_allclose(np.linalg.norm(gt.normal[gt.mask], axis=1), 1.0, rtol=1e-5)
    assert np.all(gt.normal[~gt.mask] == 0) and np.all(gt.depth[~gt.mask] == 0)
    # Photometric frame: the top of the sphere faces up (+y), its left side left (-x).
    top = np.argmax(gt.mask[:, 80])
    assert gt.normal[top + 1, 80, 1] > 0.8
    left = np.argmax(gt.mask[60])
    assert gt.normal[60, left + 1, 0] < -0.8

    fold = ground_truth(paper_v(fold_deg=30.0), CAM)
    s, c = np.sin(np.radians(30)), np.cos(np.radians(30))
    # A valley opening toward the camera: the left face looks right, the right face left.
    np.testing.assert_allclose(fold.normal[60, 50], [s, 0, c], atol=1e-6)
    np.testing.assert_allclose(fold.normal[60, 110], [-s, 0, c], atol=1e-6)


def test_relief_is_under_a_millimetre_deep():
    gt = ground_truth(relief_plate(depth_mm=0.6), CameraModel(400, 300, 600, 600, 199.5, 149.5))
    plate = np.median(gt.depth[gt.mask])
    engraving = gt.depth[gt.mask].max() - plate
    assert 0.4 < engraving <= 0.6 + 1e-3


def test_colour_scene_shading_is_grey_times_albedo():
    rig = SimRig.ring()
    scene = make_scene("can")
    gt = ground_truth(scene, CAM)
    img = Renderer(scene, rig, CAM).led_image(2)
    assert img.shape == (120, 160, 3) and gt.albedo.shape == (120, 160, 3)
    lit = gt.mask & (img.min(axis=2) > 1e-3)
    shading = img[lit] / gt.albedo[lit]
    np.testing.assert_allclose(shading, shading[:, :1].repeat(3, axis=1), rtol=1e-5)
    assert np.ptp(gt.albedo[gt.mask], axis=0).max() > 0.5     # a colourful label


def hand_ggx(n, l_dir, view, alpha: float, f0: float) -> float:
    """pi f_s (n.l) per unit irradiance from the textbook formulas, term by term."""
    h = (l_dir + view) / np.linalg.norm(l_dir + view)
    nh, nl, nv, vh = n @ h, n @ l_dir, n @ view, view @ h
    d = alpha ** 2 / (np.pi * (nh ** 2 * (alpha ** 2 - 1) + 1) ** 2)
    g1 = [2 * c / (c + np.sqrt(alpha ** 2 + (1 - alpha ** 2) * c ** 2)) for c in (nl, nv)]
    fresnel = f0 + (1 - f0) * (1 - vh) ** 5
    return np.pi * d * g1[0] * g1[1] * fresnel / (4 * nl * nv) * nl


@pytest.mark.parametrize("polarised", [False, True])
def test_glossy_lobe_adds_ggx_smith_schlick(polarised):
    from smartflash.sim.brdf import Polariser

    kit = Polariser(0.03, 0.4) if polarised else None
    rig = SimRig.ring(gain_spread=0.0, polariser=kit)
    scene = glossy_sphere(300.0, 40.0, ks=0.4, roughness=0.25)
    img = Renderer(scene, rig, CAM).led_image(0)
    centre = np.array([0, 0, 300.0])
    for u, v in [(80, 60), (80, 52), (74, 57), (95, 70)]:
        p = hand_sphere_hit(hand_ray(u, v), centre, 40.0)
        n = (p - centre) / 40.0
        l_dir = rig.positions_mm[0] - p
        r2 = l_dir @ l_dir
        l_dir /= np.sqrt(r2)
        lux = rig.intensity_cd * (rig.axes[0] @ -l_dir) ** rig.mu[0] / (r2 / 1e6)
        diffuse = hand_lambert(p, n, rig, 0, 0.6)
        spec = 0.4 * hand_ggx(n, l_dir, -p / np.linalg.norm(p), 0.25 ** 2, 0.04) * lux / np.pi
        if kit is not None:
            diffuse, spec = diffuse * 0.4 ** 2, spec * 0.03 * 0.4 ** 2
        assert img[v, u] == pytest.approx(diffuse + spec, rel=1e-5)


def test_ggx_lobe_is_normalised_reciprocal_and_tinted_for_metals():
    from smartflash.sim.brdf import Specular

    # The GGX distribution integrates to one over the projected hemisphere of normals:
    # int D(h) (n.h) dw = 1 (Walter et al. 2007 eq. 4), checked by quadrature in theta.
    theta = np.linspace(0, np.pi / 2, 200001)
    for r in (0.05, 0.3, 0.6):
        a2 = r ** 4
        d = a2 / (np.pi * (np.cos(theta) ** 2 * (a2 - 1) + 1) ** 2)
        assert np.trapezoid(d * np.cos(theta) * np.sin(theta) * 2 * np.pi, theta) == \
            pytest.approx(1.0, rel=1e-3)
    lobe = Specular(0.7, 0.3)
    rng = np.random.default_rng(0)
    n = np.tile([0.0, 0.0, 1.0], (50, 1))
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    a[:, 2], b[:, 2] = np.abs(a[:, 2]), np.abs(b[:, 2])
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    # f_s(l, v) = factor / (n.l) is symmetric in l and v (Helmholtz reciprocity).
    np.testing.assert_allclose(lobe.factor(n, a, b) / a[:, 2], lobe.factor(n, b, a) / b[:, 2],
                               rtol=1e-9)
    gold = Specular(1.0, 0.3, (1.0, 0.71, 0.29))
    head_on = np.tile([0.0, 0.0, 1.0], (1, 1))
    rgb = gold.factor(head_on, head_on, head_on, channels=3)[0]
    np.testing.assert_allclose(rgb / rgb[0], [1.0, 0.71, 0.29], rtol=1e-9)
    # Below the horizon there is no highlight.
    assert gold.factor(head_on, -head_on, head_on)[0] == 0.0


def test_distant_lights_light_a_plane_uniformly():
    rig = SimRig.ring(gain_spread=0.0)
    scene = paper_v(fold_deg=30.0)
    img = Renderer(scene, rig, CAM, light_model="distant").led_image(2)
    c = scene.centre_mm
    v = rig.positions_mm[2] - c
    r = np.linalg.norm(v)
    s, co = np.sin(np.radians(30)), np.cos(np.radians(30))
    n_left_cv = np.array([s, 0, -co])        # photometric (s, 0, c) -> camera frame
    e = rig.intensity_cd * (rig.axes[2] @ (-v / r)) ** rig.mu[2] / (r / 1000.0) ** 2
    assert img[60, 50] == pytest.approx(e * 0.85 * (n_left_cv @ v / r) / np.pi, rel=1e-6)
    assert img[40, 45] == pytest.approx(img[60, 50], rel=1e-9)


def test_light_vectors_and_lights_txt_directions():
    rig = SimRig.ring()
    scene = sphere_scene()
    dirs = scene_light_directions(scene, rig)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)
    # LED 0 sits at 12 o'clock: its light comes from above (+y in the photometric frame);
    # LED 2 (clockwise seen from the subject) is on the camera's left (-x).
    assert dirs[0, 1] > 0.1 and abs(dirs[0, 0]) < 1e-9
    assert dirs[2, 0] < -0.1 and abs(dirs[2, 1]) < 1e-9
    gt = ground_truth(scene, CAM)
    per_pixel = light_vectors(gt.points, rig, gt.mask)
    assert per_pixel.shape == (8, 120, 160, 3)
    p = gt.points[60, 80]
    hand = (rig.positions_mm[5] - p) / np.linalg.norm(rig.positions_mm[5] - p) * [1, -1, -1]
    np.testing.assert_allclose(per_pixel[5, 60, 80], hand, rtol=1e-6)


def test_every_named_scene_renders_with_truth():
    rig = SimRig.ring()
    small = CAM.scaled(80, 60)
    for name in scene_names():
        scene = make_scene(name)
        gt = ground_truth(scene, small)
        img = Renderer(scene, rig, small).render(np.eye(8)[1])
        assert 0.05 < gt.mask.mean() < 0.9, name
        assert np.all(np.isfinite(img)) and img[gt.mask].mean() > 0.05, name


def test_bad_input_is_refused():
    renderer = Renderer(sphere_scene(), SimRig.ring(), CAM)
    with pytest.raises(ValueError, match="8 non-negative LED weights"):
        renderer.render([1, 0])
    with pytest.raises(ValueError, match="light model"):
        Renderer(sphere_scene(), SimRig.ring(), CAM, light_model="area")
    with pytest.raises(ValueError, match="unknown scene"):
        make_scene("teapot")


@pytest.mark.parametrize("rotation, expected", [
    ((0.0, 20.0, 0.0), (np.sin(np.radians(20)), 0.0, np.cos(np.radians(20)))),
    ((15.0, 0.0, 0.0), (0.0, -np.sin(np.radians(15)), np.cos(np.radians(15)))),
])
def test_pose_turns_the_object_about_its_own_axes(rotation, expected):
    # The plate's normal is +Z of its frame (X right, Y up, Z toward the camera, the
    # photometric axes at the default pose); Ry(20) tips it right, Rx(15) tips it down.
    gt = ground_truth(relief_plate(rotation_deg=rotation), CAM)
    normals = gt.normal[gt.mask]
    flat = np.median(normals, axis=0)
    np.testing.assert_allclose(flat, expected, atol=1e-6)
    # The pixel at the optical axis sees the plate's centre at 300 mm.
    assert gt.depth[59:61, 79:81].mean() == pytest.approx(300.0, abs=0.5)


def test_backdrop_catches_the_sphere_shadow_and_stays_out_of_the_mask():
    rig = SimRig.ring(gain_spread=0.0)
    scene = WithBackdrop(sphere_scene(300.0, 40.0), albedo=0.5, gap_mm=60.0)
    renderer = Renderer(scene, rig, CAM)
    gt = ground_truth(scene, CAM)
    assert np.array_equal(gt.mask, ground_truth(sphere_scene(300.0, 40.0), CAM).mask)
    centre = np.array([0.0, 0.0, 300.0])
    checked = shadowed = 0
    for u in range(0, 160, 3):
        for v in range(0, 120, 3):
            d = hand_ray(u, v)
            b = d @ centre
            if b * b - (centre @ centre - 1600.0) > 0:
                continue                          # the sphere is in the way: not backdrop
            p = d * 360.0 / d[2]                  # the wall at z = 360 mm
            for k in (0, 4):
                seg = rig.positions_mm[k] - p
                # Does the segment to the LED pass through the sphere? (closest approach)
                t = np.clip((centre - p) @ seg / (seg @ seg), 0, 1)
                miss = np.linalg.norm(p + t * seg - centre) - 40.0
                if abs(miss) < 0.5:
                    continue                      # grazing the limb: left out
                expected = 0.0 if miss < 0 else hand_lambert(p, np.array([0, 0, -1.0]), rig,
                                                             k, 0.5)
                assert renderer.led_image(k)[v, u] == pytest.approx(expected, rel=1e-5)
                checked += 1
                shadowed += miss < 0
    assert checked > 500 and shadowed > 10
    with pytest.raises(ValueError, match="height field"):
        WithBackdrop(make_scene("blocks"))


def test_tilted_can_shows_its_top_cap():
    # Tipped 30 degrees toward the camera (about its X axis) the lid faces (0, cos, sin).
    gt = ground_truth(make_scene("can", rotation_deg=(30.0, 0.0, 0.0)), CAM)
    lid = gt.mask & (gt.normal[..., 1] > 0.8)
    assert lid.sum() > 100
    np.testing.assert_allclose(gt.normal[lid], np.broadcast_to(
        [0.0, np.cos(np.radians(30)), np.sin(np.radians(30))], (lid.sum(), 3)), atol=1e-9)
    # The lid is above the label in the image and shares no pixel with the side.
    rows = np.flatnonzero(lid.any(axis=1))
    side_rows = np.flatnonzero((gt.mask & (np.abs(gt.normal[..., 1]) < 0.6)).any(axis=1))
    assert rows.min() < side_rows.min()
