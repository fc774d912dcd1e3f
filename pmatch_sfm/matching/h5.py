"""HDF5 layout of sparse matches: one group per image pair.

Group ``pair_key(name0, name1)`` holds

* ``keypoints0`` ``(N, 2)`` float32 and ``keypoints1`` ``(N, 2)`` float32: pixel coordinates of
  the ORIGINAL images, COLMAP convention (centre of the top-left pixel at (0.5, 0.5));
* ``scores`` ``(N,)`` float32 certainty in [0, 1];
* attributes ``name0``, ``name1`` (the image names as given) and ``size0``, ``size1`` ((H, W)).
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from ..model.result import SparseMatches


def pair_key(name0: str, name1: str) -> str:
    """HDF5 group name of a pair (``/`` in names would create nested groups, so it is escaped)."""
    return f"{name0}|{name1}".replace("/", ":")


def write_pair_matches(path: str | Path, name0: str, name1: str, matches: SparseMatches,
                       size0: tuple[int, int], size1: tuple[int, int], *, overwrite: bool = False) -> None:
    """Add the matches of one pair to ``path`` (created if missing).

    Raises ``FileExistsError`` if the pair is already stored and ``overwrite`` is false.
    """
    key = pair_key(name0, name1)
    with h5py.File(path, "a") as f:
        if key in f:
            if not overwrite:
                raise FileExistsError(f"{path} already holds matches for {name0} - {name1}; "
                                      "pass overwrite=True to replace them")
            del f[key]
        group = f.create_group(key)
        group.create_dataset("keypoints0", data=matches.keypoints0.numpy().astype(np.float32))
        group.create_dataset("keypoints1", data=matches.keypoints1.numpy().astype(np.float32))
        group.create_dataset("scores", data=matches.scores.numpy().astype(np.float32))
        group.attrs.update({"name0": name0, "name1": name1, "size0": size0, "size1": size1})


def read_pair_matches(path: str | Path, name0: str, name1: str) -> dict[str, np.ndarray]:
    """The arrays of one pair: ``keypoints0``, ``keypoints1``, ``scores``.

    Raises ``KeyError`` naming the pair if it is not in the file.
    """
    with h5py.File(path, "r") as f:
        key = pair_key(name0, name1)
        if key not in f:
            raise KeyError(f"{path} has no matches for {name0} - {name1}")
        return {k: f[key][k][()] for k in ("keypoints0", "keypoints1", "scores")}
