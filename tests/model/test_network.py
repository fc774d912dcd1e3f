import torch
import torch.nn.functional as F

from pmatch_sfm import PMatch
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


def test_eval_mode_batchnorm_folding_matches_the_plain_blocks():
    torch.manual_seed(0)
    model = PMatch.from_preset("small").train()
    image0, image1 = torch.rand(2, 3, 32, 48), torch.rand(2, 3, 32, 48)
    model(image0, image1)  # populate running statistics
    model.eval()
    with torch.no_grad():
        folded = model(image0, image1).forward.warps[1]
        for block in model.modules():
            if type(block).__name__ == "DepthwiseBlock":
                block.forward = torch.nn.Sequential.forward.__get__(block)
        plain = model(image0, image1).forward.warps[1]
    torch.testing.assert_close(folded, plain, atol=1e-5, rtol=1e-4)
