"""Benchmark results of several checkpoints drawn against their training step."""

import json

import pytest

from scripts.experiments.plot_benchmark_history import main, plot, read_point


def _benchmark(path, rows):
    path.write_text(json.dumps({"results": {"real": rows, "homography": []}}))
    return path


def test_the_motorcycle_rows_of_a_method_and_of_sift_are_read_and_drawn(tmp_path):
    first = _benchmark(tmp_path / "a.json", [
        {"method": "pmatch", "pair": "motorcycle", "@1px": 20.0, "@3px": 60.0, "dense_pck3px": 50.0},
        {"method": "pmatch", "pair": "graf1-graf3", "@1px": 99.0, "@3px": 99.0}])
    second = _benchmark(tmp_path / "b.json", [
        {"method": "pmatch:c.pth", "pair": "motorcycle", "@1px": 61.0, "@3px": 79.0, "@3px_near_edges": 73.0,
         "@3px_off_edges": 95.0, "seconds": 1.0},
        {"method": "sift", "pair": "motorcycle", "@1px": 87.0, "@3px": 95.0}])
    early = read_point(100, first, "pmatch", "v1")
    late = read_point(300, second, "pmatch:c.pth", "v2")
    assert early.values == {"@1px": 20.0, "@3px": 60.0, "dense_pck3px": 50.0} and early.sift == {}
    assert late.values == {"@1px": 61.0, "@3px": 79.0, "@3px_near_edges": 73.0, "@3px_off_edges": 95.0}
    assert late.sift == {"@1px": 87.0, "@3px": 95.0}
    assert plot([late, early], tmp_path / "stall.png").stat().st_size > 0
    with pytest.raises(ValueError, match=r"no motorcycle result for 'sift'; it has \['pmatch'\]"):
        read_point(100, first, "sift", "x")


def test_bad_points_are_usage_errors(tmp_path, capsys):
    path = _benchmark(tmp_path / "a.json", [{"method": "pmatch", "pair": "motorcycle", "@1px": 1.0, "@3px": 2.0}])
    for point in (["x", str(path), "pmatch", "v"], ["1", str(tmp_path / "missing.json"), "pmatch", "v"],
                  ["1", str(path), "sift", "v"]):
        with pytest.raises(SystemExit):
            main(["--point", *point, "-o", str(tmp_path / "p.png")])
    assert "STEP must be a step number" in capsys.readouterr().err
