import torch

from pmatch_sfm.model import global_matcher, refiner
from scripts.experiments import network_fast_paths


def test_the_plain_network_is_the_same_function_and_is_restored(small_model, image_pair):
    fast_paths = refiner.run_blocks, refiner.concatenate_channels_last, global_matcher.SOFTMAX_SLICE_ELEMENTS
    _, fast = network_fast_paths.timed_match(small_model, image_pair, plain=False)
    with network_fast_paths.plain_network():
        assert refiner.run_blocks is network_fast_paths.plain_blocks
        assert global_matcher.SOFTMAX_SLICE_ELEMENTS > 2**40
    _, plain = network_fast_paths.timed_match(small_model, image_pair, plain=True)
    assert (refiner.run_blocks, refiner.concatenate_channels_last, global_matcher.SOFTMAX_SLICE_ELEMENTS) == fast_paths
    torch.testing.assert_close(fast.warp0to1, plain.warp0to1, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fast.certainty1to0, plain.certainty1to0, atol=1e-5, rtol=1e-5)
