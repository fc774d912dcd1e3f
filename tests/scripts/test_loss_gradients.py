import dataclasses
from pathlib import Path

import pytest
import torch

from pmatch_sfm import PMatch
from pmatch_sfm.model.pmatch import SCALES
from pmatch_sfm.synthetic.homography_pairs import HomographyConfig
from pmatch_sfm.training import finetune as ft
from pmatch_sfm.training.losses import LossWeights
from scripts.experiments import loss_gradients
from tests.conftest import textured_image


def test_pixel_units_scale_each_refiners_refinement_gradient_by_half_the_image_side(monkeypatch):
    monkeypatch.setattr(ft, "photo_files", lambda split: [Path(f"{split}.png")])
    monkeypatch.setattr(ft, "load_photos", lambda files, max_side=1280: [textured_image(200, 260, seed=1)])
    side = 64  # square: the pixel error is the normalised one times side / 2 on both axes
    everywhere = ((4, 10.0), (2, 10.0), (1, 10.0))  # random weights: supervise every pixel at every scale
    config = ft.FinetuneConfig(batch_size=2, scene_fraction=0.0, homography=HomographyConfig(image_size=(side, side)),
                               refine_radius=everywhere)
    pairs = ft.SyntheticPairs.for_training(config)
    batch = torch.utils.data.default_collate([pairs[0], pairs[1]])
    model = PMatch.from_preset("small").train()
    normalised = loss_gradients.term_gradients(model, batch, config)
    pixels = loss_gradients.term_gradients(
        model, batch, dataclasses.replace(config, losses=LossWeights(refinement_in_pixels=True)))
    for scale in SCALES:
        assert normalised["refinement"][scale] > 0
        ratio = pixels["refinement"][scale] / normalised["refinement"][scale]
        assert ratio == pytest.approx(side / 2, rel=1e-3)
        assert pixels["certainty"][scale] == pytest.approx(normalised["certainty"][scale])
