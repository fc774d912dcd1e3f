"""The documents' generated results tables match the benchmark runs they cite.

`scripts/release/doc_tables.py` rebuilds every block between `<!-- table: SOURCES -->` and
`<!-- end table -->` (and the saved command output between `<!-- output: ... -->` markers) from
the named files; these tests fail when a document and its sources disagree.
"""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "release" / "doc_tables.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("release_doc_tables", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while it loads
    spec.loader.exec_module(module)
    return module


doc_tables = _load_script()


def _copy_documents_and_sources(target: Path) -> None:
    """The documents and every file their markers name, at the same paths under ``target``."""
    for document in doc_tables.DOCUMENTS:
        text = (ROOT / document).read_text(encoding="utf-8")
        (target / document).parent.mkdir(parents=True, exist_ok=True)
        (target / document).write_text(text, encoding="utf-8")
        for match in doc_tables.BLOCK.finditer(text):
            for source in match["sources"].split():
                (target / source).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(ROOT / source, target / source)


def test_every_generated_block_matches_its_sources():
    diffs = doc_tables.differences(ROOT)
    assert not diffs, "run python scripts/release/doc_tables.py:\n" + "\n".join(diffs.values())


def test_every_registered_table_is_marked_in_its_document():
    for table in doc_tables.TABLES:
        text = (ROOT / table.document).read_text(encoding="utf-8")
        assert f"<!-- table: {' '.join(table.sources)} -->" in text, (table.document, table.sources)
        for source in table.sources:
            assert (ROOT / source).is_file(), source


def test_check_exits_zero_on_the_repository():
    result = subprocess.run([sys.executable, str(SCRIPT), "--check"], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_a_changed_json_value_fails_the_check_and_a_rewrite_restores_agreement(tmp_path):
    _copy_documents_and_sources(tmp_path)
    assert subprocess.run([sys.executable, str(SCRIPT), "--check", "--root", str(tmp_path)]).returncode == 0

    run_path = tmp_path / doc_tables.SFM_RUN
    run = json.loads(run_path.read_text(encoding="utf-8"))
    room = next(r for r in run["results"]["sfm"] if r["scene"] == "room" and r["method"] == "pmatch")
    room["median_rotation_deg"] = 0.123
    run_path.write_text(json.dumps(run), encoding="utf-8")

    diffs = doc_tables.differences(tmp_path)
    assert set(diffs) == {doc_tables.README, doc_tables.MODEL_CARD}
    check = subprocess.run([sys.executable, str(SCRIPT), "--check", "--root", str(tmp_path)],
                           capture_output=True, text=True)
    assert check.returncode == 1 and "0.123 deg" in check.stdout

    assert sorted(doc_tables.rewrite(tmp_path)) == sorted([doc_tables.README, doc_tables.MODEL_CARD])
    assert not doc_tables.differences(tmp_path)
    assert "| room (8 views) | 0.123 deg," in (tmp_path / doc_tables.README).read_text(encoding="utf-8")


def test_a_changed_first_run_fails_the_check(tmp_path):
    _copy_documents_and_sources(tmp_path)
    summary_path = tmp_path / doc_tables.FIRST_RUN
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    summary["ground_truth"]["median_rotation_error_deg"] = 0.6
    summary_path.write_text(json.dumps(summary), encoding="utf-8")
    diffs = doc_tables.differences(tmp_path)
    assert set(diffs) == {doc_tables.README, doc_tables.MODEL_CARD}
    assert "0.600 deg" in diffs[doc_tables.README]
    assert "(not met)" in diffs[doc_tables.MODEL_CARD]  # the model card's SfM target

    output_path = tmp_path / doc_tables.FIRST_RUN_OUTPUT
    output_path.write_text(output_path.read_text(encoding="utf-8").replace("8/8", "7/8", 1), encoding="utf-8")
    assert "7/8 images registered" in doc_tables.differences(tmp_path)[doc_tables.README]


def test_a_marker_naming_an_unregistered_source_is_an_error(tmp_path):
    _copy_documents_and_sources(tmp_path)
    readme = tmp_path / doc_tables.README
    text = readme.read_text(encoding="utf-8")
    renamed = text.replace(f"<!-- table: {doc_tables.SFM_RUN} ", "<!-- table: benchmark_results/other/benchmark.json ")
    assert renamed != text
    readme.write_text(renamed, encoding="utf-8")
    with pytest.raises(doc_tables.DocTableError, match="no registered table"):
        doc_tables.differences(tmp_path)
    check = subprocess.run([sys.executable, str(SCRIPT), "--check", "--root", str(tmp_path)],
                           capture_output=True, text=True)
    assert check.returncode == 2


def test_a_removed_marker_is_an_error(tmp_path):
    _copy_documents_and_sources(tmp_path)
    card = tmp_path / doc_tables.MODEL_CARD
    card.write_text(re.sub(r"<!-- (end )?table[^>]*-->\n", "", card.read_text(encoding="utf-8")), encoding="utf-8")
    with pytest.raises(doc_tables.DocTableError, match="no marker"):
        doc_tables.differences(tmp_path)
