"""HDF5 layout of sparse matches: one group per image pair.

Group ``pair_key(name0, name1)`` holds

* ``keypoints0`` ``(N, 2)`` float32 and ``keypoints1`` ``(N, 2)`` float32: pixel coordinates of
  the ORIGINAL images, COLMAP convention (centre of the top-left pixel at (0.5, 0.5));
* ``scores`` ``(N,)`` float32 certainty in [0, 1];
* optionally ``affine`` ``(N, 2, 2)`` float32: the local affine map of the dense warp 0 -> 1 at
  each match, in the same pixels (see :class:`pmatch_sfm.sfm.tracks.PairMatches`);
* attributes ``name0``, ``name1`` (the image names as given) and ``size0``, ``size1`` ((H, W)).

A group is written completely or not at all (its ``complete`` attribute is set last), so an
interrupted write is detected by :func:`stored_pairs` and redone.
"""

from __future__ import annotations

from pathlib import Path
from urllib.parse import quote

import h5py
import numpy as np

from ..model.result import SparseMatches

ARRAYS = ("keypoints0", "keypoints1", "scores")
OPTIONAL_ARRAYS = ("affine",)
FORMAT_VERSION = 2
"""Part of every match cache's fingerprint: version 1 files have no ``affine`` and are redone."""


def image_key(name: str) -> str:
    """HDF5 name of an image: percent-escaped, as ``/`` would nest groups."""
    return quote(name, safe="")


def pair_key(name0: str, name1: str) -> str:
    """HDF5 group name of a pair: both image keys joined by ``|``."""
    return f"{image_key(name0)}|{image_key(name1)}"


def write_pair_matches(path: str | Path, name0: str, name1: str, matches: SparseMatches,
                       size0: tuple[int, int], size1: tuple[int, int], *, overwrite: bool = False) -> None:
    """Add the matches of one pair to ``path`` (created if missing).

    Raises ``FileExistsError`` if the pair is already stored and ``overwrite`` is false.
    """
    with h5py.File(path, "a") as f:
        write_group(f, name0, name1, matches.keypoints0.numpy(), matches.keypoints1.numpy(),
                    matches.scores.numpy(), size0, size1, overwrite=overwrite)


def write_group(f: h5py.File, name0: str, name1: str, keypoints0: np.ndarray, keypoints1: np.ndarray,
                scores: np.ndarray, size0: tuple[int, int], size1: tuple[int, int], *,
                affine: np.ndarray | None = None, overwrite: bool = False) -> None:
    """Write one pair into an open file (see :func:`write_pair_matches`); ``affine`` if known."""
    key = pair_key(name0, name1)
    if key in f:
        if not overwrite:
            raise FileExistsError(f"{f.filename} already holds matches for {name0} - {name1}; "
                                  "pass overwrite=True to replace them")
        del f[key]
    group = f.create_group(key)
    for name, data in zip(ARRAYS, (keypoints0, keypoints1, scores), strict=True):
        group.create_dataset(name, data=np.asarray(data, np.float32))
    if affine is not None:
        group.create_dataset("affine", data=np.asarray(affine, np.float32))
    group.attrs.update({"name0": name0, "name1": name1, "size0": size0, "size1": size1})
    group.attrs["complete"] = True


def _group_is_valid(group: h5py.Group) -> bool:
    """The group was written completely and its arrays are consistent and finite."""
    try:
        if not group.attrs.get("complete", False) or any(name not in group for name in ARRAYS):
            return False
        arrays = read_group(group)
    except (OSError, KeyError, ValueError):  # truncated or corrupt chunks
        return False
    n = len(arrays["scores"])
    shapes = {"keypoints0": (n, 2), "keypoints1": (n, 2), "scores": (n,), "affine": (n, 2, 2)}
    return all(a.shape == shapes[name] and bool(np.isfinite(a).all()) for name, a in arrays.items())


def read_group(group: h5py.Group) -> dict[str, np.ndarray]:
    """The arrays of one stored pair: those of ``ARRAYS``, and those of ``OPTIONAL_ARRAYS`` present."""
    return {name: group[name][()] for name in ARRAYS + OPTIONAL_ARRAYS if name in group}


def stored_pairs(path: str | Path, sizes: dict[str, tuple[int, int]] | None = None) -> tuple[set[str], set[str]]:
    """Keys of the valid pairs in ``path`` and of the invalid (partial or corrupt) ones.

    With ``sizes`` (image name -> ``(H, W)``), a pair stored for images of other sizes (an image
    replaced since) is invalid too. A missing file holds nothing. Raises ``OSError`` if the file
    exists but cannot be opened as HDF5 at all.
    """
    if not Path(path).exists():
        return set(), set()
    valid, invalid = set(), set()
    with h5py.File(path, "r") as f:
        for key in f:
            group = f[key]
            ok = isinstance(group, h5py.Group) and _group_is_valid(group)
            if ok and sizes is not None:
                ok = all(tuple(int(v) for v in group.attrs[f"size{side}"]) == sizes.get(group.attrs[f"name{side}"])
                         for side in "01")
            (valid if ok else invalid).add(key)
    return valid, invalid


def file_fingerprint(path: str | Path) -> str | None:
    """The ``fingerprint`` attribute of a match file (the settings that produced it), if any."""
    with h5py.File(path, "r") as f:
        value = f.attrs.get("fingerprint")
    return None if value is None else str(value)


def read_pair_matches(path: str | Path, name0: str, name1: str) -> dict[str, np.ndarray]:
    """The arrays of one pair: ``keypoints0``, ``keypoints1``, ``scores`` (and ``affine`` if stored).

    Raises ``KeyError`` naming the pair if it is not in the file.
    """
    with h5py.File(path, "r") as f:
        key = pair_key(name0, name1)
        if key not in f:
            raise KeyError(f"{path} has no matches for {name0} - {name1}")
        return read_group(f[key])
