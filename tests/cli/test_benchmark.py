"""``pmatch-sfm benchmark``: its options, usage errors before any work, and a tiny run."""

from __future__ import annotations

import json

import pytest
import torch

from pmatch_sfm.benchmarks.config import BenchmarkConfig
from pmatch_sfm.cli import main
from pmatch_sfm.configuration import to_dict


def test_help_lists_the_options_and_how_to_compare_a_checkpoint(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["benchmark", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert exit_.value.code == 0
    assert "--suites SUITE [SUITE ...]" in text and "(default: real homography pose sfm speed)" in text
    assert "--methods METHOD [METHOD ...]" in text and "pmatch:CHECKPOINT" in text
    assert "--quick" in text and "--no-adjust-keypoints" in text and "(default: 40)" in text


@pytest.mark.parametrize(("option", "values", "message"), [
    ("--methods", ["sift", "superpoint"], "unknown method 'superpoint'"),
    ("--methods", ["pmatch-subpixel:wide"], "pmatch-subpixel:wide"),
    ("--suites", ["speed", "poses"], "invalid choice: 'poses'"),
])
def test_a_bad_method_or_suite_is_a_usage_error_before_any_work(tmp_path, capsys, monkeypatch, option, values,
                                                                 message):
    monkeypatch.setattr("pmatch_sfm.benchmarks.run.run_benchmark", lambda *args, **kwargs: pytest.fail("ran"))
    with pytest.raises(SystemExit) as exit_:
        main(["benchmark", "-o", str(tmp_path / "out"), option, *values])
    assert exit_.value.code == 2
    error = capsys.readouterr().err
    assert f"argument {option}" in error and message in error
    assert not (tmp_path / "out").exists()


def test_a_config_that_cannot_run_is_a_usage_error(tmp_path, capsys):
    assert main(["benchmark", "-o", str(tmp_path / "out"), "--pose-pairs", "0"]) == 2
    assert "pose_pairs must be at least 1" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_options_and_a_config_file_give_the_config(tmp_path, capsys):
    assert main(["benchmark", "--suites", "real", "pose", "--methods", "pmatch", "pmatch:runs/a/best.pth", "sift",
                 "--quick", "--no-adjust-keypoints", "--scannet", "root", "test.npz", "intrinsics.npz",
                 "--print-config"]) == 0
    printed = json.loads(capsys.readouterr().out)
    expected = BenchmarkConfig(suites=("real", "pose"), methods=("pmatch", "pmatch:runs/a/best.pth", "sift"),
                               quick=True, adjust_keypoints=False, scannet=("root", "test.npz", "intrinsics.npz"))
    assert printed == to_dict(expected)
    path = tmp_path / "benchmark.toml"
    path.write_text('suites = ["speed"]\nmethods = ["sift"]\nthreads = 1\n')
    assert main(["benchmark", "--config", str(path), "--quick", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out) == to_dict(BenchmarkConfig(suites=("speed",), methods=("sift",),
                                                                          quick=True, threads=1))


def test_a_tiny_run_writes_the_report(tmp_path, capsys):
    pytest.importorskip("skimage")
    threads = torch.get_num_threads()
    output = tmp_path / "out"
    assert main(["benchmark", "--suites", "speed", "--methods", "sift", "--quick", "--threads", "1",
                 "-o", str(output)]) == 0
    printed = capsys.readouterr().out
    assert "### speed" in printed and f"results: {output / 'benchmark.json'}" in printed
    report = json.loads((output / "benchmark.json").read_text())
    assert report["config"]["methods"] == ["sift"] and report["config"]["quick"] is True
    [row] = report["results"]["speed"]
    assert row["method"] == "sift" and row["seconds_per_pair"] > 0
    assert "| sift |" in (output / "benchmark.md").read_text()
    assert torch.get_num_threads() == threads
