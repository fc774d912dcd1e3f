"""The README's main command on the bundled example, with the shipped weights (slow: minutes)."""

import json
from pathlib import Path

import pytest

from pmatch_sfm.cli import main

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "scene"


@pytest.mark.slow
def test_readme_command_runs_on_the_bundled_example(tmp_path):
    assert main(["reconstruct", str(EXAMPLE / "images"), "-o", str(tmp_path / "out"),
                 "--ground-truth", str(EXAMPLE / "ground_truth")]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["registered_images"] >= 2 and "ground_truth" in summary


@pytest.mark.slow
def test_shipped_weights_register_the_example_within_half_a_degree(tmp_path):
    """Issue 7's target; small-v0.10 with the sub-pixel refinement, shared cameras and the keypoint
    adjustment measured 0.050 deg (README command) and 0.051 deg (benchmark run); small-v0.9 0.080
    and 0.072 deg."""
    assert main(["reconstruct", str(EXAMPLE / "images"), "-o", str(tmp_path / "out"),
                 "--ground-truth", str(EXAMPLE / "ground_truth")]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["registered_images"] == 8
    assert summary["ground_truth"]["median_rotation_error_deg"] < 0.5
