"""The pose suite's scoring (``pipelines.benchmark.pose_rows``) on matches of known precision."""

import numpy as np
import pytest

from pipelines.benchmark import pose_rows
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


def test_pmatch_method_names_set_the_subpixel_refinement():
    from pipelines.methods import build_methods
    from pmatch_sfm.matching.subpixel import SubpixelConfig

    names = ["pmatch", "pmatch-subpixel:off", "pmatch-subpixel:5:0.7:0.8"]
    methods = build_methods(names)
    assert [m.name for m in methods.values()] == names
    assert [m.subpixel for m in methods.values()] == [SubpixelConfig(), None, SubpixelConfig(discard_below=0.8)]
    with pytest.raises(ValueError, match="pmatch-subpixel:wide"):
        build_methods(["pmatch-subpixel:wide"])


def test_pmatch_method_names_set_the_propagation():
    from pipelines.methods import build_methods
    from pmatch_sfm.matching.propagation import PropagationConfig
    from pmatch_sfm.matching.subpixel import SubpixelConfig

    names = ["pmatch-propagation:off", "pmatch-propagation:4,8:0.1:0.8-subpixel:off"]
    methods = list(build_methods(names).values())
    assert [m.name for m in methods] == names
    assert [(m.propagation, m.subpixel) for m in methods] == [
        (None, SubpixelConfig()), (PropagationConfig(distances=(4, 8), margin=0.1), None)]
    assert methods[1].matching_config().propagation == PropagationConfig(distances=(4, 8), margin=0.1)
    with pytest.raises(ValueError, match="pmatch-propagation:near"):
        build_methods(["pmatch-propagation:near"])


def test_pmatch_method_names_set_the_selection():
    from pipelines.methods import build_methods
    from pmatch_sfm.matching.selection import SelectionConfig

    names = ["pmatch-selection:off", "pmatch-subpixel:off-selection:3:8", "pmatch"]
    methods = list(build_methods(names).values())
    assert [m.name for m in methods] == names
    assert [m.matching_config().selection for m in methods] == [None, SelectionConfig(oversample=3.0, bins=8),
                                                                SelectionConfig()]
    with pytest.raises(ValueError, match="sets a step twice"):
        build_methods(["pmatch-selection:off-selection:2"])
