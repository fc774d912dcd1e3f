"""Pair screening: epipolar consistency of low-resolution matches decides which pairs are matched."""

import numpy as np
import pytest

from pmatch_sfm.matching.screening import ScreeningConfig, dropped_reasons, judge, screen_pairs
from pmatch_sfm.matching.types import PairMatches


def projected_matches(count, rng, noise=0.5):
    """Matches of random 3-D points seen by two 640x480 cameras 0.5 apart, plus ``noise`` px."""
    points = rng.uniform([-2, -1.5, 4], [2, 1.5, 8], (count, 3))
    k = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    angle = np.deg2rad(8)
    rotation = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    second = points @ rotation.T + [-0.5, 0, 0]
    project = lambda p: (p @ k.T)[:, :2] / (p @ k.T)[:, 2:]  # noqa: E731
    return project(points) + rng.normal(0, noise, (count, 2)), project(second) + rng.normal(0, noise, (count, 2))


def pair(keypoints0, keypoints1):
    return PairMatches("a.jpg", "b.jpg", keypoints0.astype(np.float32), keypoints1.astype(np.float32),
                       np.ones(len(keypoints0), np.float32))


def test_matches_of_one_rigid_scene_keep_the_pair():
    k0, k1 = projected_matches(200, np.random.default_rng(0))
    result = judge(pair(k0, k1))
    assert result.kept and result.reason is None and result.inliers > 180


def test_random_matches_are_dropped_for_their_geometry():
    rng = np.random.default_rng(1)
    result = judge(pair(rng.uniform(0, [640, 480], (200, 2)), rng.uniform(0, [640, 480], (200, 2))))
    assert not result.kept and result.reason == "too few epipolar inliers"
    assert 0 < result.inliers < ScreeningConfig().min_inliers


def test_too_few_matches_are_dropped_without_trying():
    k0, k1 = projected_matches(20, np.random.default_rng(2))
    result = judge(pair(k0, k1))
    assert (result.kept, result.inliers, result.reason) == (False, 0, "too few confident matches")


def test_screen_pairs_judges_every_pair_in_order_and_counts_the_reasons():
    rng = np.random.default_rng(3)
    good, few = projected_matches(200, rng), projected_matches(10, rng)
    by_name = {("a", "b"): good, ("a", "c"): few, ("b", "c"): good}

    def matcher(pairs):
        return [PairMatches(a, b, *(k.astype(np.float32) for k in by_name[(a, b)]),
                            np.ones(len(by_name[(a, b)][0]), np.float32)) for a, b in pairs]
    results = screen_pairs(matcher, list(by_name), progress=False)
    assert [r.kept for r in results] == [True, False, True]
    assert dropped_reasons(results) == {"too few confident matches": 1}


@pytest.mark.parametrize("options, message", [({"min_inliers": 7}, "min_inliers"),
                                              ({"num_matches": 10}, "num_matches"),
                                              ({"ransac_threshold": 0}, "ransac_threshold")])
def test_bad_screening_settings_are_rejected(options, message):
    with pytest.raises(ValueError, match=message):
        ScreeningConfig(**options)
