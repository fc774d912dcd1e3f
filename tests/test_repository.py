"""The repository stays small to clone and its tracked text speaks to users.

These checks read git's index, so they run only in a git checkout (skipped in an installed copy).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIMIT_BYTES = 10 * 1024 * 1024
# Training state may be tracked only as one active run's resumable checkpoint.
RUN_CHECKPOINT = re.compile(r"runs/[^/]+/last\.pth")


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout


def _in_git_checkout() -> bool:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        return False
    try:
        _git("rev-parse", "--is-inside-work-tree")
    except (subprocess.CalledProcessError, OSError):
        return False
    return True


pytestmark = pytest.mark.skipif(not _in_git_checkout(), reason="not a git checkout")


def _tracked_sizes() -> dict[str, int]:
    """Size in bytes of every tracked file as staged in the index."""
    sizes = {}
    entries = [line.split("\t", 1) for line in _git("ls-files", "--stage").splitlines() if "\t" in line]
    objects = [meta.split()[1] for meta, _ in entries]
    if not objects:
        return sizes
    batch = subprocess.run(["git", "cat-file", "--batch-check=%(objectsize)"], cwd=ROOT, check=True,
                           capture_output=True, text=True, input="\n".join(objects) + "\n").stdout.split()
    for (_, path), size in zip(entries, batch, strict=True):
        sizes[path] = int(size)
    return sizes


def test_no_large_tracked_files_outside_the_shipped_weights():
    large = {path: size for path, size in _tracked_sizes().items() if size > LIMIT_BYTES}
    runs = [path for path in large if RUN_CHECKPOINT.fullmatch(path)]
    assert len(runs) <= 1, f"at most one active run's last.pth may be tracked, found {runs}"
    others = sorted(path for path in large if not path.startswith("pmatch_sfm/weights/") and path not in runs)
    assert not others, f"tracked files over 10 MB outside pmatch_sfm/weights/: {others}"


def test_only_the_active_run_is_tracked_under_runs():
    tracked = [path for path in _tracked_sizes() if path.startswith("runs/")]
    run_dirs = {path.split("/")[1] for path in tracked}
    assert len(run_dirs) <= 1, f"files of several runs are tracked: {sorted(run_dirs)}"
    allowed = {"last.pth", "log.jsonl"}
    extra = [path for path in tracked if path.split("/")[-1] not in allowed]
    assert not extra, f"only an active run's last.pth and log.jsonl may be tracked, found {extra}"


def test_tracked_text_does_not_refer_to_how_the_project_was_made():
    # Built from parts so that this file does not match its own patterns.
    pattern = "|".join(["sess" + "ions? [0-9]", "iss" + "ue [0-9]", "closing" + " note", "shared" + "/docs"])
    result = subprocess.run(["git", "grep", "-niE", pattern], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 1, "tracked files refer to working notes:\n" + result.stdout[:2000]


# The front pages stay short: details belong in docs/, history in CHANGELOG.md and docs/training-log.md.
LINE_LIMITS = {"README.md": 210, "pmatch_sfm/weights/MODEL_CARD.md": 150}


@pytest.mark.parametrize("document", sorted(LINE_LIMITS))
def test_front_pages_stay_within_their_line_limits(document):
    lines = len((ROOT / document).read_text(encoding="utf-8").splitlines())
    assert lines <= LINE_LIMITS[document], f"{document} has {lines} lines, at most {LINE_LIMITS[document]}"
