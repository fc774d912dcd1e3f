"""Shipping a run started from another run's checkpoint counts the parent's steps and time."""

import json

import pytest
import torch

from pmatch_sfm import PMatch
from pmatch_sfm import weights as shipped
from scripts.release import ship_weights


def _write_log(run_dir, train_steps, validation_steps, seconds):
    run_dir.mkdir(parents=True, exist_ok=True)
    records = [{"step": s, "seconds_per_step": seconds, "total": 1.0} for s in train_steps]
    records += [{"step": s, "validation": {"pck@1": 1.0, "pck@3": 2.0}} for s in validation_steps]
    (run_dir / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in sorted(records, key=lambda r: r["step"])))


def test_shipped_metadata_of_a_branch_counts_its_parent(tmp_path, monkeypatch):
    monkeypatch.setattr(shipped, "WEIGHTS_DIR", tmp_path / "weights")
    monkeypatch.setattr(shipped, "SHIPPED", {"test-v1": shipped.ShippedWeights("test_v1.pth", 80, 160)})
    (tmp_path / "weights").mkdir()
    _write_log(tmp_path / "low", range(10, 101, 10), [50, 100], seconds=2.0)
    _write_log(tmp_path / "high", range(10, 41, 10), [20, 40], seconds=6.0)
    train_config = {"homography": {"image_size": [64, 80]}}
    torch.save({"train_config": train_config}, tmp_path / "high" / "last.pth")
    PMatch.from_preset("small").save_checkpoint(tmp_path / "high" / "best.pth", metadata={
        "step": 40, "validation": {"pck@3": 2.0}, "train_config": train_config})

    path = ship_weights.ship(tmp_path / "high", "test-v1", upsample_size=160, parents=[(tmp_path / "low", 50)])
    metadata = PMatch.from_pretrained(path).metadata
    assert metadata["step"] == 90 and metadata["logged_steps"] == 90
    assert metadata["lineage"] == [{"run": "low", "from_step": 0, "to_step": 50, "image_size": None},
                                   {"run": "high", "from_step": 50, "to_step": 90, "image_size": [64, 80]}]
    assert metadata["train_wall_hours"] == pytest.approx((50 * 2.0 + 40 * 6.0) / 3600)
    assert [(r["run"], r["step"]) for r in metadata["validation_history"]] == [("low", 50), ("high", 70), ("high", 90)]
    assert metadata["working_size"] == 80 and metadata["upsample_size"] == 160
    assert path.with_name("test_v1_curves.png").is_file()
    with pytest.raises(KeyError, match="not in pmatch_sfm.weights.SHIPPED"):
        ship_weights.ship(tmp_path / "high", "test-v2")


def test_a_candidate_goes_to_its_output_with_the_photos_its_run_recorded(tmp_path, monkeypatch):
    monkeypatch.setattr(shipped, "WEIGHTS_DIR", tmp_path / "weights")
    _write_log(tmp_path / "run", range(10, 31, 10), [30], seconds=1.0)
    train_config = {"homography": {"image_size": [64, 80]}}
    PMatch.from_preset("small").save_checkpoint(tmp_path / "run" / "best.pth", metadata={
        "step": 30, "validation": {"pck@3": 2.0}, "train_config": train_config,
        "training_photos": ["apple.jpg", "brick.png"], "validation_photos": ["astronaut.png"]})

    path = ship_weights.ship(tmp_path / "run", "any-candidate", output=tmp_path / "out" / "candidate.pth")
    assert path == tmp_path / "out" / "candidate.pth" and not (tmp_path / "weights").exists()
    metadata = PMatch.from_pretrained(path).metadata
    assert metadata["name"] == "any-candidate" and metadata["step"] == 30
    assert metadata["training_photos"] == ["apple.jpg", "brick.png"]
    assert metadata["validation_photos"] == ["astronaut.png"]
    assert path.with_name("candidate_curves.png").is_file()

    PMatch.from_preset("small").save_checkpoint(tmp_path / "run" / "old.pth", metadata={
        "step": 30, "train_config": train_config})  # written before runs recorded their photos
    old = ship_weights.ship(tmp_path / "run", "old", checkpoint="old.pth", output=tmp_path / "old.pth")
    assert PMatch.from_pretrained(old).metadata["training_photos"] is None
