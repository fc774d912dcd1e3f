"""``pmatch-sfm reconstruct`` keeps COLMAP's information lines out of the terminal unless ``-v``."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pycolmap

from pmatch_sfm.log import colmap_verbosity, set_colmap_verbosity

ROOT = Path(__file__).resolve().parents[2]
# A glog information line: severity letter, date, time, e.g. "I20261217 17:43:22.526140 ...".
GLOG_INFO = re.compile(r"(?<![A-Za-z0-9])I\d{8} \d{2}:\d{2}:\d{2}")


def _reconstruct(image_dir: Path, output: Path, *extra: str) -> str:
    """Runs the command in a fresh process (glog writes to file descriptor 2 from C++)."""
    command = [sys.executable, "-m", "pmatch_sfm.cli", "reconstruct", str(image_dir), "-o", str(output),
               "--matcher", "sift", *extra]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout + result.stderr


def test_reconstruct_prints_no_colmap_information_lines_unless_verbose(scene_dir, tmp_path):
    image_dir, _, _ = scene_dir
    quiet = _reconstruct(image_dir, tmp_path / "quiet")
    assert not GLOG_INFO.search(quiet), quiet[:2000]
    assert "images registered" in quiet  # the summary still shows
    verbose = _reconstruct(image_dir, tmp_path / "verbose", "-v")
    assert GLOG_INFO.search(verbose)


def test_colmap_verbosity_is_restored_after_the_block():
    before = pycolmap.logging.minloglevel
    with colmap_verbosity(False):
        assert pycolmap.logging.minloglevel == 1
    assert pycolmap.logging.minloglevel == before
    assert set_colmap_verbosity(True) and pycolmap.logging.minloglevel == 0
    pycolmap.logging.minloglevel = before
