"""Raw pair matches turned the other way round, and found either way round in a match file."""

import numpy as np

from pmatch_sfm.matching.h5 import find_pair, pair_key
from pmatch_sfm.matching.types import MAX_AFFINE_CONDITION, PairMatches


def test_reversing_swaps_keypoints_inverts_maps_and_twice_gives_the_pair_back():
    rng = np.random.default_rng(0)
    # A regular map, a singular one and one that collapses along y (a grazing view).
    affine = np.stack([np.array([[1.2, 0.1], [-0.2, 0.9]]), np.zeros((2, 2)),
                       np.diag([1.0, 1e-8])]).astype(np.float32)
    pair = PairMatches("a.jpg", "b.jpg", rng.random((3, 2), np.float32), rng.random((3, 2), np.float32),
                       np.ones(3, np.float32), affine)
    flipped = pair.reversed()
    assert (flipped.name0, flipped.name1) == ("b.jpg", "a.jpg")
    np.testing.assert_array_equal(flipped.keypoints0, pair.keypoints1)
    np.testing.assert_allclose(flipped.affine[0] @ affine[0], np.eye(2), atol=1e-6)
    assert np.isfinite(flipped.affine).all()
    # No inverted map grows beyond the bound: the collapsed direction is left out, not blown up.
    np.testing.assert_allclose(flipped.affine[2], np.diag([1.0, 0.0]), atol=1e-6)
    assert np.abs(flipped.affine).max() <= MAX_AFFINE_CONDITION
    back = flipped.reversed()
    np.testing.assert_array_equal(back.keypoints0, pair.keypoints0)
    np.testing.assert_allclose(back.affine[0], affine[0], atol=1e-5)


def test_a_pair_is_found_either_way_round_and_its_own_order_first():
    forward, backward = pair_key("a.jpg", "b.jpg"), pair_key("b.jpg", "a.jpg")
    assert find_pair("a.jpg", "b.jpg", {forward, backward}) == (forward, False)
    assert find_pair("b.jpg", "a.jpg", {forward}) == (forward, True)
    assert find_pair("a.jpg", "c.jpg", {forward, backward}) is None
