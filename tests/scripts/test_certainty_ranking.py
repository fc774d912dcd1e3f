"""The ranking metrics of the certainty-ranking benchmark."""

import numpy as np
import pytest

from pmatch_sfm.benchmarks.real import DEPTH_EDGE_BAND_PX
from scripts.experiments.certainty_ranking import auroc, by_region, ranking


def test_auroc_of_a_perfect_a_reversed_and_a_constant_score():
    correct = np.array([True, True, False, False, True])
    score = np.array([0.9, 0.8, 0.1, 0.2, 0.7])
    assert auroc(correct, score) == 1.0 and auroc(correct, -score) == 0.0
    assert auroc(correct, np.ones(5)) == 0.5
    assert np.isnan(auroc(np.ones(3, bool), np.arange(3.0)))


def test_regions_split_by_distance_to_depth_edges_and_top_shares_take_the_highest_scores():
    rng = np.random.default_rng(0)
    edges = np.r_[np.full(100, DEPTH_EDGE_BAND_PX / 2), np.full(300, 2 * DEPTH_EDGE_BAND_PX)]
    correct = np.r_[np.arange(100) < 40, np.arange(300) < 270]
    score = np.where(correct, 1.0, 0.0) + rng.uniform(0, 0.5, 400)  # every correct one ranks above
    rows = by_region(correct, score, edges)
    assert (rows["near edges"]["pixels"], rows["off edges"]["pixels"], rows["all"]["pixels"]) == (100, 300, 400)
    assert rows["near edges"]["precision"] == pytest.approx(40.0)
    assert rows["off edges"]["precision"] == pytest.approx(90.0)
    assert rows["near edges"]["top25"] == 100.0 and rows["near edges"]["auroc"] == 1.0
    assert ranking(np.zeros(0, bool), np.zeros(0))["pixels"] == 0
