import json
from pathlib import Path

import pytest
import torch

from pmatch_sfm import PMatch
from pmatch_sfm.model.checkpoint import CheckpointMismatchError

MANIFEST = Path(__file__).resolve().parents[1] / "data" / "pmatch_official_state_dict.json"


@pytest.fixture(scope="module")
def official_model() -> PMatch:
    return PMatch.from_preset("official")


def test_official_state_dict_matches_the_release_tensor_for_tensor(official_model):
    reference = json.loads(MANIFEST.read_text())
    expected = {name: list(shape) for name, shape in reference["tensors"].items()}
    ours = {name: list(t.shape) for name, t in official_model.official_state_dict().items()}
    assert ours == expected
    assert sum(t.numel() for t in official_model.official_state_dict().values()) == reference["num_elements"]


def test_load_official_is_strict(official_model, tmp_path):
    state = {k: torch.randn_like(v.float()).to(v.dtype) for k, v in official_model.official_state_dict().items()}
    path = tmp_path / "pmatch_mega.pth"
    torch.save(state, path)
    loaded = PMatch.load_official(path)
    name = "decoder.conv_refiner.4.out_conv.weight"
    assert torch.equal(loaded.official_state_dict()[name], state[name])

    missing = dict(state)
    del missing[name]
    torch.save(missing, path)
    with pytest.raises(CheckpointMismatchError, match="out_conv.weight"):
        PMatch.load_official(path)

    reshaped = dict(state)
    reshaped[name] = torch.zeros(3, 7, 1, 1)
    torch.save(reshaped, path)
    with pytest.raises(CheckpointMismatchError, match=r"shape mismatches"):
        PMatch.load_official(path)

    extra = dict(state)
    extra["decoder.conv_refiner.16.out_conv.weight"] = torch.zeros(1)
    torch.save(extra, path)
    with pytest.raises(CheckpointMismatchError, match="unexpected"):
        PMatch.load_official(path)


def test_load_official_rejects_other_files(tmp_path):
    path = tmp_path / "x.pth"
    torch.save({"weight": torch.zeros(1)}, path)
    with pytest.raises(ValueError, match="not an official PMatch"):
        PMatch.load_official(path)
    (tmp_path / "corrupt.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="could not read"):
        PMatch.load_official(tmp_path / "corrupt.pth")
    with pytest.raises(FileNotFoundError):
        PMatch.load_official(tmp_path / "absent.pth")
