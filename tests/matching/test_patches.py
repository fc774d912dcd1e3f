"""Normalised correlation of matched patches under a known affine warp."""

import numpy as np
import pytest
import torch

from pmatch_sfm.coordinates import pixels_to_normalized
from pmatch_sfm.matching.patches import match_correlation, sample_at_pixels, standardize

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


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_sampling_split_over_threads_gives_the_samples_of_one_call(threads):
    channels = torch.rand(3, 40, 56, generator=torch.Generator().manual_seed(0))
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for count in (1, 2, 5, 301):
            points = torch.rand(count, 9, 2) * torch.tensor([60.0, 44.0]) - 2  # some beyond the border
            whole = torch.nn.functional.grid_sample(channels[None], pixels_to_normalized(points, (40, 56))[None],
                                                    mode="bilinear", padding_mode="border", align_corners=False)[0]
            assert torch.equal(sample_at_pixels(channels, points), whole)
    finally:
        torch.set_num_threads(previous)


def test_standardized_rows_agree_with_torch_std():
    values = torch.rand(500, 121, generator=torch.Generator().manual_seed(1))
    rows, deviation = standardize(values)
    torch.testing.assert_close(deviation, values.std(dim=1, keepdim=True), rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(rows, (values - values.mean(dim=1, keepdim=True)) / values.std(dim=1, keepdim=True),
                               rtol=1e-5, atol=1e-6)
