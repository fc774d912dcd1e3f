import dataclasses
import json
from pathlib import Path

import pytest
import torch

from pmatch_sfm import PMatch
from pmatch_sfm.synthetic.homography_pairs import HomographyConfig
from pmatch_sfm.training import finetune as ft
from pmatch_sfm.training.loop import Schedule, learning_rate
from tests.conftest import textured_image


@pytest.fixture
def synthetic_photos(monkeypatch):
    monkeypatch.setattr(ft, "photo_files", lambda split: [Path(f"{split}.png")])
    monkeypatch.setattr(ft, "load_photos", lambda files, max_side=1280: [textured_image(200, 260, seed=s)
                                                                         for s in range(3)])


def tiny_config(**changes) -> ft.FinetuneConfig:
    config = ft.FinetuneConfig(steps=3, batch_size=2, warmup_steps=1, homography=HomographyConfig(image_size=(32, 48)),
                               checkpoint_every=1, log_every=1, validate_every=2, val_pairs=2)
    return dataclasses.replace(config, **changes)


def test_finetune_trains_validates_checkpoints_and_resumes(tmp_path, synthetic_photos):
    best = ft.finetune(tmp_path, tiny_config(), device="cpu")
    model = PMatch.from_pretrained(best)
    assert model.metadata["step"] in (2, 3) and "pck@3" in model.metadata["validation"]
    assert model.metadata["training_photos"] == ["train.png"] and model.metadata["validation_photos"] == ["val.png"]
    records = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "total" in r] == [1, 2, 3]
    assert all(torch.isfinite(torch.tensor(r["total"])) for r in records if "total" in r)
    before = torch.load(tmp_path / "last.pth", weights_only=True)["step"]
    with (tmp_path / "log.jsonl").open("a") as log:  # a step logged after the last checkpoint, then killed
        log.write(json.dumps({"step": 4, "total": 1.0}) + "\n")
    ft.finetune(tmp_path, tiny_config(steps=4), device="cpu")
    assert before == 3 and torch.load(tmp_path / "last.pth", weights_only=True)["step"] == 4
    records = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "total" in r] == [1, 2, 3, 4]
    with pytest.raises(ValueError, match="lr"):
        ft.finetune(tmp_path, tiny_config(steps=5, lr=1.0), device="cpu")


def test_weight_average_is_validated_saved_and_resumed(tmp_path, synthetic_photos):
    ft.finetune(tmp_path, tiny_config(weight_average_decay=0.5), device="cpu")
    validations = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()
                   if "validation" in line]
    assert [r["step"] for r in validations] == [2, 3]
    assert all("pck@3" in r["validation_average"] for r in validations)
    assert PMatch.from_pretrained(tmp_path / "best.pth").metadata["weights"] in ("trained", "average")
    first = torch.load(tmp_path / "last.pth", weights_only=True)
    ft.finetune(tmp_path, tiny_config(steps=4, weight_average_decay=0.5), device="cpu")
    second = torch.load(tmp_path / "last.pth", weights_only=True)
    trained = second["model"]["state_dict"]
    for name, value in second["weight_average"].items():  # resumed: a_4 = (a_3 + w_4) / 2
        if value.is_floating_point():
            torch.testing.assert_close(value, 0.5 * (first["weight_average"][name] + trained[name]))


def test_batches_are_a_function_of_the_step(synthetic_photos):
    data = ft.SyntheticPairs.for_training(tiny_config(scene_fraction=0.5))
    first, again = data[7], data[7]
    assert all(torch.equal(first[k], again[k]) for k in first)
    assert not torch.equal(data[8]["image0"], first["image0"])


def test_learning_rate_schedule():
    config = Schedule(steps=1000, lr=1.0, warmup_steps=100, decay_fraction=0.2)
    assert learning_rate(0, config) == pytest.approx(0.01)
    assert learning_rate(500, config) == 1.0
    assert learning_rate(999, config) == pytest.approx(0.1, abs=0.01)


def _tiny_sample(source: int, index: int) -> dict:
    sample = {"image0": torch.zeros(3, 16, 16), "image1": torch.zeros(3, 16, 16),
              "source": torch.tensor(source), "i": torch.tensor(index)}
    for side, key in (("0", "0to1"), ("1", "1to0")):
        sample[f"warp{key}"] = torch.zeros(16, 16, 2)
        sample[f"valid{side}"] = torch.ones(16, 16, dtype=torch.bool)
        sample[f"plane{side}"] = torch.zeros(16, 16, dtype=torch.int64)
    return sample


def test_mixed_pairs_draw_from_both_sources_deterministically():
    synthetic = [_tiny_sample(0, i) for i in range(100)]
    real = [_tiny_sample(1, i) for i in range(3)]
    mixed = ft.MixedPairs(synthetic, real, 0.3, seed=0)
    sources = [int(mixed[i]["source"]) for i in range(100)]
    assert 15 < sum(sources) < 45
    assert [int(mixed[i]["i"]) for i in range(20)] == [int(mixed[i]["i"]) for i in range(20)]
    batch = torch.utils.data.default_collate([mixed[i] for i in range(8)])  # sources batch together
    assert batch["valid0@8"].shape == (8, 2, 2) and batch["known0"].all()


def test_a_few_steps_lower_the_loss_on_a_fixed_batch(synthetic_photos):
    torch.manual_seed(0)
    config = tiny_config(scene_fraction=0.0)
    data = ft.SyntheticPairs.for_training(config)
    batch = torch.utils.data.default_collate([data[i] for i in range(2)])
    model = PMatch.from_preset("small").train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(12):
        loss, _ = ft.compute_loss(model, batch, config, torch.Generator().manual_seed(0))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def test_stage_configs_from_presets_and_files(tmp_path):
    from pmatch_sfm.training.loop import load_stage_config

    gpu = load_stage_config(ft.FinetuneConfig, "finetune", "gpu")
    assert gpu.batch_size == 16 and gpu.mixed_precision and gpu.homography.image_size == (384, 512)
    (tmp_path / "c.json").write_text('{"lr": 0.001, "homography": {"image_size": [64, 64]}}')
    custom = load_stage_config(ft.FinetuneConfig, "finetune", tmp_path / "c.json")
    assert custom.lr == 0.001 and custom.homography.image_size == (64, 64)
    (tmp_path / "typo.json").write_text('{"homography": {"image_sise": [64, 64]}}')
    with pytest.raises(ValueError, match=r"image_sise.*typo.json.homography"):
        load_stage_config(ft.FinetuneConfig, "finetune", tmp_path / "typo.json")
    with pytest.raises(FileNotFoundError, match="neither a finetune preset"):
        load_stage_config(ft.FinetuneConfig, "finetune", "tpu")
    with pytest.raises(ValueError, match="optimizer"):
        ft.finetune(tmp_path / "run", tiny_config(optimizer="sgd"), device="cpu")


def test_missing_photos_say_how_to_install(monkeypatch):
    from pmatch_sfm.training import photos

    monkeypatch.setattr(photos, "_skimage_files", lambda: [])
    monkeypatch.setattr(photos, "_debian_files", lambda: [])
    with pytest.raises(FileNotFoundError, match="pip install scikit-image"):
        photos.photo_files("train")


def test_opencv_doc_contributes_single_photos_and_none_of_its_benchmark_pairs(tmp_path, monkeypatch):
    from pmatch_sfm.training import photos

    for name in ("apple.jpg", "starry_night.jpg", "graf1.png", "graf3.png", "aloeL.jpg", "left01.jpg"):
        (tmp_path / name).touch()
    monkeypatch.setattr(photos, "OPENCV_DOC_DATA", tmp_path)
    monkeypatch.setattr(photos, "DEBIAN_PHOTO_GLOBS", ())
    monkeypatch.setattr(photos, "_skimage_files", lambda: [])
    assert [p.name for p in photos.photo_files("train")] == ["apple.jpg", "starry_night.jpg"]
    with pytest.raises(FileNotFoundError, match="opencv-doc"):
        photos.photo_files("val")


def test_init_accepts_a_model_checkpoint_or_a_training_runs_checkpoint(tmp_path, small_model):
    small_model.save_checkpoint(tmp_path / "model.pth")
    torch.save({"model": small_model.checkpoint_dict(), "optimizer": {}, "step": 3}, tmp_path / "last.pth")
    for path in (tmp_path / "model.pth", tmp_path / "last.pth"):
        loaded = ft.load_matcher(path)
        for key, value in small_model.state_dict().items():
            assert torch.equal(loaded.state_dict()[key], value), key


def test_the_correctness_target_marks_wrong_matches_uncertain_at_the_finest_scale_only():
    from pmatch_sfm.training.losses import LossWeights
    from pmatch_sfm.training.supervision import DenseTruth

    truth = DenseTruth(torch.zeros(1, 4, 8, 2), torch.ones(1, 4, 8, dtype=torch.bool), torch.zeros(1, 4, 8))
    warp = torch.zeros(1, 4, 8, 2)
    warp[0, 1, 2, 0] = 5 / 4  # 5 px off along x (8 px wide: 4 px per normalised unit)
    warp[0, 2, 3, 0] = 2 / 4  # 2 px off
    weights = LossWeights(certainty_max_error_px=3.0)
    target = ft.certainty_target(warp, truth, weights, scale=1)
    assert not target[0, 1, 2] and target[0, 2, 3] and target.sum() == 31
    assert ft.certainty_target(warp, truth, weights, scale=2).all()
    assert ft.certainty_target(warp, truth, LossWeights(), scale=1).all()


def test_training_only_the_refiners_leaves_the_rest_and_its_statistics_unchanged(tmp_path, synthetic_photos):
    init = tmp_path / "init.pth"
    PMatch.from_preset("small").save_checkpoint(init)
    before = PMatch.from_pretrained(init).state_dict()
    ft.finetune(tmp_path / "run", tiny_config(trainable=("refiners.2", "refiners.1")), init=init, device="cpu")
    after = torch.load(tmp_path / "run" / "last.pth", weights_only=True)["model"]["state_dict"]
    changed = {name for name, value in after.items() if not torch.equal(value, before[name])}
    assert changed and all(name.startswith(("refiners.2.", "refiners.1.")) for name in changed)
    assert any(name.endswith("running_mean") for name in changed)  # the trained part's BatchNorm still learns
    assert not any(name.startswith(("encoder.", "refiners.8.")) for name in changed)  # frozen statistics kept


def test_kept_batchnorm_statistics_leave_every_running_statistic_as_initialised(tmp_path, synthetic_photos):
    init = tmp_path / "init.pth"
    PMatch.from_preset("small").save_checkpoint(init)
    before = PMatch.from_pretrained(init).state_dict()
    ft.finetune(tmp_path / "run", tiny_config(trainable=("refiners",), batchnorm_statistics=False), init=init,
                device="cpu")
    after = torch.load(tmp_path / "run" / "last.pth", weights_only=True)["model"]["state_dict"]
    changed = {name for name, value in after.items() if not torch.equal(value, before[name])}
    assert any(name.startswith("refiners.") and name.endswith(".weight") for name in changed)
    assert not any(name.endswith(("running_mean", "running_var", "num_batches_tracked")) for name in changed)


def test_unknown_trainable_names_are_refused_with_the_submodule_names(tmp_path, synthetic_photos):
    with pytest.raises(ValueError, match=r"'refiner'.*'refiners'"):
        ft.finetune(tmp_path, tiny_config(trainable=("refiner",)), device="cpu")
