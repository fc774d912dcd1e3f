"""The pose suite's scoring (``pmatch_sfm.benchmarks.pose.pose_rows``) on matches of known precision."""

import numpy as np
import pytest

from pmatch_sfm.benchmarks.pose import pose_rows
from tests.two_view import K, project, random_points, y_rotation


class _KnownMatches:
    """Returns fixed matches per pair, looked up by the first image's value."""

    def __init__(self, name, matches):
        self.name, self.matches = name, matches

    def match(self, image0, image1):
        k0, k1 = self.matches[int(image0[0, 0, 0])]
        return k0, k1, np.ones(len(k0))


def test_pose_rows_score_exact_matches_and_count_a_pair_without_matches_as_zero():
    rng = np.random.default_rng(4)
    k, r, t = K, y_rotation(8), np.array([-1.0, 0.0, 0.1])
    points = random_points(rng)
    exact = (project(points), project(points @ r.T + t))
    noisy = (exact[0], exact[1] + rng.normal(0, 3.0, exact[1].shape))
    empty = (np.zeros((0, 2)), np.zeros((0, 2)))
    pairs = [(np.full((4, 4, 3), i, np.uint8), None, k, k, r, t) for i in range(3)]
    good, bad = pose_rows({"good": _KnownMatches("good", [exact, exact, empty]),
                           "bad": _KnownMatches("bad", [noisy, noisy, noisy])}, pairs)
    assert good["failures"] == 1 and good["sampson_median_px"] < 1e-6
    assert good["sampson_@1px"] == pytest.approx(100 * 2 / 3, abs=1e-3)
    assert good["auc@5"] > 60  # two exact poses of three
    assert bad["failures"] == 0 and bad["sampson_@1px"] < 40 and bad["sampson_median_px"] > 1
