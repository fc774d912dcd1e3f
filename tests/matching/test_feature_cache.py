"""Per-image encoder pyramids reused across pairs: same matches, fewer encoder passes, bounded memory."""

from __future__ import annotations

import itertools
from collections import OrderedDict
from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from pmatch_sfm.matching.dense import DenseMatchingConfig, PMatchPairMatcher
from pmatch_sfm.matching.feature_cache import FeatureCache, cache_friendly_order, pyramid_bytes

from ..conftest import textured_image

MB = 2**20


def pyramid(megabytes: float) -> dict[int, torch.Tensor]:
    return {1: torch.zeros(int(megabytes * MB) // 4)}


def test_the_least_recently_used_pyramids_leave_when_the_budget_is_full():
    cache = FeatureCache(3 * MB)
    computed = []

    def compute(name):
        computed.append(name)
        return pyramid(1)
    for name in ["a", "b", "c", "a", "d", "b", "a"]:
        cache.get(name, lambda name=name: compute(name))
    # d pushes out b (a was used again); b then pushes out c.
    assert computed == ["a", "b", "c", "d", "b"]
    assert (cache.hits, cache.misses, len(cache), cache.nbytes) == (2, 5, 3, 3 * MB)


def test_a_pyramid_larger_than_the_budget_is_returned_but_not_kept():
    cache = FeatureCache(MB)
    big = pyramid(2)
    assert cache.get("big", lambda: big) is big
    assert len(cache) == 0 and cache.nbytes == 0
    off = FeatureCache(0)
    off.get("x", lambda: pyramid(0.001))
    assert len(off) == 0
    with pytest.raises(ValueError, match="0 \\(off\\) or positive"):
        FeatureCache(-1)


def lru_misses(pairs, capacity: int) -> int:
    """Images loaded by a least-recently-used cache of ``capacity`` images over ``pairs``."""
    cache, misses = OrderedDict(), 0
    for pair in pairs:
        for name in pair:
            if name in cache:
                cache.move_to_end(name)
            else:
                misses += 1
                cache[name] = None
                if len(cache) > capacity:
                    cache.popitem(last=False)
    return misses


def test_the_tiled_order_keeps_every_pair_and_loads_each_image_a_few_times():
    names = [f"view_{i:03d}.jpg" for i in range(60)]
    pairs = [(b, a) if i % 3 else (a, b) for i, (a, b) in enumerate(itertools.combinations(names, 2))]
    ordered = cache_friendly_order(pairs, block=4)
    assert sorted(ordered) == sorted(pairs)  # the same pairs, each in its own orientation
    # Exhaustive pairs in the given order cycle through all images: a 12-image cache misses
    # almost every time; tiled, each image is loaded about 60 / (2 * 4) times on average.
    assert lru_misses(pairs, 12) > 1500
    assert lru_misses(ordered, 12) <= 60 * (60 // 8 + 1)
    with pytest.raises(ValueError, match="at least 1"):
        cache_friendly_order(pairs, 0)


@pytest.fixture
def three_views(tmp_path):
    base = textured_image(104, 144, seed=5)
    for i, shift in enumerate((0, 6, 12)):
        cv2.imwrite(str(tmp_path / f"v{i}.png"), np.ascontiguousarray(base[:96, shift:shift + 128, ::-1]))
    return tmp_path


def test_cached_pyramids_give_the_matches_of_encoding_each_pair_afresh(small_model, three_views):
    config = DenseMatchingConfig(num_matches=200, working_size=128, upsample_size=0)
    pairs = [("v0.png", "v1.png"), ("v0.png", "v2.png"), ("v1.png", "v2.png")]
    cached = PMatchPairMatcher(small_model, three_views, config)
    fresh = PMatchPairMatcher(small_model, three_views, replace(config, feature_cache_mb=0))
    with_cache, without = cached(pairs), fresh(pairs)
    assert (cached.features.misses, cached.features.hits) == (3, 3)  # each image encoded once
    assert (fresh.features.misses, len(fresh.features)) == (6, 0)
    assert cached.features.nbytes == 3 * pyramid_bytes(small_model.encode_for_matching(textured_image(96, 128), 128))
    for a, b in zip(with_cache, without, strict=True):
        np.testing.assert_array_equal(a.keypoints0, b.keypoints0)
        np.testing.assert_allclose(a.keypoints1, b.keypoints1, atol=1e-4)


def test_match_with_given_pyramids_is_match_from_the_images(small_model):
    image0, image1 = textured_image(96, 128, seed=1), textured_image(80, 120, seed=2)
    plain = small_model.match(image0, image1, working_size=128, upsample_size=0)
    pyramids = tuple(small_model.encode_for_matching(image, working_size=128) for image in (image0, image1))
    kept = {stride: t.clone() for stride, t in pyramids[0].items()}
    given = small_model.match(image0, image1, working_size=128, upsample_size=0, pyramids=pyramids)
    torch.testing.assert_close(given.warp0to1, plain.warp0to1, atol=1e-5, rtol=0)
    torch.testing.assert_close(given.certainty1to0, plain.certainty1to0, atol=1e-5, rtol=0)
    for stride, tensor in pyramids[0].items():  # the caller's pyramid is left as it was
        torch.testing.assert_close(tensor, kept[stride], rtol=0, atol=0)


def test_a_bad_cache_size_is_refused():
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="feature_cache_mb"):
            DenseMatchingConfig(feature_cache_mb=bad)


def test_the_cache_size_does_not_change_the_settings_that_key_stored_matches():
    default = DenseMatchingConfig()
    assert replace(default, feature_cache_mb=0).result_settings() == default.result_settings()
    assert replace(default, num_matches=100).result_settings() != default.result_settings()
    assert "feature_cache_mb" not in default.result_settings()


def test_a_pair_without_confident_matches_gives_an_empty_result(small_model, three_views):
    """Screening at a low resolution can leave a pair with no match above the threshold."""
    config = DenseMatchingConfig(num_matches=50, working_size=128, upsample_size=0, threshold=0.999999)
    (matches,) = PMatchPairMatcher(small_model, three_views, config)([("v0.png", "v2.png")])
    assert matches.keypoints0.shape == (0, 2) and matches.affine.shape == (0, 2, 2)
