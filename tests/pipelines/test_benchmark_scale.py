"""The scale benchmark's run harness: each run's own peak memory (the runs themselves are benchmarks)."""

import sys

import numpy as np

from pipelines.benchmark_scale import run_command


def test_a_run_s_peak_memory_is_its_own_not_the_harness_s(tmp_path, monkeypatch):
    (tmp_path / "allocate.py").write_text("import sys\nblock = b'x' * (int(sys.argv[1]) * 2**20)\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    held = np.ones(400 * 2**20 // 8)  # the harness holds 400 MiB while the run starts
    status, _, peak = run_command([sys.executable, "-m", "allocate", "100"], tmp_path / "allocate.log", None)
    assert held[-1] == 1 and status == 0
    assert 100 < peak < 250  # the run's 100 MiB and the interpreter, not the harness's 400


def test_a_run_stopped_at_the_timeout_has_no_status_and_no_peak(tmp_path, monkeypatch):
    (tmp_path / "wait.py").write_text("import time\ntime.sleep(60)\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    status, wall, peak = run_command([sys.executable, "-m", "wait"], tmp_path / "wait.log", 1.0)
    assert status is None and peak is None and wall < 30
