"""Spheres, open cylinders and alpha cut-outs render with exact depth, and their pairs with exact truth."""

import numpy as np
import pytest

from pmatch_sfm.synthetic.photometric import PhotometricConfig, augment, shadow
from pmatch_sfm.synthetic.planar_scenes import ScenePairConfig, sample_scene_pair, zoomed
from pmatch_sfm.synthetic.rendering import (
    Camera,
    Cylinder,
    Rectangle,
    Sphere,
    correspondence,
    look_at,
    project,
    render,
    sample_cameras,
    sample_scene,
)
from tests.conftest import textured_image

K = np.array([[80.0, 0, 40], [0, 80.0, 30], [0, 0, 1]])
TEXTURE = textured_image(64, 128, seed=2)


def camera_at(centre, target=(0.0, 0.0, 0.0)) -> Camera:
    return Camera(K, *look_at(np.asarray(centre, float), np.asarray(target, float)), (60, 80))


def test_a_sphere_is_hit_at_its_analytic_depth_and_silhouette():
    sphere = Sphere(np.zeros(3), 1.0, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), TEXTURE)
    view = render([sphere], camera_at([0, 0, -5.0]))
    assert view.depth[30, 40] == pytest.approx(4.0, abs=0.01)  # the centre ray meets the near pole
    # Silhouette: a disc of radius f * r / sqrt(d^2 - r^2) pixels.
    expected_area = np.pi * (80.0 / np.sqrt(25 - 1)) ** 2
    assert (view.surface == 0).sum() == pytest.approx(expected_area, rel=0.05)
    hit = np.isfinite(view.depth)
    np.testing.assert_allclose(np.linalg.norm(view.points[hit], axis=-1), 1.0, atol=1e-6)


def test_an_open_tube_shows_its_inner_wall_through_its_end():
    tube = Cylinder(np.zeros(3), np.array([0, 0, 1.0]), 1.0, 1.0, np.array([1.0, 0, 0]), TEXTURE)
    view = render([tube], camera_at([0, 0, -4.0]))
    assert not np.isfinite(view.depth[30, 40])  # straight through the opening
    hit = np.isfinite(view.depth)
    # Every hit is on the wall (radius 1, |z| <= 1); seen from this end, only the inner side shows.
    points = view.points[hit]
    np.testing.assert_allclose(np.hypot(points[:, 0], points[:, 1]), 1.0, atol=1e-6)
    assert (np.abs(points[:, 2]) <= 1 + 1e-9).all() and (view.depth[hit] >= 3.0 - 1e-9).all()


def test_alpha_holes_show_what_lies_behind():
    alpha = np.zeros((64, 64), bool)
    alpha[:, :32] = True  # the left half of the fence is solid
    fence = Rectangle(np.array([0.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 1.0, 1.0,
                      textured_image(64, 64, seed=1), alpha)
    wall = Rectangle(np.array([0.0, 0, 3]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 10, 10, TEXTURE)
    view = render([fence, wall], camera_at([0, 0, -4.0]))
    columns = project(view.camera, np.array([[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]]))[0][:, 0].astype(int)
    assert view.surface[30, columns[0]] == 0 and view.surface[30, columns[1]] == 1


def test_a_clutter_pair_maps_every_covisible_pixel_onto_the_same_world_point():
    photos = [textured_image(128, 128, seed=s) for s in range(3)]
    rng = np.random.default_rng(4)
    scene = sample_scene(photos, rng, "clutter")
    assert any(not surface.planar for surface in scene.surfaces)
    cam0, cam1 = sample_cameras(rng, scene, (96, 128), max_angle_deg=30)
    view0, view1 = render(scene.surfaces, cam0), render(scene.surfaces, cam1)
    pixels, valid = correspondence(view0, view1)
    assert valid.mean() > 0.05
    col = pixels[valid, 0].astype(int).clip(0, 127)
    row = pixels[valid, 1].astype(int).clip(0, 95)
    # Nearest-pixel lookup: the point in view 1 is within a pixel's footprint of view 0's point.
    gap = np.linalg.norm(view1.points[row, col] - view0.points[valid], axis=-1)
    assert np.median(gap / view0.depth[valid]) < 0.02


def test_scene_pairs_leave_curved_surfaces_out_of_the_plane_ids():
    photos = [textured_image(128, 128, seed=s) for s in range(3)]
    config = ScenePairConfig(kinds=("clutter",), max_zoom=3.0)
    pair = sample_scene_pair(photos, np.random.default_rng(0), (48, 64), config)
    assert (pair["plane0"] == -1).any() and (pair["plane0"] >= 0).any()


@pytest.mark.parametrize("kwargs, message", [({"kinds": ()}, "kinds"), ({"kinds": ("cave",)}, "kinds"),
                                             ({"max_zoom": 0.5}, "max_zoom")])
def test_bad_scene_pair_settings_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ScenePairConfig(**kwargs)


def test_zooming_scales_the_focal_length_and_keeps_the_centre():
    camera = camera_at([0, 0, -4.0])
    zoomed_in = zoomed(camera, 2.0)
    assert zoomed_in.K[0, 0] == 160.0 and zoomed_in.K[0, 2] == 40.0 and camera.K[0, 0] == 80.0


def test_a_shadow_darkens_one_side_within_its_strength():
    shade = shadow((60, 80), np.random.default_rng(0), strength=0.6)
    assert shade.shape == (60, 80, 1)
    assert shade.min() >= 0.4 - 1e-6 and shade.max() <= 1.0
    assert shade.max() - shade.min() > 0.1
    image = np.full((60, 80, 3), 200, np.uint8)
    darker = augment(image, np.random.default_rng(1), PhotometricConfig(brightness=0, contrast=1, gamma=1, colour=1,
                                                                        noise=0, blur_probability=0,
                                                                        grayscale_probability=0,
                                                                        shadow_probability=1.0))
    assert darker.min() < 190 and darker.max() >= 199
