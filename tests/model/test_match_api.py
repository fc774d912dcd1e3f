"""The inference API: inputs, coordinate conventions, sampling, errors."""

import dataclasses
import functools

import numpy as np
import pytest
import torch

from pmatch_sfm.coordinates import normalized_grid, normalized_to_pixels, pixels_to_normalized
from pmatch_sfm.model.pmatch import DenseDirection, PMatchOutput
from pmatch_sfm.model.result import MatchResult
from pmatch_sfm.model.sampling import cycle_errors, sample_matches

SIZE0, SIZE1 = (300, 420), (240, 360)  # original (H, W) of images 0 and 1
H01 = np.array([[0.8, 0.05, 10.0], [-0.04, 0.75, 5.0], [1e-4, -2e-4, 1.0]])


def apply_h(h: np.ndarray, points: torch.Tensor) -> torch.Tensor:
    ph = torch.cat([points, torch.ones_like(points[..., :1])], -1).double() @ torch.from_numpy(h).T
    return (ph[..., :2] / ph[..., 2:]).float()


def oracle_forward(h01: np.ndarray):
    """A stand-in for PMatch.forward: the exact homography warp at stride 1, certain everywhere."""
    def direction(source: torch.Tensor, src_size, dst_size, h) -> DenseDirection:
        b, _, hh, ww = source.shape
        pixels = normalized_to_pixels(normalized_grid(hh, ww), src_size)
        warp = pixels_to_normalized(apply_h(h, pixels), dst_size).permute(2, 0, 1)
        warp = warp.unsqueeze(0).expand(b, -1, -1, -1)
        logits = torch.full((b, 1, hh, ww), 10.0)
        return DenseDirection({1: warp}, {1: logits, 8: logits[..., ::8, ::8]})

    def forward(image0, image1, symmetric=False):
        fwd = direction(image0, SIZE0, SIZE1, h01)
        bwd = direction(image1, SIZE1, SIZE0, np.linalg.inv(h01)) if symmetric else None
        return PMatchOutput(fwd, bwd, torch.zeros(1))

    return forward


@pytest.fixture
def oracle_model(small_model, monkeypatch):
    monkeypatch.setattr(small_model, "forward", oracle_forward(H01))
    return small_model


def test_dense_pixels_follow_the_homography_in_original_images(oracle_model):
    image0, image1 = np.zeros((*SIZE0, 3), np.uint8), np.zeros((*SIZE1, 3), np.uint8)
    result = oracle_model.match(image0, image1, working_size=160)
    assert result.warp0to1.shape == (1, 112, 160, 2)  # aspect ratio kept, multiples of 8
    assert result.warp1to0.shape == (1, 104, 160, 2)
    source, target = result.pixels("0to1")
    # Working pixel centres map to original pixel centres: (j + 0.5) * W / w.
    assert source[0, 0].tolist() == pytest.approx([0.5 * 420 / 160, 0.5 * 300 / 112], abs=1e-4)
    torch.testing.assert_close(target[0], apply_h(H01, source), atol=1e-3, rtol=0)
    source1, target1 = result.pixels("1to0")
    torch.testing.assert_close(target1[0], apply_h(np.linalg.inv(H01), source1), atol=1e-3, rtol=0)


def test_sampled_matches_are_consistent_with_the_homography(oracle_model):
    result = oracle_model.match(np.zeros((*SIZE0, 3), np.uint8), np.zeros((*SIZE1, 3), np.uint8),
                                working_size=160)
    matches = oracle_model.sample(result, 500, seed=3)
    assert len(matches) == 500
    torch.testing.assert_close(apply_h(H01, matches.keypoints0), matches.keypoints1, atol=1e-3, rtol=0)


def test_certainty_is_zero_where_the_warp_leaves_the_image(small_model, monkeypatch):
    shift_out = np.array([[1.0, 0, 300.0], [0, 1.0, 0], [0, 0, 1.0]])  # x + 300 leaves image 1
    monkeypatch.setattr(small_model, "forward", oracle_forward(shift_out))
    result = small_model.match(np.zeros((*SIZE0, 3), np.uint8), np.zeros((*SIZE1, 3), np.uint8),
                               working_size=160)
    source, target = result.pixels("0to1")
    x, y = target[0, ..., 0], target[0, ..., 1]
    outside = (x > SIZE1[1] + 0.01) | (y > SIZE1[0] + 0.01)
    inside = (x < SIZE1[1] - 0.01) & (y < SIZE1[0] - 0.01)
    assert outside.any() and inside.any()
    assert torch.all(result.certainty0to1[0][outside] == 0)
    assert torch.all(result.certainty0to1[0][inside] > 0.99)


def test_match_accepts_paths_arrays_and_tensors_of_any_layout(small_model, image_pair, tmp_path):
    import cv2

    rgb0, rgb1 = image_pair
    path = tmp_path / "a.png"
    cv2.imwrite(str(path), rgb0[..., ::-1])
    inputs = [
        (path, rgb1),
        (rgb0[..., 0], np.dstack([rgb1, np.full(rgb1.shape[:2], 255, np.uint8)])),  # gray, RGBA
        (rgb0.astype(np.float32) / 255, torch.from_numpy(rgb1).permute(2, 0, 1)),
        (torch.from_numpy(rgb0[..., 0]).float() / 255, rgb1.astype(np.uint16) * 257),
    ]
    reference = small_model.match(rgb0, rgb1, working_size=128)
    for image0, image1 in inputs:
        result = small_model.match(image0, image1, working_size=128)
        assert result.warp0to1.shape == reference.warp0to1.shape
        assert result.size0 == (96, 128) and result.size1 == (80, 120)
    same = small_model.match(path, torch.from_numpy(rgb1).permute(2, 0, 1), working_size=128)
    torch.testing.assert_close(same.warp0to1, reference.warp0to1)


def test_batches_of_pairs_and_single_direction(small_model, image_pair):
    rgb0, rgb1 = image_pair
    batch = small_model.match([rgb0, rgb0], [rgb1, rgb1[::-1].copy()], symmetric=False, working_size=128)
    assert batch.batch_size == 2 and batch.warp1to0 is None
    single = small_model.match(rgb0, rgb1, symmetric=False, working_size=128)
    torch.testing.assert_close(batch[0].warp0to1, single.warp0to1, atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="not symmetric"):
        batch.pixels("1to0")
    with pytest.raises(ValueError, match="single pair"):
        small_model.sample(batch, 10)


def test_upsample_pass_returns_the_larger_grid(small_model, image_pair):
    result = small_model.match(*image_pair, working_size=64, upsample_size=128)
    assert result.warp0to1.shape == (1, 96, 128, 2)
    assert result.warp1to0.shape == (1, 88, 128, 2)


def test_the_configured_upsample_pass_runs_only_above_the_working_size(small_model, image_pair, monkeypatch):
    monkeypatch.setattr(small_model, "config", dataclasses.replace(small_model.config, upsample_size=128))
    assert small_model.match(*image_pair, working_size=64).warp0to1.shape == (1, 96, 128, 2)
    assert small_model.match(*image_pair, working_size=64, upsample_size=0).warp0to1.shape == (1, 48, 64, 2)
    assert small_model.match(*image_pair, working_size=160).warp0to1.shape == (1, 120, 160, 2)
    with pytest.raises(ValueError, match="0 for no pass"):
        small_model.match(*image_pair, working_size=64, upsample_size=-128)


def test_sampling_is_deterministic_thresholded_and_bounded(small_model, image_pair):
    result = small_model.match(*image_pair, working_size=128)
    # Random weights: their two directions disagree, so the forward-backward check would leave few candidates.
    sample = functools.partial(small_model.sample, max_cycle_error=None)
    a = sample(result, 300, seed=1, threshold=0.0)
    b = sample(result, 300, seed=1, threshold=0.0)
    c = sample(result, 300, seed=2, threshold=0.0)
    assert torch.equal(a.keypoints0, b.keypoints0) and torch.equal(a.scores, b.scores)
    assert not torch.equal(a.keypoints0, c.keypoints0)
    high = float(result.certainty0to1.median())
    assert torch.all(sample(result, 300, threshold=high).scores >= high)
    everything = sample(result, 10**7, threshold=0.0)
    assert len(everything) == 96 * 128 + 88 * 128  # both directions, every working pixel
    assert torch.all(everything.keypoints0 >= 0) and torch.all(everything.keypoints0[:, 0] <= 128)


def test_consistent_warps_have_no_cycle_error(oracle_model):
    result = oracle_model.match(np.zeros((*SIZE0, 3), np.uint8), np.zeros((*SIZE1, 3), np.uint8),
                                working_size=160)
    errors0, errors1 = cycle_errors(result)
    assert errors0.shape == (1, 112, 160) and errors1.shape == (1, 104, 160)
    # Inside the overlap, up to the bilinear interpolation of the inverse homography's warp, and
    # under a pixel where a match falls between image 1's last pixel centre and its edge.
    for errors, certainty in ((errors0, result.certainty0to1), (errors1, result.certainty1to0)):
        inside = errors[certainty > 0]
        assert inside.quantile(0.99) < 0.05 and inside.max() < 1.0
    assert len(oracle_model.sample(result, 10**6, threshold=0.0)) == len(
        oracle_model.sample(result, 10**6, threshold=0.0, max_cycle_error=None))


def test_sampling_drops_matches_that_the_other_direction_contradicts():
    h, w = 40, 60
    identity = normalized_grid(h, w)[None]
    backward = identity.clone()
    backward[:, 10:20, 20:30, 0] += 2 * 5.0 / w  # image 1 -> 0 is 5 px off in this patch
    ones = torch.ones(1, h, w)
    result = MatchResult(identity, ones, backward, ones, (h, w), (h, w))
    errors0, errors1 = cycle_errors(result)
    torch.testing.assert_close(errors1[0, 10:20, 20:30], torch.full((10, 10), 5.0), atol=1e-4, rtol=0)
    assert errors1[0, :10].max() < 1e-4 and errors0[0, 12:18, 22:28].min() > 4.9
    checked = sample_matches(result, 10**6, max_cycle_error=2.0)
    unchecked = sample_matches(result, 10**6, max_cycle_error=None)
    assert len(unchecked) == 2 * h * w
    in_patch = ((checked.keypoints1[:, 0] > 20) & (checked.keypoints1[:, 0] < 30)
                & (checked.keypoints1[:, 1] > 10) & (checked.keypoints1[:, 1] < 20))
    assert not in_patch.any() and len(checked) >= 2 * h * w - 2 * 12 * 12
    with pytest.raises(ValueError, match="positive or None"):
        sample_matches(result, 10, max_cycle_error=0.0)
    with pytest.raises(ValueError, match="symmetric"):
        cycle_errors(MatchResult(identity, ones, None, None, (h, w), (h, w)))


def test_a_point_crossing_the_threshold_changes_no_other_sampled_match():
    generator = torch.Generator().manual_seed(0)
    h, w = 40, 60
    warp = normalized_grid(h, w)[None]
    certainty = torch.rand(1, h, w, generator=generator)
    result = MatchResult(warp, certainty, None, None, (h, w), (h, w))
    before = sample_matches(result, 500, threshold=0.05, balanced=False, seed=3)
    crossing = certainty.clone()
    crossing[0, 2, 3] = 0.0 if certainty[0, 2, 3] >= 0.05 else 0.5  # the first rows: most draws come after it
    after = sample_matches(dataclasses.replace(result, certainty0to1=crossing), 500, threshold=0.05,
                           balanced=False, seed=3)
    kept = {tuple(p) for p in before.keypoints0.tolist()} & {tuple(p) for p in after.keypoints0.tolist()}
    assert len(kept) >= 499


def test_balanced_sampling_spreads_over_the_image(oracle_model):
    """Certainty is uniform, so balanced sampling must cover the image about evenly."""
    result = oracle_model.match(np.zeros((*SIZE0, 3), np.uint8), np.zeros((*SIZE1, 3), np.uint8),
                                working_size=160, symmetric=False)
    kpts = oracle_model.sample(result, 4000, seed=0).keypoints0
    hist = np.histogram2d(kpts[:, 0].numpy(), kpts[:, 1].numpy(), bins=4,
                          range=[[0, SIZE0[1]], [0, SIZE0[0]]])[0]
    assert hist.min() > 0.6 * hist.mean()


@pytest.mark.parametrize(
    ("image", "error", "message"),
    [
        ("missing.png", FileNotFoundError, "not found"),
        (np.zeros((1, 1, 3), np.uint8), ValueError, "1x1 pixels"),
        (np.zeros((32, 32, 3), bool), TypeError, "dtype"),
        (torch.zeros(32, 32, dtype=torch.int64), TypeError, "dtype"),
        (np.full((32, 32, 3), 2.0, np.float32), ValueError, r"\[0, 1\]"),
        (np.zeros((32, 32, 2), np.uint8), ValueError, "shape"),
        (42, TypeError, "unsupported image type"),
    ],
)
def test_bad_inputs_raise_clear_errors(small_model, tmp_path, image, error, message):
    if isinstance(image, str):
        image = tmp_path / image
    with pytest.raises(error, match=message):
        small_model.match(image, np.zeros((32, 32, 3), np.uint8))


def test_corrupt_file_and_mismatched_batches(small_model, tmp_path, image_pair):
    corrupt = tmp_path / "corrupt.jpg"
    corrupt.write_bytes(b"\xff\xd8 definitely not a jpeg")
    with pytest.raises(ValueError, match="could not decode"):
        small_model.match(corrupt, image_pair[1])
    with pytest.raises(ValueError, match="2 image0 but 1 image1"):
        small_model.match([image_pair[0], image_pair[0]], image_pair[1])
    with pytest.raises(ValueError, match="share one size"):
        small_model.match([image_pair[0], image_pair[1]], [image_pair[1], image_pair[1]])


def test_more_input_checks(small_model, image_pair, tmp_path):
    import cv2

    with pytest.raises(ValueError, match="at least 16"):
        small_model.match(*image_pair, working_size=0)
    result = small_model.match([image_pair[0]] * 2, [image_pair[1]] * 2, working_size=64)
    torch.testing.assert_close(result[-1].warp0to1, result[1].warp0to1)
    with pytest.raises(IndexError):
        result[2]
    cv2.imwrite(str(tmp_path / "grey16.png"), image_pair[0][..., 0].astype(np.uint16) * 257)
    assert small_model.match(tmp_path / "grey16.png", image_pair[1], working_size=64).size0 == (96, 128)


def test_sampling_never_returns_matches_that_leave_the_image(small_model, monkeypatch):
    shift_out = np.array([[1.0, 0, 300.0], [0, 1.0, 0], [0, 0, 1.0]])
    monkeypatch.setattr(small_model, "forward", oracle_forward(shift_out))
    result = small_model.match(np.zeros((*SIZE0, 3), np.uint8), np.zeros((*SIZE1, 3), np.uint8),
                               working_size=160, symmetric=False)
    matches = small_model.sample(result, 10**6, threshold=0.0)
    assert len(matches) > 0 and torch.all(matches.keypoints1[:, 0] <= SIZE1[1] + 1e-3)
    assert torch.all(matches.scores > 0)
