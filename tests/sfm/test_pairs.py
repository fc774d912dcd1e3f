import re

import numpy as np
import pytest

from pmatch_sfm.sfm.pairs import (
    exhaustive_pairs,
    read_pairs,
    retrieval_pairs,
    sequential_pairs,
    unique_pairs,
    write_pairs,
)

NAMES = [f"f{i}.jpg" for i in range(6)]


def test_exhaustive_has_every_pair_once():
    pairs = exhaustive_pairs(NAMES)
    assert len(pairs) == 15 and len({frozenset(p) for p in pairs}) == 15


def test_sequential_window_and_loop_closure():
    assert sequential_pairs(NAMES, window=1) == [(NAMES[i], NAMES[i + 1]) for i in range(5)]
    closing = sequential_pairs(NAMES, window=1, loop_closure=2)
    # Loop-closure partners of every frame: frames 0 and 3, when more than the window away.
    extra = {(0, 3), (1, 3), (0, 2), (0, 4), (0, 5), (3, 5)}
    assert set(closing) == set(sequential_pairs(NAMES, window=1)) | {(NAMES[i], NAMES[j]) for i, j in extra}
    assert len(closing) == len(unique_pairs(closing))


def test_retrieval_picks_the_most_similar():
    # Two groups of images with orthogonal descriptors: pairs stay inside the groups.
    descriptors = np.array([[1, 0], [0.9, 0.1], [1, 0.05], [0, 1], [0.1, 0.9], [0.05, 1]], float)
    pairs = retrieval_pairs(NAMES, descriptors, top_k=2)
    group = {n: i // 3 for i, n in enumerate(NAMES)}
    assert all(group[a] == group[b] for a, b in pairs)
    assert len(pairs) == 6


def test_pairs_file_round_trip_and_errors(tmp_path):
    path = write_pairs(tmp_path / "pairs.txt", [("a/x.jpg", "b/ü.jpg"), ("a/x.jpg", "c.png")])
    assert read_pairs(path, known=["a/x.jpg", "b/ü.jpg", "c.png"]) == [("a/x.jpg", "b/ü.jpg"), ("a/x.jpg", "c.png")]
    with pytest.raises(ValueError, match="not one of the images"):
        read_pairs(path, known=["a/x.jpg"])
    (tmp_path / "bad.txt").write_text("# comment\n\na.jpg b.jpg c.jpg\n")
    with pytest.raises(ValueError, match="bad.txt:3"):
        read_pairs(tmp_path / "bad.txt")
    with pytest.raises(FileNotFoundError):
        read_pairs(tmp_path / "missing.txt")
    with pytest.raises(ValueError, match="tabs or line breaks"):
        write_pairs(tmp_path / "p.txt", [("a\tb.jpg", "c.jpg")])


def test_names_with_spaces_go_into_a_tab_separated_pairs_file(tmp_path):
    pairs = [("my photos/a b.jpg", "c.jpg"), ("c.jpg", " d .jpg")]
    path = write_pairs(tmp_path / "pairs.txt", pairs)
    assert path.read_text() == "my photos/a b.jpg\tc.jpg\nc.jpg\t d .jpg\n"
    assert read_pairs(path, known=["my photos/a b.jpg", "c.jpg", " d .jpg"]) == pairs
    assert write_pairs(tmp_path / "plain.txt", [("a.jpg", "b.jpg")]).read_text() == "a.jpg b.jpg\n"  # COLMAP's


def test_self_pairs_and_repeats_are_dropped_with_a_warning(tmp_path, caplog):
    path = tmp_path / "pairs.txt"
    path.write_text("a.jpg a.jpg\na.jpg b.jpg\nb.jpg a.jpg\nb.jpg c.jpg\n")
    assert read_pairs(path) == [("a.jpg", "b.jpg"), ("b.jpg", "c.jpg")]
    assert (f"the pairs file {path}: dropped 1 self-pair(s) (an image with itself) and 1 repeated pair(s); "
            "2 pair(s) left") in caplog.text
    path.write_text("a.jpg a.jpg\n# a comment\nb.jpg\tb.jpg\n")
    with pytest.raises(ValueError, match="lists only self-pairs \\(an image with itself\\), which are dropped"):
        read_pairs(path)


def test_a_pairs_file_that_is_not_utf8_is_named(tmp_path):
    path = tmp_path / "latin1.txt"
    path.write_bytes("caf\xe9.jpg b.jpg\n".encode("latin-1"))
    expected = f"the pairs file {re.escape(str(path))} is not UTF-8 text .*; save it as UTF-8"
    with pytest.raises(ValueError, match=expected):
        read_pairs(path)
