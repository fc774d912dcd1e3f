"""The lineage of a training run started from another run's checkpoint (``train finetune --init``)."""

import json

import pytest

from pipelines.plot_training import plot, read_lineage


def _write_log(path, train_steps, validation_steps, seconds):
    path.parent.mkdir(parents=True, exist_ok=True)
    records = [{"step": s, "seconds_per_step": seconds, "total": 1.0 / s} for s in train_steps]
    records += [{"step": s, "validation": {"pck@1": s / 10, "pck@3": s / 5}} for s in validation_steps]
    path.write_text("".join(json.dumps(r) + "\n" for r in sorted(records, key=lambda r: r["step"])))


def test_a_branch_continues_its_parent_up_to_the_step_it_started_from(tmp_path):
    parent, branch = tmp_path / "low" / "log.jsonl", tmp_path / "high" / "log.jsonl"
    _write_log(parent, range(10, 101, 10), [50, 100], seconds=2.0)
    _write_log(branch, range(10, 31, 10), [30], seconds=6.0)
    first, second = read_lineage(branch, (parent, 50))
    assert (first.run, first.start, second.run, second.start) == ("low", 0, "high", 50)
    assert [r["step"] for r in first.train] == [10, 20, 30, 40, 50]
    assert [r["step"] for r in first.validation] == [50]
    assert [r["step"] for r in second.train] == [60, 70, 80]
    assert second.validation[0]["step"] == 80 and second.validation[0]["validation"]["pck@3"] == 6
    assert first.wall_hours == pytest.approx(50 * 2.0 / 3600)
    assert second.wall_hours == pytest.approx(30 * 6.0 / 3600)
    assert plot([first, second], tmp_path / "curves.png").stat().st_size > 0


def test_a_parent_step_without_a_checkpoint_is_refused(tmp_path):
    parent, branch = tmp_path / "low" / "log.jsonl", tmp_path / "high" / "log.jsonl"
    _write_log(parent, range(10, 101, 10), [50, 100], seconds=2.0)
    _write_log(branch, [10], [], seconds=6.0)
    with pytest.raises(ValueError, match="no validation at step 60"):
        read_lineage(branch, (parent, 60))
    (single,) = read_lineage(parent)
    assert single.start == 0 and len(single.train) == 10
