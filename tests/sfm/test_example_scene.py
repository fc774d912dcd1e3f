"""The README's main command on the bundled example, with the shipped weights (slow: minutes)."""

import json
from pathlib import Path

import pytest

from pmatch_sfm.cli import main

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "scene"


@pytest.fixture(scope="module")
def example_summary(tmp_path_factory) -> dict:
    """``summary.json`` of the README's main command, run once for the tests of this module."""
    out = tmp_path_factory.mktemp("example") / "out"
    assert main(["reconstruct", str(EXAMPLE / "images"), "-o", str(out), "--ground-truth",
                 str(EXAMPLE / "ground_truth")]) == 0
    return json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_readme_command_reports_against_the_ground_truth(example_summary):
    assert example_summary["registered_images"] >= 2 and "ground_truth" in example_summary


@pytest.mark.slow
def test_shipped_weights_register_the_example_within_half_a_degree(example_summary):
    """The accuracy target; small-v0.10 with the sub-pixel refinement, shared cameras and the keypoint
    adjustment measured 0.050 deg (README command) and 0.051 deg (benchmark run); small-v0.9 0.080
    and 0.072 deg."""
    assert example_summary["registered_images"] == 8
    assert example_summary["ground_truth"]["median_rotation_error_deg"] < 0.5


@pytest.mark.slow
def test_held_out_views_localize_and_unrelated_photos_or_noise_do_not(tmp_path):
    import shutil

    import cv2
    import numpy as np
    from skimage import data

    images, queries = tmp_path / "images", tmp_path / "queries"
    images.mkdir()
    queries.mkdir()
    held_out = {"view_03.jpg", "view_06.jpg"}
    for path in sorted((EXAMPLE / "images").iterdir()):
        shutil.copyfile(path, (queries if path.name in held_out else images) / path.name)
    cv2.imwrite(str(queries / "astronaut.jpg"), data.astronaut()[..., ::-1])
    cv2.imwrite(str(queries / "noise.png"), np.random.default_rng(0).integers(0, 256, (480, 640, 3), np.uint8))
    assert main(["reconstruct", str(images), "-o", str(tmp_path / "run")]) == 0
    assert main(["localize", "--model", str(tmp_path / "run" / "sparse" / "0"), "--images", str(images),
                 "--queries", str(queries), "-o", str(tmp_path / "poses.txt"), "--top-k", "3"]) == 0
    log = {entry["name"]: entry for entry in json.loads((tmp_path / "poses.json").read_text())}
    assert {name for name, entry in log.items() if entry["qvec"] is not None} == held_out
    assert log["astronaut.jpg"]["failure"] and log["noise.png"]["failure"]
