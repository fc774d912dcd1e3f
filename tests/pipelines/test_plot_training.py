"""The lineage of a training run started from another run's checkpoint (``train finetune --init``)."""

import json

import pytest

from pipelines.plot_training import plot, read_lineage


def _write_log(run_dir, train_steps, validation_steps, seconds):
    run_dir.mkdir(parents=True, exist_ok=True)
    records = [{"step": s, "seconds_per_step": seconds, "total": 1.0 / s} for s in train_steps]
    records += [{"step": s, "validation": {"pck@1": s / 10, "pck@3": s / 5}} for s in validation_steps]
    (run_dir / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in sorted(records, key=lambda r: r["step"])))
    return run_dir / "log.jsonl"


def test_a_branch_continues_its_parent_up_to_the_step_it_started_from(tmp_path):
    _write_log(tmp_path / "low", range(10, 101, 10), [50, 100], seconds=2.0)
    branch = _write_log(tmp_path / "high", range(10, 31, 10), [30], seconds=6.0)
    first, second = read_lineage(branch, [(tmp_path / "low", 55)])
    assert (first.run, first.start, first.end) == ("low", 0, 55)
    assert (second.run, second.start, second.end) == ("high", 55, 85)
    assert [r["step"] for r in first.train] == [10, 20, 30, 40, 50]
    assert [r["step"] for r in first.validation] == [50]
    assert [r["step"] for r in second.train] == [65, 75, 85]
    assert second.validation[0]["step"] == 85 and second.validation[0]["validation"]["pck@3"] == 6
    assert first.wall_hours == pytest.approx(55 * 2.0 / 3600)  # the last rate covers steps 51-55
    assert second.wall_hours == pytest.approx(30 * 6.0 / 3600)
    assert first.image_size is None  # no last.pth in these folders
    assert plot([first, second], tmp_path / "curves.png").stat().st_size > 0


def test_a_lineage_of_three_runs_counts_each_parent_step_in_its_own_log(tmp_path):
    _write_log(tmp_path / "low", range(10, 101, 10), [100], seconds=2.0)
    _write_log(tmp_path / "high", range(10, 51, 10), [20, 40], seconds=6.0)
    last = _write_log(tmp_path / "scenes", range(10, 31, 10), [30], seconds=8.0)
    first, second, third = read_lineage(last, [(tmp_path / "low", 100), (tmp_path / "high", 20)])
    assert [(s.run, s.start, s.end) for s in (first, second, third)] == [
        ("low", 0, 100), ("high", 100, 120), ("scenes", 120, 150)]
    assert [r["step"] for r in second.train] == [110, 120]
    assert [r["step"] for r in second.validation] == [120]  # its step-40 validation is past the branch
    assert [r["step"] for r in third.train] == [130, 140, 150]
    assert third.wall_hours == pytest.approx(30 * 8.0 / 3600)
    with pytest.raises(ValueError, match=r"high logged steps up to 50.*in 1\.\.50, got 60"):
        read_lineage(last, [(tmp_path / "low", 100), (tmp_path / "high", 60)])


def test_a_run_that_logged_no_training_steps_took_no_time(tmp_path):
    _write_log(tmp_path / "low", range(10, 101, 10), [100], seconds=2.0)
    branch = _write_log(tmp_path / "high", [], [], seconds=6.0)
    _, second = read_lineage(branch, [(tmp_path / "low", 100)])
    assert (second.start, second.end, second.wall_hours) == (100, 100, 0.0)


def test_a_parent_step_outside_its_log_is_refused(tmp_path):
    _write_log(tmp_path / "low", range(10, 101, 10), [50, 100], seconds=2.0)
    branch = _write_log(tmp_path / "high", [10], [], seconds=6.0)
    for step in (0, 101):
        with pytest.raises(ValueError, match=r"logged steps up to 100.*in 1\.\.100"):
            read_lineage(branch, [(tmp_path / "low", step)])
    (single,) = read_lineage(tmp_path / "low" / "log.jsonl")
    assert (single.start, single.end, len(single.train)) == (0, 100, 10)
