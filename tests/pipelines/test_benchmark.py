"""``python -m pipelines.benchmark``, which the documents cite, is ``pmatch-sfm benchmark``."""

import json
import subprocess
import sys
from pathlib import Path

from pmatch_sfm.benchmarks.config import BenchmarkConfig
from pmatch_sfm.configuration import to_dict

ROOT = Path(__file__).resolve().parents[2]


def test_the_entry_point_takes_the_commands_options():
    done = subprocess.run([sys.executable, "-m", "pipelines.benchmark", "--suites", "real", "--methods", "sift",
                           "--quick", "--print-config"], cwd=ROOT, capture_output=True, text=True, check=True)
    assert json.loads(done.stdout) == to_dict(BenchmarkConfig(suites=("real",), methods=("sift",), quick=True))
