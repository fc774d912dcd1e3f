"""The data engine's ground truth is exact: checked against the images it renders."""

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pmatch_sfm.synthetic.homography_pairs import HomographyConfig, sample_pair
from pmatch_sfm.synthetic.rendering import correspondence, project, render, sample_cameras, sample_scene
from pmatch_sfm.training.supervision import DenseTruth, at_resolution, coarse_match_targets
from tests.conftest import textured_image


def photometric_error(pair):
    warped = F.grid_sample(pair["image1"][None], pair["warp0to1"][None], align_corners=False)[0]
    valid = pair["valid0"]
    return (warped - pair["image0"]).abs().mean(0)[valid].mean().item(), valid.float().mean().item()


def test_homography_pair_warp_reproduces_the_other_view():
    photo = cv2.GaussianBlur(textured_image(480, 640, seed=3), (0, 0), 4)
    pair = sample_pair(photo, np.random.default_rng(0), HomographyConfig(image_size=(96, 128)))
    error, covisible = photometric_error(pair)
    assert covisible > 0.2
    unrelated = (pair["image1"] - pair["image0"]).abs().mean().item()
    assert error < 0.1 * unrelated  # only bilinear resampling of the photo differs
    # The two directions are inverse to each other.
    back = F.grid_sample(pair["warp1to0"].permute(2, 0, 1)[None], pair["warp0to1"][None], align_corners=False)
    inner = pair["valid0"] & (pair["warp0to1"].abs() < 0.9).all(-1)
    grid = pair["warp0to1"].new_tensor(np.stack(np.meshgrid((np.arange(128) * 2 + 1) / 128 - 1,
                                                            (np.arange(96) * 2 + 1) / 96 - 1), -1))
    assert (back[0].permute(1, 2, 0) - grid)[inner].abs().max() < 0.02


def test_rendered_scene_ground_truth_is_exact():
    photos = [textured_image(256, 256, seed=s) for s in range(4)]
    rng = np.random.default_rng(1)
    scene = sample_scene(photos, rng, "boxes")
    cam0, cam1 = sample_cameras(rng, scene, (64, 80), max_angle_deg=20)
    view0, view1 = render(scene.surfaces, cam0), render(scene.surfaces, cam1)
    pixels, valid = correspondence(view0, view1)
    assert valid.mean() > 0.1
    # Depth is the camera z of the rendered world point, and the point re-projects onto its pixel.
    reproj, z = project(cam0, view0.points)
    hit = np.isfinite(view0.depth)
    np.testing.assert_allclose(z[hit], view0.depth[hit], rtol=1e-6)
    xs, ys = np.meshgrid(np.arange(80) + 0.5, np.arange(64) + 0.5)
    np.testing.assert_allclose(reproj[hit], np.stack([xs, ys], -1)[hit], atol=1e-6)
    # Co-visible pixels land on the same plane at the same depth in view 1.
    col, row = pixels[valid, 0].astype(int).clip(0, 79), pixels[valid, 1].astype(int).clip(0, 63)
    assert (view1.surface[row, col] == view0.surface[valid]).all()


def brute_force_depth_and_plane(rectangles, camera):
    """Every pixel-centre ray against every rectangle, nearest hit: (H, W) depth (inf: none), plane (-1)."""
    h, w = camera.size
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    cam_rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ np.linalg.inv(camera.K).T  # z_cam = 1
    world_rays = cam_rays @ camera.R
    hits = []
    for rect in rectangles:
        normal = np.cross(rect.axis_u, rect.axis_v)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (rect.centre - camera.centre) @ normal / (world_rays @ normal)
        local = camera.centre + z[..., None] * world_rays - rect.centre
        on = (z > 1e-3) & (np.abs(local @ rect.axis_u) <= rect.half_u) & (np.abs(local @ rect.axis_v) <= rect.half_v)
        hits.append(np.where(on, z, np.inf))
    hits = np.stack(hits)
    nearest = hits.argmin(0)
    depth = hits.min(0)
    return depth, np.where(np.isfinite(depth), nearest, -1)


@pytest.mark.parametrize("kind", ["room", "boxes", "planes"])
def test_render_matches_a_brute_force_ray_cast(kind):
    # Rooms put walls behind and beside the camera; boxes leave many faces outside the view.
    photos = [textured_image(64, 64, seed=s) for s in range(3)]
    rng = np.random.default_rng(7)
    scene = sample_scene(photos, rng, kind)
    for camera in sample_cameras(rng, scene, (48, 60), count=3, max_angle_deg=60):
        view = render(scene.surfaces, camera)
        depth, plane = brute_force_depth_and_plane(scene.surfaces, camera)
        hit = np.isfinite(depth)
        assert (np.isfinite(view.depth) == hit).mean() > 0.999
        both = hit & np.isfinite(view.depth)
        assert (view.surface[both] == plane[both]).mean() > 0.999
        np.testing.assert_allclose(view.depth[both & (view.surface == plane)], depth[both & (view.surface == plane)],
                                   rtol=1e-9)


def test_truth_at_a_coarser_resolution_drops_mixed_cells():
    warp = torch.rand(1, 8, 8, 2) * 2 - 1
    valid = torch.ones(1, 8, 8, dtype=torch.bool)
    valid[0, 0, 0] = False
    plane = torch.zeros(1, 8, 8, dtype=torch.int64)
    plane[0, :, 5:] = 1
    coarse = at_resolution(DenseTruth(warp, valid, plane), (2, 2))
    # Cell (0, 0) reads pixels 1..2: valid. Cell (0, 1) reads columns 5..6: plane 1 only.
    assert coarse.valid.tolist() == [[[True, True], [True, True]]]
    assert coarse.plane.tolist() == [[[0, 1], [0, 1]]]
    torch.testing.assert_close(coarse.warp[0, 0, 0], warp[0, 1:3, 1:3].reshape(-1, 2).mean(0))
    fine = at_resolution(DenseTruth(warp, valid, plane), (4, 4))
    assert not fine.valid[0, 0, 0]  # reads the invalid pixel
    assert not fine.valid[0, :, 2].any()  # mixes planes 0 and 1 (columns 4..5)


def test_coarse_match_targets():
    warp = torch.tensor([[[[-0.9, -0.9], [0.9, 0.9]]]])  # two source cells
    valid = torch.tensor([[[True, False]]])
    targets = coarse_match_targets(DenseTruth(warp, valid, torch.zeros(1, 1, 2)), (2, 3))
    assert targets.tolist() == [[0, -1]]


def test_covisibility_rejects_occluded_pixels():
    from pmatch_sfm.synthetic.rendering import Camera, Rectangle, look_at

    texture = textured_image(64, 64, seed=5)
    wall = Rectangle(np.array([0.0, 0, 10]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 20, 20, texture)
    occluder = Rectangle(np.array([0.0, 0, 5]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 0.6, 0.6, texture)
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    cams = [Camera(K, *look_at(np.array([x, 0.0, 0.0]), np.array([x, 0.0, 10.0])), (48, 64)) for x in (-1.0, 1.0)]
    view0, view1 = (render([wall, occluder], c) for c in cams)
    pixels, valid = correspondence(view0, view1)
    on_wall = view0.surface == 0
    col = pixels[..., 0].astype(int).clip(0, 63)
    row = pixels[..., 1].astype(int).clip(0, 47)
    hidden = on_wall & (view1.surface[row, col] == 1)  # wall points that view 1 sees the occluder at
    assert hidden.sum() > 20
    assert not valid[hidden].any()
    assert valid[on_wall & ~hidden & (pixels[..., 0] > 1) & (pixels[..., 0] < 63)].mean() > 0.95


def test_returned_homography_maps_view0_pixels_onto_their_warp():
    from pmatch_sfm.coordinates import normalized_to_pixels
    from pmatch_sfm.metrics import apply_homography
    from pmatch_sfm.synthetic.homography_pairs import sample_pair_and_homography
    photo = (np.random.default_rng(0).random((300, 400, 3)) * 255).astype(np.uint8)
    config = HomographyConfig(image_size=(48, 64))
    pair, homography = sample_pair_and_homography(photo, np.random.default_rng(1), config)
    target = normalized_to_pixels(pair["warp0to1"].double(), (48, 64)).reshape(-1, 2).numpy()
    xs, ys = np.meshgrid(np.arange(64) + 0.5, np.arange(48) + 0.5)
    mapped = apply_homography(homography, np.stack([xs.ravel(), ys.ravel()], 1))
    np.testing.assert_allclose(mapped, target, atol=1e-3)
