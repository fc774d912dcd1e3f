"""Regression guard on the shipped default weights: Middlebury motorcycle precision.

The thresholds sit just under what the shipped checkpoint measures with the benchmark's protocol
(``python -m pipelines.benchmark --suites real --methods pmatch``); a change in code or weights
that loses accuracy fails here. Raise them whenever better weights are shipped.
"""

import numpy as np
import pytest
import torch

from pmatch_sfm import PMatch
from pmatch_sfm.metrics import disparity_errors, precision_at

MIN_PRECISION_3PX = 47.0  # shipped small-v0.6 (step 6,250, working size 320) measures 49.4 % (benchmark, real suite)
MIN_MATCHES = 4000       # of 5,000 sampled (the rest have no ground-truth disparity or low certainty)


def test_motorcycle_precision_of_the_shipped_weights():
    data = pytest.importorskip("skimage.data")
    left, right, disparity = data.stereo_motorcycle()
    model = PMatch.from_pretrained().eval()
    with torch.inference_mode():
        matches = model.sample(model.match(left, right), 5000, threshold=0.05)
    errors, valid = disparity_errors(disparity, matches.keypoints0.numpy().astype(np.float64),
                                     matches.keypoints1.numpy().astype(np.float64))
    assert valid.sum() >= MIN_MATCHES
    assert precision_at(errors[valid])["@3px"] >= MIN_PRECISION_3PX


def test_the_shipped_weights_match_at_the_resolution_they_were_trained_at():
    """Run at twice its training long side the model loses most of its accuracy
    (``python -m pipelines.benchmark_working_size``): the default must be the training one."""
    model = PMatch.from_pretrained()
    assert model.config.working_size == max(model.metadata["train_config"]["homography"]["image_size"])
