import dataclasses

import pytest
import torch

from pmatch_sfm import PMatch
from pmatch_sfm import weights as shipped
from pmatch_sfm.model.checkpoint import CheckpointMismatchError, read_checkpoint


def test_checkpoint_round_trip_rebuilds_config_and_outputs(small_model, tmp_path, image_pair):
    path = small_model.save_checkpoint(tmp_path / "m.pth", metadata={"steps": 12})
    loaded = PMatch.from_pretrained(path)
    assert loaded.config == small_model.config
    assert loaded.metadata == {"steps": 12}
    a = small_model.match(*image_pair, working_size=64)
    b = loaded.match(*image_pair, working_size=64)
    torch.testing.assert_close(a.warp0to1, b.warp0to1)


def test_loading_lists_differing_keys(small_model, tmp_path):
    path = small_model.save_checkpoint(tmp_path / "m.pth")
    ckpt = read_checkpoint(path)
    del ckpt["state_dict"]["refiners.1.out_conv.bias"]
    ckpt["state_dict"]["refiners.9.weight"] = torch.zeros(1)
    torch.save(ckpt, path)
    with pytest.raises(CheckpointMismatchError) as info:
        PMatch.from_checkpoint(path)
    assert "refiners.1.out_conv.bias" in str(info.value) and "refiners.9.weight" in str(info.value)


def test_checkpoint_envelope_is_validated(small_model, tmp_path):
    path = small_model.save_checkpoint(tmp_path / "m.pth")
    ckpt = read_checkpoint(path)
    ckpt["format_version"] = 99
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match="version 99"):
        PMatch.from_checkpoint(path)
    torch.save({"something": 1}, path)
    with pytest.raises(ValueError, match="neither a pmatch-sfm checkpoint"):
        PMatch.from_pretrained(path)


def test_from_pretrained_loads_official_files_and_resolves_names(tmp_path, monkeypatch):
    official = PMatch.from_preset("official")
    path = tmp_path / "pmatch_scannet.pth"
    torch.save(official.official_state_dict(), path)
    assert PMatch.from_pretrained(path).config == official.config
    scannet = PMatch.from_pretrained(path, official_settings="scannet")
    assert scannet.config.fixed_working_size == (480, 640)
    torch.testing.assert_close(scannet.official_state_dict(), official.official_state_dict())
    with pytest.raises(ValueError, match="unknown official settings"):
        PMatch.load_official(path, settings="indoor")
    own = tmp_path / "own.pth"
    PMatch.from_preset("small").save_checkpoint(own)
    with pytest.raises(ValueError, match="carries its own inference settings"):
        PMatch.from_pretrained(own, official_settings="scannet")

    monkeypatch.setattr(shipped, "WEIGHTS_DIR", tmp_path)
    with pytest.raises(FileNotFoundError, match="not in this installation"):
        PMatch.from_pretrained()
    with pytest.raises(FileNotFoundError, match="neither shipped weights"):
        PMatch.from_pretrained("no-such-weights")
    PMatch.from_preset("small").save_checkpoint(tmp_path / shipped.SHIPPED[shipped.DEFAULT].file)
    assert PMatch.from_pretrained().config == PMatch.from_preset("small").config


def test_the_shipped_default_weights_load_offline():
    model = PMatch.from_pretrained()
    # The shipped small weights differ from the preset only in their default inference resolutions.
    preset = PMatch.from_preset("small").config
    assert dataclasses.replace(model.config, working_size=640, upsample_size=None) == preset
    assert model.metadata["name"] == shipped.DEFAULT and "validation_history" in model.metadata
