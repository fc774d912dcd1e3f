"""Regression guard on the shipped default weights: Middlebury motorcycle precision.

The thresholds sit just under what the shipped checkpoint measures with the benchmark's protocol
(``pmatch-sfm benchmark --suites real --methods pmatch``); a change in code or weights
that loses accuracy fails here. Raise them whenever better weights are shipped.
"""

from dataclasses import replace

import numpy as np
import pytest
import torch

from pmatch_sfm import PMatch
from pmatch_sfm.matching.dense import DenseMatchingConfig, sample_pair_matches
from pmatch_sfm.metrics import disparity_errors, precision_at

# small-v0.10 (step 13,950; working size 512, upsample pass 768) measures 78.3 % and 32.5 % as
# sampled, 79.3 % and 61.4 % after the sub-pixel refinement alone, 82.5 % and 66.5 % after the
# propagation and sub-pixel refinement, 91.0 % and 77.1 % with the selection too, the default
# (this module's own protocol).
MIN_PRECISION_3PX = 77.0
MIN_PRECISION_1PX = 31.0
MIN_REFINED_PRECISION_3PX = 78.0
MIN_REFINED_PRECISION_1PX = 60.0
MIN_PROPAGATED_PRECISION_3PX = 81.5
MIN_PROPAGATED_PRECISION_1PX = 65.0
MIN_DEFAULT_PRECISION_3PX = 90.0
MIN_DEFAULT_PRECISION_1PX = 75.0
MIN_MATCHES = 4000       # of 5,000 sampled (the rest have no ground-truth disparity or low certainty)
AS_SAMPLED = DenseMatchingConfig(propagation=None, subpixel=None, selection=None)


def _motorcycle_precision(model: PMatch, config: DenseMatchingConfig = AS_SAMPLED) -> tuple[dict[str, float], int]:
    """Precision within 1/3/5 px of 5,000 sampled motorcycle matches (matched, sampled and refined
    as ``config`` says, like the benchmark) and how many have a ground-truth disparity."""
    data = pytest.importorskip("skimage.data")
    left, right, disparity = data.stereo_motorcycle()
    with torch.inference_mode():
        result = model.match(left, right, working_size=config.working_size, upsample_size=config.upsample_size)
        matches = sample_pair_matches(result[0], left, right, config, seed=0)
    errors, valid = disparity_errors(disparity, matches.keypoints0.numpy().astype(np.float64),
                                     matches.keypoints1.numpy().astype(np.float64))
    return precision_at(errors[valid]), int(valid.sum())


def test_motorcycle_precision_of_the_shipped_weights():
    precision, valid = _motorcycle_precision(PMatch.from_pretrained().eval())
    assert valid >= MIN_MATCHES
    assert precision["@3px"] >= MIN_PRECISION_3PX
    assert precision["@1px"] >= MIN_PRECISION_1PX


def test_the_subpixel_refinement_alone_keeps_its_measured_precision():
    precision, valid = _motorcycle_precision(PMatch.from_pretrained().eval(),
                                             replace(DenseMatchingConfig(), propagation=None, selection=None))
    assert valid >= MIN_MATCHES
    assert precision["@3px"] >= MIN_REFINED_PRECISION_3PX
    assert precision["@1px"] >= MIN_REFINED_PRECISION_1PX


def test_propagation_and_refinement_without_selection_keep_their_measured_precision():
    precision, valid = _motorcycle_precision(PMatch.from_pretrained().eval(),
                                             replace(DenseMatchingConfig(), selection=None))
    assert valid >= MIN_MATCHES
    assert precision["@3px"] >= MIN_PROPAGATED_PRECISION_3PX
    assert precision["@1px"] >= MIN_PROPAGATED_PRECISION_1PX


def test_the_default_photometric_steps_keep_their_measured_precision():
    precision, valid = _motorcycle_precision(PMatch.from_pretrained().eval(), DenseMatchingConfig())
    assert valid >= MIN_MATCHES
    assert precision["@3px"] >= MIN_DEFAULT_PRECISION_3PX
    assert precision["@1px"] >= MIN_DEFAULT_PRECISION_1PX


def test_the_default_inference_settings_are_no_worse_than_the_training_resolution():
    """The shipped working size and upsample pass were chosen with ``python -m
    pipelines.benchmark_working_size``; they must not lose precision against plain matching at
    the resolution the weights were trained at."""
    model = PMatch.from_pretrained().eval()
    trained = max(model.metadata["train_config"]["homography"]["image_size"])
    plain = _motorcycle_precision(model, replace(AS_SAMPLED, working_size=trained, upsample_size=0))[0]["@3px"]
    assert _motorcycle_precision(model)[0]["@3px"] >= plain
