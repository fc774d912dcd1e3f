"""The depth-based co-planarity rule agrees with the renderer's exact plane ids."""

import numpy as np

from pmatch_sfm.training.coplanarity import coplanar_matrix, normals_from_points
from pmatch_sfm.training.planar_scenes import correspondence, render, sample_cameras, sample_scene
from tests.conftest import textured_image


def test_rule_matches_plane_ids_of_a_rendered_scene():
    photos = [textured_image(128, 128, seed=s) for s in range(3)]
    rng = np.random.default_rng(4)
    scene = sample_scene(photos, rng, "planes")
    cam0, cam1 = sample_cameras(rng, scene, (96, 128), max_angle_deg=25)
    view0, view1 = render(scene.rectangles, cam0), render(scene.rectangles, cam1)
    targets, valid = correspondence(view0, view1)
    points = view0.points @ cam0.R.T + cam0.t  # view-0 camera coordinates
    normals = normals_from_points(points)
    # Keep pixels whose 3x3 neighbourhood lies on one plane (finite differences stay on it).
    plane = view0.plane
    interior = np.zeros_like(valid)
    interior[1:-1, 1:-1] = np.all([plane[1 + dy:plane.shape[0] - 1 + dy, 1 + dx:plane.shape[1] - 1 + dx]
                                   == plane[1:-1, 1:-1] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
    rows, cols = np.nonzero(valid & interior)
    pick = rng.choice(len(rows), size=300, replace=False)
    rows, cols = rows[pick], cols[pick]
    pixels = np.stack([cols + 0.5, rows + 0.5], 1)
    R = cam1.R @ cam0.R.T
    t = cam1.t - R @ cam0.t
    a, b = slice(0, 150), slice(150, 300)
    predicted = coplanar_matrix(pixels[a], points[rows[a], cols[a]], normals[rows[a], cols[a]], pixels[b],
                                points[rows[b], cols[b]], normals[rows[b], cols[b]], targets[rows[b], cols[b]],
                                cam0.K, cam1.K, R, t)
    truth = plane[rows[a], cols[a]][:, None] == plane[rows[b], cols[b]][None, :]
    assert truth.any() and (~truth).any()
    assert np.mean(predicted == truth) > 0.99
    assert predicted[truth].mean() > 0.98
