"""Which image pairs to match: exhaustive, sequential, retrieval, or from a file.

A pairs file has one pair per line: two image names (relative to the image root,
``/``-separated) separated by a tab, or by white space when neither name holds any (COLMAP's
format, which :func:`write_pairs` writes whenever it can). Lines starting with ``#`` and blank
lines are ignored. Every list returned here has each unordered pair once, in a stable
order, and never pairs an image with itself.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ..matching.types import Pair

logger = logging.getLogger(__name__)


def unique_pairs(pairs: Iterable[Pair]) -> list[Pair]:
    """Drop self-pairs and repeats (in either order), keeping the first occurrence."""
    seen: set[frozenset[str]] = set()
    out = []
    for a, b in pairs:
        key = frozenset((a, b))
        if a != b and key not in seen:
            seen.add(key)
            out.append((a, b))
    return out


def exhaustive_pairs(names: Sequence[str]) -> list[Pair]:
    """All ``n (n - 1) / 2`` pairs."""
    return [(names[i], names[j]) for i in range(len(names)) for j in range(i + 1, len(names))]


def sequential_pairs(names: Sequence[str], window: int = 5, loop_closure: int = 0) -> list[Pair]:
    """Pairs of frames at most ``window`` apart in ``names``' order (a video).

    With ``loop_closure`` > 0, each frame is also paired with ``loop_closure`` frames spread
    evenly over the rest of the sequence, so that returning to a place can be recognised.
    """
    if window < 1:
        raise ValueError(f"window must be at least 1, got {window}")
    n = len(names)
    pairs = [(names[i], names[j]) for i in range(n) for j in range(i + 1, min(n, i + window + 1))]
    if loop_closure > 0:
        for i in range(n):
            for j in np.linspace(0, n, loop_closure, endpoint=False).astype(int):
                if abs(int(j) - i) > window:
                    pairs.append((names[min(i, j)], names[max(i, j)]))
    return unique_pairs(pairs)


def retrieval_pairs(names: Sequence[str], descriptors: np.ndarray, top_k: int) -> list[Pair]:
    """Each image with its ``top_k`` most similar others by cosine similarity of global descriptors.

    Args:
        names: the image names.
        descriptors: ``(n, D)`` one descriptor per name, any norm.
        top_k: neighbours per image.
    """
    if len(descriptors) != len(names):
        raise ValueError(f"{len(descriptors)} descriptors for {len(names)} images")
    if top_k < 1:
        raise ValueError(f"top_k must be at least 1, got {top_k}")
    unit = descriptors / np.linalg.norm(descriptors, axis=1, keepdims=True).clip(min=1e-12)
    similarity = unit @ unit.T
    np.fill_diagonal(similarity, -np.inf)
    k = min(top_k, len(names) - 1)
    chosen = {(min(i, int(j)), max(i, int(j))) for i in range(len(names))
              for j in np.argsort(-similarity[i], kind="stable")[:k]}
    return [(names[i], names[j]) for i, j in sorted(chosen)]


def _has_space(name: str) -> bool:
    return any(c.isspace() for c in name)


def write_pairs(path: Path, pairs: Iterable[Pair]) -> Path:
    """Write a pairs file: one ``name0 name1`` line per pair, tab-separated if a name has spaces.

    Args:
        path: the file to write.
        pairs: ``(name0, name1)`` image names.

    Returns:
        ``path``.

    Raises:
        ValueError: a name holds a tab or a line break.
    """
    pairs = list(pairs)
    if any(c in a + b for a, b in pairs for c in "\t\n\r"):
        raise ValueError("image names with tabs or line breaks cannot go into a pairs file")
    separator = "\t" if any(_has_space(a) or _has_space(b) for a, b in pairs) else " "
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{a}{separator}{b}\n" for a, b in pairs), encoding="utf-8")
    return path


def read_pairs(path: Path, known: Iterable[str] | None = None) -> list[Pair]:
    """Pairs of a pairs file; with ``known``, every name must be one of them.

    Args:
        path: the pairs file.
        known: the image names a pair may use (``None``: any).

    Returns:
        The pairs, each unordered pair once; self-pairs and repeats are dropped with a warning.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not UTF-8 text, a line without exactly two names, an unknown
            name (with its line number), or only self-pairs.
    """
    if not Path(path).is_file():
        raise FileNotFoundError(f"pairs file not found: {path}")
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ValueError(f"the pairs file {path} is not UTF-8 text (invalid byte at offset {error.start}); "
                         "save it as UTF-8") from error
    names = set(known) if known is not None else None
    pairs = []
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.strip("\r\n").split("\t") if "\t" in line else line.split()
        if len(fields) != 2:
            raise ValueError(f"{path}:{number}: expected two image names, got {len(fields)} fields")
        for name in fields:
            if names is not None and name not in names:
                raise ValueError(f"{path}:{number}: {name!r} is not one of the images (names are "
                                 "relative to the image folder)")
        pairs.append((fields[0], fields[1]))
    return _without_repeats(path, pairs)


def _without_repeats(path: Path, pairs: list[Pair]) -> list[Pair]:
    """``unique_pairs(pairs)``, saying how many self-pairs and repeats of the pairs file ``path`` were dropped.

    Raises:
        ValueError: the file lists only self-pairs.
    """
    kept = unique_pairs(pairs)
    self_pairs = sum(a == b for a, b in pairs)
    if self_pairs and not kept:
        raise ValueError(f"the pairs file {path} lists only self-pairs (an image with itself), which are dropped; "
                         "list pairs of two different images")
    repeats = len(pairs) - self_pairs - len(kept)
    dropped = [f"{self_pairs} self-pair(s) (an image with itself)"] * bool(self_pairs)
    dropped += [f"{repeats} repeated pair(s)"] * bool(repeats)
    if dropped:
        logger.warning("the pairs file %s: dropped %s; %d pair(s) left", path, " and ".join(dropped), len(kept))
    return kept
