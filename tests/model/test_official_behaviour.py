"""The release's behaviours as configuration fields, on the small layout (fast).

``test_official_parity`` checks the official preset against the authors' outputs; these tests
pin down what each field does by itself, and that the defaults keep today's computation.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
import torch.nn.functional as F

from pmatch_sfm import PMatch
from pmatch_sfm.images import resize
from pmatch_sfm.model.config import (
    OFFICIAL_SETTINGS,
    GlobalMatcherConfig,
    PMatchConfig,
    get_preset,
    with_official_settings,
)
from pmatch_sfm.model.global_matcher import similarity_logits


def small_with(**changes) -> PMatch:
    """The ``small`` preset with some fields changed, seeded random weights, eval mode."""
    torch.manual_seed(0)
    return PMatch(dataclasses.replace(get_preset("small"), **changes)).eval()


def test_defaults_keep_the_behaviour_the_shipped_weights_were_trained_with():
    config = PMatchConfig()
    assert config.global_matcher.similarity_normalizer == "sqrt_dim"
    assert (config.reverse_pass, config.resize_filter) == ("shared", "bilinear")
    assert (config.coarse_certainty_factor, config.clamp_warp) == (0.0, False)
    assert config.fixed_working_size is None and config.fixed_upsample_size is None
    assert get_preset("small").reverse_pass == "shared"


def test_official_preset_carries_the_release_behaviour_and_named_settings():
    official = get_preset("official")
    assert official.global_matcher.similarity_normalizer == "dim"
    assert (official.reverse_pass, official.resize_filter, official.clamp_warp) == ("swapped", "pil_bicubic", True)
    scannet = with_official_settings(official, "scannet")
    assert (scannet.fixed_working_size, scannet.fixed_upsample_size) == ((480, 640), None)
    assert scannet.coarse_certainty_factor == 0.5
    megadepth = with_official_settings(official, "megadepth")
    assert (megadepth.fixed_working_size, megadepth.fixed_upsample_size) == ((664, 872), (864, 1152))
    assert megadepth.coarse_certainty_factor == 0.8
    any_size = with_official_settings(official, "any-size")
    assert any_size.fixed_working_size is None and (any_size.working_size, any_size.upsample_size) == (872, 1152)
    assert set(OFFICIAL_SETTINGS) == {"megadepth", "scannet", "any-size"}
    with pytest.raises(ValueError, match="any-size"):
        with_official_settings(official, "indoor")


@pytest.mark.parametrize("changes, message", [
    ({"reverse_pass": "mirror"}, "reverse_pass"),
    ({"resize_filter": "lanczos"}, "resize_filter"),
    ({"coarse_certainty_factor": -0.5}, "coarse_certainty_factor"),
    ({"fixed_working_size": (480, 642)}, "fixed_working_size"),
    ({"fixed_upsample_size": (480,)}, "fixed_upsample_size"),
    ({"global_matcher": GlobalMatcherConfig(similarity_normalizer="none")}, "similarity_normalizer"),
])
def test_bad_behaviour_fields_are_rejected(changes, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(get_preset("small"), **changes)


def test_dim_normalizer_divides_the_logits_by_sqrt_d_more():
    tokens0, tokens1 = torch.randn(1, 12, 64), torch.randn(1, 20, 64)
    by_sqrt = similarity_logits(tokens0, tokens1, 0.1, "sqrt_dim")
    torch.testing.assert_close(similarity_logits(tokens0, tokens1, 0.1, "dim"), by_sqrt / 8.0)
    torch.testing.assert_close(by_sqrt, tokens0 @ tokens1.transpose(1, 2) / 8.0 / 0.1)


@pytest.mark.parametrize("size1", [(64, 96), (48, 80)])
def test_swapped_reverse_pass_is_the_network_with_the_images_swapped(size1):
    model = small_with(reverse_pass="swapped")
    image0, image1 = torch.rand(1, 3, 64, 96), torch.rand(1, 3, *size1)
    with torch.inference_mode():
        both = model(image0, image1, symmetric=True)
        reverse = model(image1, image0)
        shared = small_with()(image0, image1, symmetric=True)
    for scale in (8, 4, 2, 1):
        torch.testing.assert_close(both.backward.warps[scale], reverse.forward.warps[scale], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(both.backward.certainty_logits[scale], reverse.forward.certainty_logits[scale],
                                   atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(both.reverse_similarity, reverse.similarity, atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(both.forward.warps[1], shared.forward.warps[1], atol=1e-5, rtol=1e-5)
    # L's cross layers update the query first: the shared reverse direction is another function.
    assert (both.backward.warps[1] - shared.backward.warps[1]).abs().max() > 1e-3
    assert shared.reverse_similarity is None


def test_coarse_certainty_factor_and_clamp_shape_the_match_output():
    plain, official = small_with(), small_with(coarse_certainty_factor=0.5, clamp_warp=True)
    def spread_x(module, args, output):  # coarse x from -1.3 to 1.3 across the image: some leave it
        certainty, warp = output
        ramp = torch.linspace(-1.3, 1.3, warp.shape[-1]).expand_as(warp[:, 0])
        return certainty, warp + torch.stack([ramp, torch.zeros_like(ramp)], dim=1)

    for model in (plain, official):
        model.global_matcher.decoder.register_forward_hook(spread_x)
    image0, image1 = torch.rand(3, 64, 96), torch.rand(3, 64, 96)
    with torch.inference_mode():
        out = plain(image0[None], image1[None], symmetric=True)
    result, expected = official.match(image0, image1, working_size=96), plain.match(image0, image1, working_size=96)
    raw = out.forward.warps[1].permute(0, 2, 3, 1)
    outside = (raw.abs() > 1).any(-1)
    assert 0.05 < outside.float().mean() < 0.95  # the clamp and the mask are exercised
    torch.testing.assert_close(expected.warp0to1, raw)
    torch.testing.assert_close(result.warp0to1, raw.clamp(-1, 1))
    coarse = F.interpolate(out.forward.certainty_logits[8], size=(64, 96), mode="bilinear", align_corners=False)
    logits = out.forward.certainty_logits[1] - 0.5 * coarse * (coarse < 0)
    torch.testing.assert_close(result.certainty0to1, torch.sigmoid(logits[:, 0]) * ~outside)
    torch.testing.assert_close(expected.certainty0to1, torch.sigmoid(out.forward.certainty_logits[1][:, 0]) * ~outside)


def test_fixed_working_size_stretches_both_images_with_the_configured_filter(image_pair):
    model = small_with(fixed_working_size=(64, 96), resize_filter="pil_bicubic", fixed_upsample_size=(80, 112))
    inputs = []
    handle = model.encoder.register_forward_hook(lambda module, args, output: inputs.append(args[0]))
    try:
        result = model.match(*image_pair)
        aspect_kept = model.match(*image_pair, working_size=64, upsample_size=0)
    finally:
        handle.remove()
    image0 = torch.from_numpy(image_pair[0]).permute(2, 0, 1)[None].float() / 255
    expected = model.normalize(resize(image0, (64, 96), "pil_bicubic"))
    torch.testing.assert_close(inputs[0][:1], expected)  # both images batched: image 0 first
    assert inputs[0].shape == (2, 3, 64, 96)  # image 1 (80x120) stretched to the same size
    assert result.warp0to1.shape == result.warp1to0.shape == (1, 80, 112, 2)  # the fixed upsample pass
    assert result.size0 == (96, 128) and result.size1 == (80, 120)
    source, _ = result.pixels("1to0")
    assert float(source[..., 0].max()) == pytest.approx(120 * (1 - 0.5 / 112))  # original image-1 pixels
    assert aspect_kept.warp0to1.shape == (1, 48, 64, 2)  # an explicit working size keeps the aspect ratio
