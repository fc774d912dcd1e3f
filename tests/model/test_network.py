import copy

import pytest
import torch
import torch.nn.functional as F

from pmatch_sfm import PMatch
from pmatch_sfm.model import refiner
from pmatch_sfm.model.refiner import local_correlation


def test_forward_shapes_for_non_square_inputs_of_different_sizes(small_model):
    image0, image1 = torch.rand(2, 3, 64, 96), torch.rand(2, 3, 80, 48)
    with torch.inference_mode():
        out = small_model(image0, image1, symmetric=True)
    for scale in (8, 4, 2, 1):
        assert out.forward.warps[scale].shape == (2, 2, 64 // scale, 96 // scale)
        assert out.forward.certainty_logits[scale].shape == (2, 1, 64 // scale, 96 // scale)
        assert out.backward.warps[scale].shape == (2, 2, 80 // scale, 48 // scale)
        assert out.forward.warps[scale].dtype == torch.float32
    assert out.similarity.shape == (2, 8 * 12, 10 * 6)


def test_batching_both_directions_leaves_each_direction_unchanged(small_model):
    image0, image1 = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        both = small_model(image0, image1, symmetric=True)
        one = small_model(image0, image1, symmetric=False)
    torch.testing.assert_close(both.forward.warps[1], one.forward.warps[1], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(both.forward.certainty_logits[1], one.forward.certainty_logits[1],
                               atol=1e-4, rtol=1e-4)


def test_every_parameter_receives_a_gradient():
    torch.manual_seed(0)
    model = PMatch.from_preset("small").train()
    image0, image1 = torch.rand(2, 3, 64, 80), torch.rand(2, 3, 64, 80)
    out = model(image0, image1, symmetric=True)
    loss = out.similarity.softmax(2).square().mean()
    for direction in (out.forward, out.backward):
        for scale in (8, 4, 2, 1):
            loss = loss + direction.warps[scale].square().mean() + direction.certainty_logits[scale].mean()
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert missing == []


def test_local_correlation_equals_sampling_every_offset():
    torch.manual_seed(0)
    source, support = torch.randn(2, 16, 12, 10), torch.randn(2, 16, 9, 11)
    warp = torch.rand(2, 2, 12, 10) * 2.4 - 1.2  # some windows leave the support image
    radius = 2
    step = torch.tensor([2.0 / 11, 2.0 / 9])
    expected = []
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            grid = warp.permute(0, 2, 3, 1) + step * torch.tensor([dx, dy])
            sampled = F.grid_sample(support, grid, mode="bilinear", align_corners=False)
            expected.append((source * sampled).sum(1) / 4.0)
    torch.testing.assert_close(local_correlation(source, support, warp, radius),
                               torch.stack(expected, 1), atol=1e-4, rtol=1e-4)


def _plain_blocks(blocks, head, x):
    """What :func:`run_blocks` computes, block by block with nothing folded."""
    for block in blocks:
        x = torch.nn.Sequential.forward(block, x)
    return head(x)


def test_eval_mode_folding_matches_the_plain_blocks(monkeypatch):
    torch.manual_seed(0)
    model = PMatch.from_preset("small").train()
    image0, image1 = torch.rand(2, 3, 32, 48), torch.rand(2, 3, 32, 48)
    model(image0, image1)  # populate running statistics
    model.eval()
    with torch.no_grad():
        folded = model(image0, image1).forward
        monkeypatch.setattr(refiner, "run_blocks", _plain_blocks)
        plain = model(image0, image1).forward
    for scale in (8, 4, 2, 1):
        torch.testing.assert_close(folded.warps[scale], plain.warps[scale], atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(folded.certainty_logits[scale], plain.certainty_logits[scale],
                                   atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("hidden_blocks", [0, 2])
def test_run_blocks_folds_the_last_pointwise_conv_into_the_head_in_eval_mode(hidden_blocks):
    torch.manual_seed(0)
    blocks = [refiner.DepthwiseBlock(6, 12, 5), *(refiner.DepthwiseBlock(12, 12, 5) for _ in range(hidden_blocks))]
    head = torch.nn.Conv2d(12, 3, 1)
    for block in blocks:  # statistics far from the identity, so a wrong fold shows
        block[1].running_mean.uniform_(-1, 1)
        block[1].running_var.uniform_(0.5, 2)
        block.eval()
    x = torch.randn(2, 6, 20, 24)
    with torch.no_grad():
        torch.testing.assert_close(refiner.run_blocks(blocks, head, x), _plain_blocks(blocks, head, x),
                                   atol=1e-5, rtol=1e-4)
        evaluated = refiner.run_blocks(blocks, head, x)
        training = [copy.deepcopy(block).train() for block in blocks]
        reference = [copy.deepcopy(block).train() for block in blocks]
        trained = refiner.run_blocks(training, head, x)  # batch statistics, nothing folded
        torch.testing.assert_close(trained, _plain_blocks(reference, head, x), atol=0, rtol=0)
    assert not torch.allclose(trained, evaluated, atol=1e-3)


def test_concatenating_channels_last_equals_cat():
    parts = [torch.randn(2, 3, 5, 7), torch.randn(2, 4, 5, 7).to(memory_format=torch.channels_last),
             torch.randn(2, 1, 5, 7)]
    joined = refiner.concatenate_channels_last(parts)
    assert joined.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(joined, torch.cat(parts, 1), atol=0, rtol=0)
    mixed = [parts[0].to(torch.float64), parts[1]]
    assert refiner.concatenate_channels_last(mixed).dtype == torch.cat(mixed, 1).dtype == torch.float64
    with pytest.raises(ValueError, match="share batch and spatial sizes"):
        refiner.concatenate_channels_last([parts[0], torch.randn(1, 4, 5, 7)])
