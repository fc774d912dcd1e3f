"""Normalised correlation of matched patches under a known affine warp."""

import numpy as np
import pytest
import torch

from pmatch_sfm.coordinates import pixels_to_normalized
from pmatch_sfm.matching.patches import (
    CHUNK_ROWS,
    match_correlation,
    patch_correlation,
    row_chunks,
    sample_at_pixels,
    square_offsets,
    standardize,
    template_products,
)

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


def test_template_products_are_the_mean_products_of_standardised_rows():
    generator = torch.Generator().manual_seed(4)
    values = 0.9 + 0.01 * torch.rand(300, 121, generator=generator)  # bright, low contrast
    templates, _ = standardize(torch.randn(300, 121, generator=generator))
    expected = (standardize(values)[0] * templates).mean(dim=1)
    torch.testing.assert_close(template_products(values, templates), expected, rtol=1e-4, atol=1e-6)
    flat = template_products(torch.full((2, 121), 0.5), templates[:2])
    assert torch.equal(flat, torch.zeros(2))


@pytest.mark.parametrize(("radius", "step", "side"), [(5, 1, 11), (5, 2, 6), (5, 3, 4), (4, 2, 5)])
def test_sparse_patches_are_evenly_spaced_and_centred(radius, step, side):
    offsets = square_offsets(radius, step)
    columns = offsets[:side, 0]
    assert offsets.shape == (side * side, 2)
    torch.testing.assert_close(columns.diff(), torch.full((side - 1,), float(step)))
    torch.testing.assert_close(offsets.mean(dim=0), torch.zeros(2))
    assert float(offsets.abs().max()) <= radius


def test_row_chunks_cover_every_row_once():
    assert [(c.start, c.stop) for c in row_chunks(10, 4)] == [(0, 4), (4, 8), (8, 10)]
    assert list(row_chunks(0, 4)) == []


def test_patch_correlation_in_chunks_is_the_correlation_of_all_patches_at_once():
    image1 = torch.from_numpy(smooth_texture(SIZE0, seed=5)[..., 0] / 255.0).float()[None]
    generator = torch.Generator().manual_seed(0)
    count = CHUNK_ROWS + 123
    centres = torch.rand(count, 2, generator=generator) * torch.tensor([SIZE0[1], SIZE0[0]])
    affine = torch.eye(2) + 0.1 * torch.randn(count, 2, 2, generator=generator)
    offsets = square_offsets(5)
    templates, _ = standardize(torch.randn(count, len(offsets), generator=generator))
    points = centres[:, None] + torch.einsum("nij,pj->npi", affine, offsets)
    values, _ = standardize(sample_at_pixels(image1, points)[0])
    expected = (values * templates).mean(dim=1)
    torch.testing.assert_close(patch_correlation(image1, templates, centres, affine, offsets), expected,
                               atol=1e-5, rtol=0)


def test_no_points_give_no_samples():
    channels = torch.rand(4, 10, 12)
    assert sample_at_pixels(channels, torch.zeros(0, 1, 2)).shape == (4, 0, 1)
    assert sample_at_pixels(channels, torch.zeros(0, 9, 2)).shape == (4, 0, 9)
