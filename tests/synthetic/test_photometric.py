"""Photometric changes of a training pair: grey pairs by chance, other configs' pairs unchanged."""

from __future__ import annotations

import numpy as np

from pmatch_sfm.synthetic.homography_pairs import HomographyConfig, sample_pair
from pmatch_sfm.synthetic.photometric import PhotometricConfig, augment, augment_pair

from ..conftest import textured_image


def is_grey(view: np.ndarray) -> bool:
    return bool((view.max(axis=2) - view.min(axis=2) <= 1).all())


def test_both_views_turn_grey_together_with_the_pair_probability():
    views = [textured_image(40, 56, seed=1), textured_image(40, 56, seed=2)]
    always = PhotometricConfig(grayscale_probability=0, pair_grayscale_probability=1.0)
    never = PhotometricConfig(grayscale_probability=0)
    assert all(is_grey(v) for v in augment_pair(views, np.random.default_rng(0), always))
    assert not any(is_grey(v) for v in augment_pair(views, np.random.default_rng(0), never))
    half = PhotometricConfig(grayscale_probability=0, pair_grayscale_probability=0.5)
    outcomes = [[is_grey(v) for v in augment_pair(views, np.random.default_rng(seed), half)] for seed in range(40)]
    assert all(a == b for a, b in outcomes)  # a pair is grey as a whole or not at all
    assert 8 < sum(a for a, _ in outcomes) < 32


def test_without_the_pair_probability_the_views_are_those_of_augment():
    views = [textured_image(40, 56, seed=3), textured_image(40, 56, seed=4)]
    config = PhotometricConfig()
    rng = np.random.default_rng(7)
    expected = [augment(view, rng, config) for view in views]
    for got, want in zip(augment_pair(views, np.random.default_rng(7), config), expected, strict=True):
        np.testing.assert_array_equal(got, want)


def test_homography_pairs_can_be_grey_pairs():
    photo = textured_image(300, 400, seed=5)
    config = HomographyConfig(image_size=(64, 80))
    pair = sample_pair(photo, np.random.default_rng(0), config, PhotometricConfig(pair_grayscale_probability=1.0))
    for key in ("image0", "image1"):
        image = pair[key].numpy()
        assert np.abs(image - image.mean(axis=0, keepdims=True)).max() < 1e-2
