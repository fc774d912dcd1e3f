import numpy as np

from pmatch_sfm.metrics import homography_errors, precision_at


def test_perfect_matches_score_100_and_shifted_ones_0():
    rng = np.random.default_rng(0)
    h = np.array([[1.1, 0.02, 5.0], [0.01, 0.9, -3.0], [1e-4, 0.0, 1.0]])
    kpts0 = rng.uniform(0, 100, (50, 2))
    ph = np.c_[kpts0, np.ones(50)] @ h.T
    kpts1 = ph[:, :2] / ph[:, 2:]
    assert precision_at(homography_errors(h, kpts0, kpts1))["@1px"] == 100.0
    assert precision_at(homography_errors(h, kpts0, kpts1 + [4.0, 0.0])) == {"@1px": 0.0, "@3px": 0.0, "@5px": 100.0}
    assert precision_at(np.array([]))["@3px"] == 0.0
