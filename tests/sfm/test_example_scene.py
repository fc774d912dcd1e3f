"""The README's main command on the bundled example, with the shipped weights (slow: minutes)."""

from pathlib import Path

import pytest

from pmatch_sfm.cli import main

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "scene"


@pytest.mark.slow
def test_bundled_example_reconstructs_with_the_shipped_weights(tmp_path, capsys):
    assert main(["reconstruct", str(EXAMPLE / "images"), "-o", str(tmp_path / "out"),
                 "--ground-truth", str(EXAMPLE / "ground_truth")]) == 0
    assert "8/8 images registered" in capsys.readouterr().out
