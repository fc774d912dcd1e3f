import dataclasses

import pytest
import torch

from pmatch_sfm import PMatch
from pmatch_sfm.model.config import get_preset
from pmatch_sfm.model.widening import check_widening, widen


def _trained_like_small() -> PMatch:
    """A ``small`` model with random weights and non-trivial BatchNorm statistics."""
    torch.manual_seed(0)
    model = PMatch.from_preset("small")
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.uniform_(-0.2, 0.2)
    return model.eval()


def test_widened_model_computes_what_the_trained_one_computes():
    model = _trained_like_small()
    wide = widen(model, get_preset("small-corr2"))
    refiner = wide.config.refiners[2]
    assert refiner.scale == 2 and refiner.corr_radius == 2
    assert sum(p.numel() for p in wide.parameters()) > sum(p.numel() for p in model.parameters())
    image0, image1 = torch.rand(1, 3, 64, 80), torch.rand(1, 3, 64, 80)
    with torch.inference_mode():
        before, after = model(image0, image1, symmetric=True), wide(image0, image1, symmetric=True)
    for a, b in ((before.forward, after.forward), (before.backward, after.backward)):
        for scale in (8, 4, 2, 1):
            torch.testing.assert_close(b.warps[scale], a.warps[scale], atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(b.certainty_logits[scale], a.certainty_logits[scale], atol=1e-5, rtol=1e-5)


def test_the_new_channels_learn():
    wide = widen(_trained_like_small(), get_preset("small-corr2")).train()
    out = wide(torch.rand(2, 3, 64, 80), torch.rand(2, 3, 64, 80))
    (out.forward.warps[2].square().mean() + out.forward.certainty_logits[2].mean()).backward()  # refiner 2 only
    out_conv = wide.refiners["2"].out_conv.weight  # (3, hidden, 1, 1); the last 25 inputs are new
    assert out_conv.grad[:, -25:].abs().sum() > 0


def test_widening_refuses_layouts_it_cannot_grow_into():
    small = get_preset("small")
    with pytest.raises(ValueError, match="encoder, transformer"):
        check_widening(small, get_preset("official"))
    narrower = dataclasses.replace(small, refiners=tuple(dataclasses.replace(r, corr_radius=0) for r in small.refiners))
    with pytest.raises(ValueError, match="can only gain"):
        check_widening(small, narrower)
    resized = dataclasses.replace(small, refiners=tuple(
        dataclasses.replace(r, corr_radius=3) if r.scale == 8 else r for r in small.refiners))
    with pytest.raises(ValueError, match="change size"):
        check_widening(small, resized)
    check_widening(small, dataclasses.replace(small, working_size=512))  # inference defaults are not layout
