from pathlib import Path

import pytest
import torch

from pmatch_sfm.model.config import get_preset
from pmatch_sfm.model.refiner import ConvRefiner, PretextRefiner
from pmatch_sfm.synthetic.homography_pairs import HomographyConfig
from pmatch_sfm.training import finetune as ft
from pmatch_sfm.training import pmim
from tests.conftest import textured_image


def test_patch_masks_have_the_exact_ratio_in_whole_patches():
    mask = pmim.random_patch_mask(3, (64, 96), 32, 0.5, torch.Generator().manual_seed(0))
    assert mask.shape == (3, 64, 96)
    cells = mask[:, ::32, ::32]
    assert cells.sum(dim=(1, 2)).tolist() == [3, 3, 3]
    assert torch.equal(mask, cells.repeat_interleave(32, 1).repeat_interleave(32, 2))
    assert not pmim.random_patch_mask(1, (32, 32), 32, 0.0).any()
    with pytest.raises(ValueError, match="multiple"):
        pmim.random_patch_mask(1, (40, 64), 32, 0.5)


def test_each_view_updates_its_own_batchnorm_statistics():
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 1), torch.nn.BatchNorm2d(4))
    pmim.split_batchnorms(net)
    pmim.select_view(net, 1)
    net(torch.randn(8, 3, 4, 4) + 5.0)
    dual = net[1]
    assert torch.all(dual.views[0].running_mean == 0) and not torch.all(dual.views[1].running_mean == 0)
    pmim.merge_batchnorms(net, view=1)
    assert isinstance(net[1], torch.nn.BatchNorm2d) and not torch.all(net[1].running_mean == 0)


def test_pmim_network_reconstructs_and_every_part_learns():
    torch.manual_seed(0)
    model = pmim.PMIMNet(get_preset("small")).train()
    image0, image1 = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
    mask0 = pmim.random_patch_mask(2, (64, 64), 32, 0.75)
    mask1 = pmim.random_patch_mask(2, (64, 64), 32, 0.25)
    recon = model(image0, image1, mask0, mask1)
    assert set(recon) == {8, 4} and recon[4][0].shape == (2, 3, 64, 64)
    loss = pmim.reconstruction_loss(recon, image0, image1, mask0, mask1)
    loss.backward()
    for name in ("mask_token", "encoder.conv1.weight", "pmim_transformer.layers.0.q_proj.weight",
                 "matching_transformer.layers.1.k_proj.weight", "pretext_refiners.4.out_conv.weight"):
        assert model.get_parameter(name).grad.abs().sum() > 0, name


def test_reconstruction_loss_counts_masked_pixels():
    image = torch.zeros(1, 3, 4, 4)
    recon = {4: (torch.ones(1, 3, 4, 4), torch.zeros(1, 3, 4, 4))}
    mask = torch.zeros(1, 4, 4, dtype=torch.bool)
    mask[0, :2] = True
    assert pmim.reconstruction_loss(recon, image, image, mask, mask).item() == pytest.approx(1.0)
    assert pmim.reconstruction_loss(recon, image, image, mask, mask, region="all").item() == pytest.approx(1.0)
    empty = torch.zeros_like(mask)
    assert pmim.reconstruction_loss(recon, image, image, empty, empty).item() == 0.0


def test_transferred_refiner_reproduces_the_pretext_refiner_on_both_features():
    torch.manual_seed(0)
    channels, hidden_blocks = 6, 2
    pretext = PretextRefiner(channels, 1, hidden_blocks, 5)
    pretext(torch.randn(4, channels, 8, 8))  # non-trivial BatchNorm statistics
    target = ConvRefiner(2 * channels + 4 + 9, 2 * channels + 4 + 9, 4, 1, hidden_blocks, 5)
    pmim.transfer_refiner(target, pretext)
    pretext.eval(), target.eval()
    source, support = torch.randn(1, channels, 8, 8), torch.randn(1, channels, 8, 8)
    extra = torch.randn(1, 4 + 9, 8, 8)
    with torch.no_grad():
        stacked = target.hidden_blocks(target.block1(torch.cat([source, support, extra], 1)))
        single0 = pretext.hidden_blocks(pretext.block1(source))
        single1 = pretext.hidden_blocks(pretext.block1(support))
    torch.testing.assert_close(stacked[:, :channels], single0, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(stacked[:, channels:2 * channels], single1, atol=1e-5, rtol=1e-4)


def test_transfer_to_matcher_copies_encoder_support_statistics_and_attention():
    torch.manual_seed(0)
    model = pmim.PMIMNet(get_preset("small")).train()
    image = torch.rand(2, 3, 64, 64)
    model(image, image * 0.5, pmim.random_patch_mask(2, (64, 64), 32, 0.75), torch.zeros(2, 64, 64, dtype=torch.bool))
    full = pmim.transfer_to_matcher(model, include_refiners=True)
    partial = pmim.transfer_to_matcher(model, include_refiners=False)
    support_bn = model.encoder.bn1.views[1]
    torch.testing.assert_close(full.encoder.bn1.running_mean, support_bn.running_mean)
    torch.testing.assert_close(full.matching_transformer.layers[0].q_proj.weight,
                               model.matching_transformer.layers[0].q_proj.weight)
    pretext_kernel = model.pretext_refiners["8"].block1[0].weight
    width = pretext_kernel.shape[0]
    torch.testing.assert_close(full.refiners["8"].block1[0].weight[:width], pretext_kernel)
    assert not torch.equal(partial.refiners["8"].block1[0].weight[:width], pretext_kernel)
    with torch.inference_mode():
        full.eval()(image, image)


def test_pretrain_runs_anneals_and_saves(tmp_path, monkeypatch):
    monkeypatch.setattr(ft, "photo_files", lambda split: [Path(f"{split}.png")])
    monkeypatch.setattr(ft, "load_photos", lambda files, max_side=1280: [textured_image(200, 260, seed=1)])
    config = pmim.PretrainConfig(steps=2, batch_size=2, warmup_steps=1, log_every=1, validate_every=2, val_pairs=1,
                                 homography=HomographyConfig(image_size=(64, 64)))
    best = pmim.pretrain(tmp_path, config, device="cpu")
    saved = torch.load(best, weights_only=True)
    assert "masked_l1" in saved["metadata"]["validation"]
    assert pmim.support_ratio(0, config) == 0.75 and pmim.support_ratio(2, config) == 0.0
    pmim.transfer_to_matcher(pmim.load_pmim(saved))


def test_pretrain_config_refuses_an_image_size_the_masks_cannot_tile():
    with pytest.raises(ValueError, match=r"multiple of mask_patch \(32\)"):
        pmim.PretrainConfig(homography=HomographyConfig(image_size=(64, 80)))
    assert pmim.PretrainConfig(homography=HomographyConfig(image_size=(64, 96))).mask_patch == 32
