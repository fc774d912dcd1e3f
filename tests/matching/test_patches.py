"""Normalised correlation of matched patches under a known affine warp."""

import numpy as np
import torch

from pmatch_sfm.matching.patches import match_correlation

from .test_subpixel import SIZE0, A, interior_points, smooth_texture, truth, warp_image


def test_true_matches_correlate_near_one_through_their_affine_map_and_less_without_it():
    image0 = smooth_texture(SIZE0, seed=8)
    image1 = warp_image(image0)
    points0 = interior_points(100)
    keypoints0, keypoints1 = torch.from_numpy(points0).float(), torch.from_numpy(truth(points0)).float()
    true_map = torch.from_numpy(A).float().expand(len(points0), 2, 2)
    right = match_correlation(image0, image1, keypoints0, keypoints1, true_map)
    plain = match_correlation(image0, image1, keypoints0, keypoints1, torch.eye(2).expand(len(points0), 2, 2))
    shifted = match_correlation(image0, image1, keypoints0, keypoints1 + 6, true_map)
    inverted = match_correlation(image0, 255 - image1, keypoints0, keypoints1, true_map)
    assert right.shape == (len(points0),) and float(right.min()) > 0.97
    assert float(plain.median()) < float(right.median()) - 0.05
    assert float(shifted.median()) < 0.5
    torch.testing.assert_close(inverted, -right, atol=1e-4, rtol=0)


def test_texture_less_patches_correlate_zero():
    flat = np.full((*SIZE0, 3), 90, np.uint8)
    points = torch.tensor([[50.5, 60.5], [100.5, 80.5]])
    torch.testing.assert_close(match_correlation(flat, flat, points, points, torch.eye(2).expand(2, 2, 2)),
                               torch.zeros(2), atol=0.01, rtol=0)
