"""Merged keypoints moved to agree with the pairs' local warps: known affine warps, bad inputs."""

import dataclasses

import h5py
import numpy as np
import pytest

from pmatch_sfm.matching.dense import read_matches
from pmatch_sfm.matching.h5 import stored_pairs, write_group
from pmatch_sfm.matching.types import PairMatches
from pmatch_sfm.sfm.keypoint_adjustment import AdjustmentConfig, WarpLinks, adjust_keypoints
from pmatch_sfm.sfm.pairs import exhaustive_pairs
from pmatch_sfm.sfm.reconstruct import ReconstructConfig, reconstruct
from pmatch_sfm.sfm.tracks import MergeConfig, merge_matches


def affine_map(matrix, shift):
    matrix, shift = np.asarray(matrix, np.float64), np.asarray(shift, np.float64)
    return matrix, lambda points: points @ matrix.T + shift


# Image A to B: 1.2x zoom with a shear; A to C: a small rotation and a 0.9x zoom. B to C follows.
J_AB, TO_B = affine_map([[1.2, 0.1], [0.0, 1.15]], [30.0, -10.0])
J_AC, TO_C = affine_map(0.9 * np.array([[np.cos(0.2), -np.sin(0.2)], [np.sin(0.2), np.cos(0.2)]]), [50.0, 40.0])
J_BC = J_AC @ np.linalg.inv(J_AB)


def to_c_from_b(points):
    return TO_C(np.linalg.solve(J_AB, (points - TO_B(np.zeros(2))).T).T)


def three_view_pairs(rng, jitter=0.8):
    """Pairs A-B, A-C, B-C that each observe the same 100 surface points, each pair a little apart.

    The points are 16 px apart, at centres of 4 px cells of A; every pair's matches are exact.
    """
    grid = np.stack(np.meshgrid(np.arange(10), np.arange(10)), -1).reshape(-1, 2)
    truth_a = 16.0 * grid + 42.0
    pairs = []
    for name0, name1, to_first, warp, jacobian in (("A", "B", lambda p: p, TO_B, J_AB),
                                                   ("A", "C", lambda p: p, TO_C, J_AC),
                                                   ("B", "C", TO_B, to_c_from_b, J_BC)):
        observed = to_first(truth_a + rng.uniform(-jitter, jitter, truth_a.shape))
        pairs.append(PairMatches(name0, name1, observed.astype(np.float32), warp(observed).astype(np.float32),
                                 np.ones(len(observed), np.float32),
                                 np.repeat(jacobian[None], len(observed), 0).astype(np.float32)))
    return pairs


def consistency_errors(merged):
    """Per pair, how far each matched keypoint of the second image is from the first's true match."""
    warps = {("A", "B"): TO_B, ("A", "C"): TO_C, ("B", "C"): to_c_from_b}
    errors = {}
    for pair, index in merged.matches.items():
        first = merged.keypoints[pair[0]][index[:, 0]].astype(np.float64)
        second = merged.keypoints[pair[1]][index[:, 1]].astype(np.float64)
        errors[pair] = np.linalg.norm(second - warps[pair](first), axis=1)
    return errors


def test_adjusted_keypoints_are_true_correspondences_in_every_pair():
    pairs = three_view_pairs(np.random.default_rng(0))
    plain = merge_matches(pairs, MergeConfig(cell_size=4, radius=4, adjustment=None))
    adjusted = merge_matches(pairs, MergeConfig(cell_size=4, radius=4))
    assert plain.matches.keys() == adjusted.matches.keys() == {("A", "B"), ("A", "C"), ("B", "C")}
    for pair in plain.matches:
        np.testing.assert_array_equal(plain.matches[pair], adjusted.matches[pair])  # only positions change
        assert len(plain.matches[pair]) >= 95
    before, after = consistency_errors(plain), consistency_errors(adjusted)
    for pair in before:
        assert np.median(before[pair]) > 0.3  # averaging three different surface points
        assert np.percentile(after[pair], 95) < 0.02  # the weak prior keeps about 1% of the disagreement
    for name in "ABC":  # each point slides only as far as it must
        shift = np.linalg.norm(adjusted.keypoints[name] - plain.keypoints[name], axis=1)
        assert shift.max() < 1.5


def test_a_wrong_match_does_not_drag_its_keypoints_far():
    rng = np.random.default_rng(1)
    pairs = three_view_pairs(rng)
    first = pairs[0]
    wrong = first.keypoints1.copy()
    wrong[0] += 1.5  # one match of A-B 1.5 px off; the other two pairs see that point right
    pairs[0] = dataclasses.replace(first, keypoints1=wrong)
    merged = merge_matches(pairs, MergeConfig(cell_size=4, radius=4))
    errors = consistency_errors(merged)
    assert np.median(errors[("A", "C")]) < 0.01 and np.median(errors[("B", "C")]) < 0.01
    assert np.sort(errors[("A", "B")])[-2] < 0.05  # only the wrong match's keypoints disagree


def test_keypoint_that_would_move_too_far_stays_where_merging_put_it():
    keypoints = np.array([[10.0, 10.0], [50.0, 50.0]])
    links = WarpLinks(np.array([0]), np.array([1]), np.array([[10.0, 10.0]]), np.array([[60.0, 50.0]]),
                      np.eye(2)[None], np.ones(1))  # the match says the two disagree by 10 px: each moves ~5
    np.testing.assert_allclose(adjust_keypoints(keypoints, links, AdjustmentConfig(max_shift=2.0)), keypoints)
    moved = adjust_keypoints(keypoints, links, AdjustmentConfig(max_shift=20.0))
    assert np.linalg.norm(moved[1] - moved[0] - [50.0, 40.0]) < 0.5


def test_solution_is_the_least_squares_optimum():
    """One round without reweighting equals a direct solve of the normal equations."""
    rng = np.random.default_rng(4)
    keypoints = rng.uniform(0, 50, (6, 2))
    source, target = np.array([0, 1, 2, 0, 3, 4, 1]), np.array([1, 2, 0, 3, 4, 5, 5])
    affine = np.eye(2) + rng.normal(0, 0.2, (7, 2, 2))
    source_points = keypoints[source] + rng.normal(0, 0.5, (7, 2))
    target_points = keypoints[target] + rng.normal(0, 0.5, (7, 2))
    weights = rng.uniform(0.5, 2.0, 7)
    links = WarpLinks(source, target, source_points, target_points, affine, weights)
    config = AdjustmentConfig(rounds=1, iterations=200, max_shift=100.0, prior_weight=0.05)
    got = adjust_keypoints(keypoints, links, config)

    # Residual m: s_target - J s_source + e with e the disagreement at zero shift; A s + e.
    design = np.zeros((14, 12))
    for m in range(7):
        design[2 * m:2 * m + 2, 2 * target[m]:2 * target[m] + 2] = np.eye(2)
        design[2 * m:2 * m + 2, 2 * source[m]:2 * source[m] + 2] = -affine[m]
    offsets = ((keypoints[target] - target_points)
               - np.einsum("mab,mb->ma", affine, keypoints[source] - source_points)).ravel()
    w = np.repeat(weights, 2)
    support = np.bincount(source, weights, 6) + np.bincount(target, weights, 6)
    normal = design.T @ (w[:, None] * design) + np.diag(np.repeat(0.05 * support, 2))
    shift = np.linalg.solve(normal, -design.T @ (w * offsets)).reshape(6, 2)
    np.testing.assert_allclose(got, keypoints + shift, atol=1e-4)


def test_consistent_links_no_links_and_no_pairs_move_nothing():
    identity = np.eye(2, dtype=np.float32)[None]
    consistent = PairMatches("A", "B", np.array([[10.25, 10.25]], np.float32), np.array([[20.25, 20.25]], np.float32),
                             np.ones(1, np.float32), identity)
    merged = merge_matches([consistent])
    np.testing.assert_array_equal(merged.keypoints["A"], [[10.25, 10.25]])
    np.testing.assert_array_equal(merged.keypoints["B"], [[20.25, 20.25]])
    assert merge_matches([]).keypoints == {}
    empty = WarpLinks(*(np.zeros((0,) + shape) for shape in ((), (), (2,), (2,), (2, 2), ())))
    np.testing.assert_array_equal(adjust_keypoints(np.ones((3, 2)), empty), np.ones((3, 2)))


def test_stored_affine_maps_of_the_wrong_shape_make_the_pair_invalid(tmp_path):
    path = tmp_path / "matches.h5"
    with h5py.File(path, "a") as f:
        points = np.zeros((4, 2), np.float32)
        write_group(f, "a.png", "b.png", points, points, np.ones(4), (8, 8), (8, 8), affine=np.zeros((4, 2, 2)))
        write_group(f, "a.png", "c.png", points, points, np.ones(4), (8, 8), (8, 8), affine=np.zeros((4, 2)))
    valid, invalid = stored_pairs(path)
    assert len(valid) == 1 and len(invalid) == 1


def test_pairs_without_affine_maps_keep_the_merged_positions():
    pairs = [dataclasses.replace(p, affine=None) for p in three_view_pairs(np.random.default_rng(2))]
    plain = merge_matches(pairs, MergeConfig(cell_size=4, radius=4, adjustment=None))
    adjusted = merge_matches(pairs, MergeConfig(cell_size=4, radius=4))
    for name in plain.keypoints:
        np.testing.assert_array_equal(plain.keypoints[name], adjusted.keypoints[name])


def test_affine_maps_of_the_wrong_shape_are_rejected():
    with pytest.raises(ValueError, match=r"affine maps \(3, 2\) do not match 3 scores"):
        PairMatches("A", "B", np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(3), np.zeros((3, 2)))


@pytest.mark.parametrize("field, value", [("prior_weight", 0.0), ("huber_px", -1.0), ("max_shift", 0.0),
                                          ("rounds", 0), ("iterations", 0)])
def test_invalid_settings_are_rejected(field, value):
    with pytest.raises(ValueError, match=f"AdjustmentConfig.{field} must be"):
        AdjustmentConfig(**{field: value})


def test_reconstruction_stores_the_affine_maps_and_adjusting_lowers_the_reprojection_error(scene_dir, tmp_path):
    image_dir, truth, oracle = scene_dir
    adjusted = reconstruct(image_dir, tmp_path / "out", ground_truth=truth, matcher=oracle)
    names = sorted(p.name for p in image_dir.iterdir())
    stored = read_matches(tmp_path / "out" / "matches.h5", exhaustive_pairs(names)[:2])
    expected = oracle(exhaustive_pairs(names)[:2])
    for got, want in zip(stored, expected, strict=True):
        np.testing.assert_array_equal(got.affine, want.affine)
    plain = reconstruct(image_dir, tmp_path / "out", ground_truth=truth, matcher=oracle,
                        config=dataclasses.replace(ReconstructConfig(), merge=MergeConfig(adjustment=None)))
    assert adjusted.registered_images == plain.registered_images == 6
    assert adjusted.total.mean_reprojection_error < 0.85 * plain.total.mean_reprojection_error
