import json

import cv2
import h5py
import numpy as np
import pytest

from pmatch_sfm.cli import main
from pmatch_sfm.matching.h5 import read_pair_matches
from tests.conftest import textured_image


@pytest.fixture
def pair_files(tmp_path):
    paths = []
    for seed, shape in ((1, (120, 160)), (2, (100, 150))):
        path = tmp_path / f"img{seed}.jpg"
        cv2.imwrite(str(path), textured_image(*shape, seed=seed))
        paths.append(path)
    return paths


def test_match_command_writes_matches_and_pictures(small_model, pair_files, tmp_path, capsys):
    weights = small_model.save_checkpoint(tmp_path / "w.pth")
    out = tmp_path / "out"
    code = main(["match", str(pair_files[0]), str(pair_files[1]), "-o", str(out), "--weights",
                 str(weights), "--num", "200", "--threshold", "0", "--working-size", "96",
                 "--max-cycle-error", "off"])  # random weights: their two directions disagree
    assert code == 0
    assert "200 matches" in capsys.readouterr().out
    with h5py.File(out / "matches.h5") as f:
        group = f["img1.jpg|img2.jpg"]
        assert group["keypoints0"].shape == (200, 2) and group["scores"].shape == (200,)
        assert tuple(group.attrs["size1"]) == (100, 150)
    matches = read_pair_matches(out / "matches.h5", "img1.jpg", "img2.jpg")
    assert matches["keypoints1"].shape == (200, 2)
    assert (matches["keypoints1"][:, 0] <= 150).all() and (matches["keypoints1"][:, 1] <= 100).all()
    with pytest.raises(KeyError, match="no matches"):
        read_pair_matches(out / "matches.h5", "img2.jpg", "img1.jpg")
    for name in ("matches.png", "certainty.png", "warped.png"):
        assert cv2.imread(str(out / name)) is not None
    assert json.loads((out / "summary.json").read_text())["num_matches"] == 200


def test_match_command_reports_bad_input(tmp_path, pair_files, small_model, capsys):
    weights = small_model.save_checkpoint(tmp_path / "w.pth")
    code = main(["match", str(tmp_path / "nope.jpg"), str(pair_files[1]), "-o", str(tmp_path / "o"),
                 "--weights", str(weights)])
    assert code == 2
    assert "image file not found" in capsys.readouterr().err


def test_match_command_scores_against_a_homography(small_model, pair_files, tmp_path, capsys):
    weights = small_model.save_checkpoint(tmp_path / "w.pth")
    homography = tmp_path / "H.txt"
    homography.write_text("1 0 0\n0 1 0\n0 0 1\n")
    code = main(["match", str(pair_files[0]), str(pair_files[1]), "-o", str(tmp_path / "o"),
                 "--weights", str(weights), "--num", "50", "--threshold", "0", "--working-size", "64",
                 "--homography", str(homography)])
    assert code == 0
    assert "against the ground-truth homography" in capsys.readouterr().out
    homography.write_text("1 0\n0 1\n")
    code = main(["match", str(pair_files[0]), str(pair_files[1]), "-o", str(tmp_path / "o"),
                 "--weights", str(weights), "--homography", str(homography)])
    assert code == 2 and "3 x 3" in capsys.readouterr().err


@pytest.mark.parametrize("matrix, said", [("0 0 0\n0 0 0\n0 0 0\n", "singular"),
                                          ("1 0 0\n1 0 0\n0 0 1\n", "singular"),
                                          ("1 0 nan\n0 1 0\n0 0 1\n", "NaN or infinite"),
                                          ("1 0 0\n0 inf 0\n0 0 1\n", "NaN or infinite")])
def test_match_command_refuses_a_degenerate_homography_before_matching(small_model, pair_files, tmp_path, capsys,
                                                                      matrix, said):
    weights = small_model.save_checkpoint(tmp_path / "w.pth")
    homography = tmp_path / "H.txt"
    homography.write_text(matrix)
    code = main(["match", str(pair_files[0]), str(pair_files[1]), "-o", str(tmp_path / "o"),
                 "--weights", str(weights), "--homography", str(homography)])
    err = capsys.readouterr().err
    assert code == 2 and str(homography) in err and said in err
    assert not (tmp_path / "o" / "matches.h5").exists() and not (tmp_path / "o" / "summary.json").exists()


def test_match_summary_is_strict_json_when_an_error_is_not_a_number(small_model, pair_files, tmp_path, monkeypatch):
    from pmatch_sfm.matching import pair

    monkeypatch.setattr(pair, "homography_errors", lambda homography, k0, k1: np.full(len(k0), np.nan))
    weights = small_model.save_checkpoint(tmp_path / "w.pth")
    homography = tmp_path / "H.txt"
    homography.write_text("1 0 0\n0 1 0\n0 0 1\n")
    code = main(["match", str(pair_files[0]), str(pair_files[1]), "-o", str(tmp_path / "o"),
                 "--weights", str(weights), "--num", "50", "--threshold", "0", "--working-size", "64",
                 "--max-cycle-error", "off", "--homography", str(homography)])
    assert code == 0

    def refuse(constant):
        raise ValueError(f"{constant} is not JSON")
    summary = json.loads((tmp_path / "o" / "summary.json").read_text(), parse_constant=refuse)
    assert summary["homography_median_error"] is None and summary["num_matches"] == 50


def test_train_transfer_writes_a_loadable_matcher(tmp_path, capsys):
    import torch

    from pmatch_sfm import PMatch
    from pmatch_sfm.model.config import config_to_dict, get_preset
    from pmatch_sfm.training.pmim import PMIMNet

    model = PMIMNet(get_preset("small"))
    state = {"config": config_to_dict(model.config), "state_dict": model.state_dict()}
    torch.save(state, tmp_path / "pmim.pth")
    assert main(["train", "transfer", str(tmp_path / "pmim.pth"), "-o", str(tmp_path / "m.pth")]) == 0
    matcher = PMatch.from_pretrained(tmp_path / "m.pth")
    assert matcher.metadata["include_refiners"] is True
    torch.save({"weights": 1}, tmp_path / "bad.pth")
    assert main(["train", "transfer", str(tmp_path / "bad.pth"), "-o", str(tmp_path / "m2.pth")]) == 2
    assert "not a pMIM checkpoint" in capsys.readouterr().err


def test_train_widen_grows_the_shipped_weights_into_a_correlation_layout(tmp_path, capsys):
    from pmatch_sfm import PMatch

    assert main(["train", "widen", "small-v0.10", "--preset", "small-corr2", "-o", str(tmp_path / "w.pth")]) == 0
    wide = PMatch.from_pretrained(tmp_path / "w.pth")
    assert wide.config.refiners[2].corr_radius == 2 and wide.metadata["widened_into"] == "small-corr2"
    assert wide.config.upsample_size == PMatch.from_pretrained().config.upsample_size
    assert main(["train", "widen", "small-v0.10", "--preset", "official", "-o", str(tmp_path / "x.pth")]) == 2
    assert "only adds correlation windows" in capsys.readouterr().err
    assert not (tmp_path / "x.pth").exists()


def test_train_validate_scores_weights_on_the_validation_pairs_they_were_trained_with(tmp_path, capsys):
    import dataclasses
    import json

    from pmatch_sfm import PMatch
    from pmatch_sfm.configuration import to_dict
    from pmatch_sfm.synthetic.homography_pairs import HomographyConfig
    from pmatch_sfm.training.finetune import FinetuneConfig, validate, validation_pairs

    tiny = FinetuneConfig(val_pairs=2, homography=HomographyConfig(image_size=(64, 80)))
    model = PMatch.from_preset("small").eval()
    model.save_checkpoint(tmp_path / "trained.pth", metadata={"train_config": to_dict(tiny)})
    expected = {k: round(v, 2) for k, v in validate(model, validation_pairs(tiny)).items()}
    assert main(["train", "validate", str(tmp_path / "trained.pth")]) == 0
    stored = json.loads(capsys.readouterr().out)
    assert stored == {"weights": str(tmp_path / "trained.pth"), "config": "stored", "image_size": [64, 80], **expected}

    (tmp_path / "tiny.json").write_text(json.dumps(to_dict(dataclasses.replace(tiny, seed=1))))
    model.save_checkpoint(tmp_path / "bare.pth")
    assert main(["train", "validate", str(tmp_path / "bare.pth"), "--config", str(tmp_path / "tiny.json"),
                 "--image-size", "64", "96"]) == 0
    other = json.loads(capsys.readouterr().out)
    assert other["image_size"] == [64, 96] and other["epe"] != stored["epe"]
    assert main(["train", "validate", str(tmp_path / "bare.pth")]) == 2
    assert "records no finetuning config: pass --config" in capsys.readouterr().err
    assert main(["train", "validate", str(tmp_path / "missing.pth"), "--config", "cpu-small"]) == 2
    assert "neither shipped weights" in capsys.readouterr().err


def test_a_run_stopped_before_its_first_validation_reports_no_best_checkpoint(tmp_path, capsys):
    from pmatch_sfm.cli.train import report_best

    report_best(tmp_path / "best.pth")
    assert "no best checkpoint yet" in capsys.readouterr().out
    (tmp_path / "best.pth").write_bytes(b"")
    report_best(tmp_path / "best.pth")
    assert capsys.readouterr().out.strip() == f"best checkpoint: {tmp_path / 'best.pth'}"


def test_official_settings_reach_the_loader_and_are_refused_for_our_weights(small_model, pair_files, tmp_path,
                                                                             capsys, monkeypatch):
    weights = small_model.save_checkpoint(tmp_path / "w.pth")
    args = ["match", str(pair_files[0]), str(pair_files[1]), "-o", str(tmp_path / "o"), "--weights", str(weights)]
    assert main([*args, "--official-settings", "scannet"]) == 2
    assert "carries its own inference settings" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*args, "--official-settings", "indoor"])
    assert "invalid choice: 'indoor'" in capsys.readouterr().err

    from pmatch_sfm import PMatch
    requested = []

    def from_pretrained(name, official_settings=None):
        requested.append((name, official_settings))
        raise ValueError("stop here")
    monkeypatch.setattr(PMatch, "from_pretrained", from_pretrained)
    main([*args, "--official-settings", "any-size"])
    assert requested == [(str(weights), "any-size")]


def test_reconstruct_options_default_to_the_config_and_replace_only_what_is_given():
    from pmatch_sfm.cli import build_parser
    from pmatch_sfm.cli.options import command_config
    from pmatch_sfm.matching.propagation import PropagationConfig
    from pmatch_sfm.matching.selection import SelectionConfig
    from pmatch_sfm.sfm.reconstruct import ReconstructConfig

    def parse(*options):
        return command_config(build_parser().parse_args(["reconstruct", "images", "-o", "out", *options]))
    assert parse() == ReconstructConfig()
    config = parse("--num-matches", "3000", "--subpixel", "off", "--max-cycle-error", "off", "--pairs", "my pairs.txt",
                   "--no-adjust-keypoints", "--camera-mode", "single", "--propagation", "off")
    matching = config.matching
    assert (matching.num_matches, matching.subpixel, matching.max_cycle_error) == (3000, None, None)
    assert matching.propagation is None
    assert parse("--propagation", "6,12:0.1").matching.propagation == PropagationConfig(distances=(6, 12), margin=0.1)
    assert parse("--selection", "off").matching.selection is None
    assert parse("--selection", "3:8").matching.selection == SelectionConfig(oversample=3.0, bins=8)
    assert parse("--feature-cache-mb", "64").matching.feature_cache_mb == 64
    assert config.matching.threshold == ReconstructConfig().matching.threshold
    assert (config.pairing.pairs_file, config.pairing.method) == ("my pairs.txt", "auto")
    assert config.merge.adjustment is None and config.camera.mode == "single"


def test_mapping_budget_and_screening_options():
    from pmatch_sfm.cli import build_parser
    from pmatch_sfm.cli.options import command_config
    from pmatch_sfm.matching.screening import ScreeningConfig
    from pmatch_sfm.sfm.mapping_budget import MappingBudget

    def parse(*options):
        return command_config(build_parser().parse_args(["reconstruct", "images", "-o", "out", *options]))
    assert parse().mapping.budget == MappingBudget() and parse().pairing.screening is None
    assert parse("--mapping-budget", "off").mapping.budget is None
    assert parse("--mapping-budget", "500").mapping.budget == MappingBudget(per_image=500)
    assert parse().mapping.final_adjustment and not parse("--no-final-adjustment").mapping.final_adjustment
    assert parse("--max-reprojection-error", "1.5").mapping.max_reprojection_error == 1.5
    assert parse("--screen-pairs").pairing.screening == ScreeningConfig()
    assert parse("--screen-min-inliers", "80").pairing.screening == ScreeningConfig(min_inliers=80)
    for bad in ("0", "many"):
        with pytest.raises(SystemExit):
            parse("--mapping-budget", bad)


def test_train_finetune_only_the_named_submodules(tmp_path, monkeypatch):
    from pmatch_sfm.training import finetune as ft

    seen = {}

    def finetune(run_dir, config, **kwargs):
        seen["config"] = config
        return run_dir / "best.pth"
    monkeypatch.setattr(ft, "finetune", finetune)
    assert main(["train", "finetune", "--run-dir", str(tmp_path / "run"), "--config", "cpu-small",
                 "--train-only", "refiners.2", "refiners.1", "--keep-batchnorm-statistics"]) == 0
    assert seen["config"].trainable == ("refiners.2", "refiners.1") and seen["config"].lr == 2e-4
    assert not seen["config"].batchnorm_statistics


@pytest.mark.parametrize("stage", ["finetune", "pretrain"])
def test_a_run_dir_that_is_a_file_is_refused_before_the_training_data_is_made(tmp_path, capsys, monkeypatch, stage):
    from pmatch_sfm.training import finetune, pmim

    monkeypatch.setattr(finetune, "FinetuneTask", lambda *a: pytest.fail("made training data"))
    monkeypatch.setattr(pmim, "PretrainTask", lambda *a: pytest.fail("made training data"))
    (tmp_path / "run").write_text("")
    assert main(["train", stage, "--run-dir", str(tmp_path / "run"), "--config", "cpu-small"]) == 2
    assert (f"--run-dir {tmp_path / 'run'} is a file, not a folder; name a new or an existing folder"
            in capsys.readouterr().err)


def test_the_training_loop_refuses_a_run_dir_that_is_a_file(tmp_path):
    from pmatch_sfm.training.loop import train

    (tmp_path / "run").write_text("")
    with pytest.raises(ValueError, match="--run-dir .* is a file, not a folder"):
        train(tmp_path / "run", config=None, task=None, device="cpu")
