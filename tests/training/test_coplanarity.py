"""The depth-based co-planarity rule agrees with the renderer's exact plane ids."""

import numpy as np

from pmatch_sfm.synthetic.rendering import correspondence, render, sample_cameras, sample_scene
from pmatch_sfm.training.coplanarity import coplanar_matrix, normals_from_points
from tests.conftest import textured_image


def single_plane_neighbourhood(plane):
    """Pixels whose 3x3 neighbourhood lies on one plane (finite differences stay on it)."""
    interior = np.zeros(plane.shape, bool)
    interior[1:-1, 1:-1] = np.all([plane[1 + dy:plane.shape[0] - 1 + dy, 1 + dx:plane.shape[1] - 1 + dx]
                                   == plane[1:-1, 1:-1] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
    return interior


def rendered_pair(kind, seed):
    """A rendered pair of ``kind``: view 0, its camera-frame points, targets in view 1, validity,
    both cameras and the relative pose ``x1 = R x0 + t``."""
    photos = [textured_image(128, 128, seed=s) for s in range(3)]
    rng = np.random.default_rng(seed)
    scene = sample_scene(photos, rng, kind)
    cam0, cam1 = sample_cameras(rng, scene, (96, 128), max_angle_deg=25)
    view0, view1 = render(scene.surfaces, cam0), render(scene.surfaces, cam1)
    targets, valid = correspondence(view0, view1)
    points = view0.points @ cam0.R.T + cam0.t  # view-0 camera coordinates
    R = cam1.R @ cam0.R.T
    return view0, points, targets, valid, cam0, cam1, R, cam1.t - R @ cam0.t, rng


def test_rule_matches_plane_ids_of_a_rendered_scene():
    view0, points, targets, valid, cam0, cam1, R, t, rng = rendered_pair("planes", 4)
    normals = normals_from_points(points)
    plane = view0.surface
    rows, cols = np.nonzero(valid & single_plane_neighbourhood(plane))
    pick = rng.choice(len(rows), size=300, replace=False)
    rows, cols = rows[pick], cols[pick]
    pixels = np.stack([cols + 0.5, rows + 0.5], 1)
    a, b = slice(0, 150), slice(150, 300)
    predicted = coplanar_matrix(pixels[a], points[rows[a], cols[a]], normals[rows[a], cols[a]], pixels[b],
                                points[rows[b], cols[b]], normals[rows[b], cols[b]], targets[rows[b], cols[b]],
                                cam0.K, cam1.K, R, t)
    truth = plane[rows[a], cols[a]][:, None] == plane[rows[b], cols[b]][None, :]
    assert truth.any() and (~truth).any()
    assert np.mean(predicted == truth) > 0.99
    assert predicted[truth].mean() > 0.98


def test_plane_segments_of_a_rendered_room_follow_its_planes():
    from pmatch_sfm.training.coplanarity import plane_segments

    view0, points, targets, valid, cam0, cam1, R, t, _ = rendered_pair("room", 7)
    ids = plane_segments(points, targets, valid, cam0.K, cam1.K, R, t, min_pixels=32)
    assert ids.max() >= 1, "a room shows several planes"
    assert (ids[~valid] == -1).all()
    # Pixels at a plane's edge have mixed finite-difference normals, and those within ~1 px of
    # the edge satisfy the rule for the neighbouring plane too: purity is exact off the edges.
    interior = single_plane_neighbourhood(view0.surface)
    for segment in range(ids.max() + 1):
        true_ids = view0.surface[ids == segment]
        majority = np.bincount(true_ids).argmax()
        assert np.mean(true_ids == majority) > 0.95
        assert np.mean(view0.surface[(ids == segment) & interior] == majority) > 0.999
    assert (ids[valid] >= 0).mean() > 0.8
    again = plane_segments(points, targets, valid, cam0.K, cam1.K, R, t, min_pixels=32)
    assert np.array_equal(ids, again)
