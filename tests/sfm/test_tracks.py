import numpy as np
import pytest

from pmatch_sfm.matching.types import PairMatches
from pmatch_sfm.sfm.tracks import MergeConfig, cluster_observations, merge_matches, one_to_one


def pair(a, b, k0, k1, s=None):
    k0, k1 = np.asarray(k0, np.float32), np.asarray(k1, np.float32)
    return PairMatches(a, b, k0, k1, np.ones(len(k0), np.float32) if s is None else np.asarray(s, np.float32))


def test_observations_of_one_point_merge_at_their_weighted_average():
    # Image A sees one point in two pairs, 0.4 px apart; scores 1 and 3.
    merged = merge_matches([pair("A", "B", [[10.1, 10.1]], [[50.0, 50.0]], [1.0]),
                            pair("A", "C", [[10.5, 10.1]], [[70.0, 70.0]], [3.0])], MergeConfig(cell_size=2, radius=2))
    np.testing.assert_allclose(merged.keypoints["A"], [[10.4, 10.1]], atol=1e-5)
    np.testing.assert_allclose(merged.scores["A"], [4.0])
    assert merged.matches[("A", "B")].tolist() == [[0, 0]]
    assert merged.matches[("A", "C")].tolist() == [[0, 0]]  # one track A-B-C through keypoint 0 of A


def test_points_in_different_cells_stay_apart():
    merged = merge_matches([pair("A", "B", [[1.0, 1.0], [9.0, 9.0]], [[5.0, 5.0], [20.0, 20.0]])],
                           MergeConfig(cell_size=4, radius=4))
    assert len(merged.keypoints["A"]) == 2 and len(merged.keypoints["B"]) == 2
    assert len(merged.matches[("A", "B")]) == 2


def test_observation_far_from_its_cells_average_is_dropped():
    points = np.array([[0.1, 0.1], [0.2, 0.2], [3.9, 3.9]])
    kpts, _, assignment = cluster_observations(points, np.array([10.0, 10.0, 0.1]), MergeConfig(cell_size=4, radius=1))
    assert len(kpts) == 1
    assert assignment.tolist() == [0, 0, -1]


def test_observation_goes_to_the_nearer_keypoint_of_a_neighbouring_cell():
    points = np.array([[3.9, 1.0], [4.1, 1.0], [4.2, 1.0], [7.9, 1.0]])
    config = MergeConfig(cell_size=4, radius=4)
    kpts, _, assignment = cluster_observations(points, np.array([5.0, 1.0, 1.0, 1.0]), config)
    # Cell 0 keeps its point at 3.9; cell 1 averages (4.1 + 4.2 + 7.9) / 3 = 5.4: 4.1 and 4.2 are nearer 3.9.
    np.testing.assert_allclose(kpts[:, 0], [3.9, 5.4], atol=1e-5)
    assert assignment.tolist() == [0, 0, 0, 1]


def test_cap_keeps_the_strongest_keypoints():
    points = np.array([[1.0, 1.0], [11.0, 1.0], [21.0, 1.0]])
    kpts, weights, assignment = cluster_observations(points, np.array([1.0, 3.0, 2.0]),
                                                     MergeConfig(cell_size=2, radius=2, max_keypoints=2))
    np.testing.assert_allclose(kpts[:, 0], [11.0, 21.0])
    assert assignment.tolist() == [-1, 0, 1]


def test_one_to_one_fuses_duplicates_then_keeps_best():
    index0 = np.array([0, 0, 1, 2, 2])
    index1 = np.array([5, 5, 5, 6, 7])
    matches, scores = one_to_one(index0, index1, np.array([0.3, 0.3, 0.5, 0.9, 0.8]))
    # (0,5) fused to 0.6 beats (1,5) 0.5; keypoint 2 keeps its better match (2,6).
    assert sorted(map(tuple, matches.tolist())) == [(0, 5), (2, 6)]
    assert sorted(scores.tolist()) == pytest.approx([0.6, 0.9])


def test_one_to_one_is_the_greedy_assignment():
    # (0,0) 10 beats (1,0) 9 for keypoint 0 of image 1; keypoint 1 of image 0 then keeps (1,1) 8.
    matches, scores = one_to_one(np.array([0, 1, 1]), np.array([0, 0, 1]), np.array([10.0, 9.0, 8.0]))
    assert matches.tolist() == [[0, 0], [1, 1]] and scores.tolist() == [10.0, 8.0]
    rng = np.random.default_rng(0)
    index0, index1, weights = rng.integers(0, 30, 400), rng.integers(0, 30, 400), rng.random(400)
    matches, _ = one_to_one(index0, index1, weights)
    assert len(set(matches[:, 0])) == len(matches) == len(set(matches[:, 1]))
    # Reference: the plain greedy loop over fused matches.
    fused = {}
    for a, b, w in zip(index0, index1, weights, strict=True):
        fused[(a, b)] = fused.get((a, b), 0.0) + w
    taken0, taken1, greedy = set(), set(), set()
    for (a, b), _ in sorted(fused.items(), key=lambda item: -item[1]):
        if a not in taken0 and b not in taken1:
            greedy.add((a, b))
            taken0.add(a)
            taken1.add(b)
    assert set(map(tuple, matches.tolist())) == greedy


def test_pair_given_twice_is_an_error():
    with pytest.raises(ValueError, match="given twice"):
        merge_matches([pair("A", "B", [[1, 1]], [[2, 2]]), pair("B", "A", [[2, 2]], [[1, 1]])])


def test_inconsistent_arrays_are_rejected():
    with pytest.raises(ValueError, match="do not match"):
        PairMatches("A", "B", np.zeros((3, 2)), np.zeros((2, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="cell_size"):
        MergeConfig(cell_size=0)
