"""Raw pair matches turned the other way round."""

import numpy as np

from pmatch_sfm.matching.types import PairMatches


def test_reversing_swaps_keypoints_inverts_maps_and_twice_gives_the_pair_back():
    rng = np.random.default_rng(0)
    affine = np.stack([np.array([[1.2, 0.1], [-0.2, 0.9]]), np.zeros((2, 2))]).astype(np.float32)  # one singular
    pair = PairMatches("a.jpg", "b.jpg", rng.random((2, 2), np.float32), rng.random((2, 2), np.float32),
                       np.ones(2, np.float32), affine)
    flipped = pair.reversed()
    assert (flipped.name0, flipped.name1) == ("b.jpg", "a.jpg")
    np.testing.assert_array_equal(flipped.keypoints0, pair.keypoints1)
    np.testing.assert_allclose(flipped.affine[0] @ affine[0], np.eye(2), atol=1e-6)
    assert np.isfinite(flipped.affine).all()
    back = flipped.reversed()
    np.testing.assert_array_equal(back.keypoints0, pair.keypoints0)
    np.testing.assert_allclose(back.affine, affine, atol=1e-5)
