"""HDF5 layout of sparse matches: one group per image pair.

Group ``pair_key(name0, name1)`` holds

* ``keypoints0`` ``(N, 2)`` float32 and ``keypoints1`` ``(N, 2)`` float32: pixel coordinates of
  the ORIGINAL images, COLMAP convention (centre of the top-left pixel at (0.5, 0.5));
* ``scores`` ``(N,)`` float32 certainty in [0, 1];
* optionally ``affine`` ``(N, 2, 2)`` float32: the local affine map 0 -> 1 at each match (the
  dense warp's Jacobian, or for a propagated match its winning neighbour's), in the same pixels
  (see :class:`pmatch_sfm.matching.types.PairMatches`);
* attributes ``name0``, ``name1`` (the image names as given), ``size0``, ``size1`` ((H, W)),
  optionally ``digest0``, ``digest1`` (content hashes of the two image files, see
  :func:`pmatch_sfm.sfm.image_set.file_digest`), and ``checksum``, a hash of the arrays.

A group is written completely or not at all (its ``complete`` attribute is set last), so an
interrupted write is detected by :func:`stored_pairs` and redone; damaged arrays fail their
checksum and are redone too.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from urllib.parse import quote

import h5py
import numpy as np

from ..model.result import SparseMatches

ARRAYS = ("keypoints0", "keypoints1", "scores")
OPTIONAL_ARRAYS = ("affine",)
FORMAT_VERSION = 3
"""Part of every match cache's fingerprint: files of earlier versions (without ``affine`` or a
``checksum``) are redone."""
READ_ERRORS = (OSError, RuntimeError, KeyError, ValueError)
"""What h5py raises on damaged files: truncated data, bad object headers, broken links."""


class UnreadableFileError(OSError):
    """An HDF5 file, or part of its structure, cannot be read: the file is damaged."""


def image_key(name: str) -> str:
    """HDF5 name of an image: percent-escaped, as ``/`` would nest groups."""
    return quote(name, safe="")


def pair_key(name0: str, name1: str) -> str:
    """HDF5 group name of a pair: both image keys joined by ``|``."""
    return f"{image_key(name0)}|{image_key(name1)}"


def find_pair(name0: str, name1: str, keys: set[str] | h5py.File) -> tuple[str, bool] | None:
    """Where a pair is stored among ``keys`` (a set of pair keys, or an open file), either way round.

    Returns:
        ``(key, reversed)``: the group's key and whether it holds the pair as ``name1 - name0``
        (its ``keypoints0`` are in ``name1``); ``None`` if the pair is stored neither way.
    """
    for key, reversed_ in ((pair_key(name0, name1), False), (pair_key(name1, name0), True)):
        if key in keys:
            return key, reversed_
    return None


def write_pair_matches(path: str | Path, name0: str, name1: str, matches: SparseMatches,
                       size0: tuple[int, int], size1: tuple[int, int], *, overwrite: bool = False) -> None:
    """Add the matches of one pair to ``path`` (created if missing).

    Raises ``FileExistsError`` if the pair is already stored and ``overwrite`` is false.
    """
    with h5py.File(path, "a") as f:
        write_group(f, name0, name1, matches.keypoints0.numpy(), matches.keypoints1.numpy(),
                    matches.scores.numpy(), size0, size1, overwrite=overwrite)


def array_checksum(arrays: dict[str, np.ndarray]) -> str:
    """A hash of named arrays: their names, dtypes, shapes and bytes.

    Args:
        arrays: the arrays of one pair, by dataset name.

    Returns:
        32 hexadecimal digits.
    """
    digest = hashlib.blake2b(digest_size=16)
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{array.dtype.str}:{array.shape};".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def write_group(f: h5py.File, name0: str, name1: str, keypoints0: np.ndarray, keypoints1: np.ndarray,
                scores: np.ndarray, size0: tuple[int, int], size1: tuple[int, int], *,
                affine: np.ndarray | None = None, digests: tuple[str, str] | None = None,
                seconds: float | None = None, overwrite: bool = False) -> None:
    """Write one pair into an open file (see :func:`write_pair_matches`).

    Args:
        f: the open file.
        name0: the first image's name.
        name1: the second image's name.
        keypoints0: ``(N, 2)`` matches in image 0.
        keypoints1: ``(N, 2)`` matches in image 1.
        scores: ``(N,)`` certainties.
        size0: ``(H, W)`` of image 0.
        size1: ``(H, W)`` of image 1.
        affine: ``(N, 2, 2)`` local affine maps, if known.
        digests: content hashes of the two image files, if known.
        seconds: the time the matcher spent on the pair, if measured (attribute ``seconds``).
        overwrite: replace a stored group of the same pair.

    Raises:
        FileExistsError: the pair is stored and ``overwrite`` is false.
    """
    key = pair_key(name0, name1)
    if key in f:
        if not overwrite:
            raise FileExistsError(f"{f.filename} already holds matches for {name0} - {name1}; "
                                  "pass overwrite=True to replace them")
        del f[key]
    arrays = dict(zip(ARRAYS, (keypoints0, keypoints1, scores), strict=True))
    if affine is not None:
        arrays["affine"] = affine
    arrays = {name: np.asarray(data, np.float32) for name, data in arrays.items()}
    group = f.create_group(key)
    for name, data in arrays.items():
        group.create_dataset(name, data=data)
    group.attrs.update({"name0": name0, "name1": name1, "size0": size0, "size1": size1,
                        "checksum": array_checksum(arrays)})
    if digests is not None:
        group.attrs.update({"digest0": digests[0], "digest1": digests[1]})
    if seconds is not None:
        group.attrs["seconds"] = float(seconds)
    group.attrs["complete"] = True


def valid_arrays(group: h5py.Group) -> dict[str, np.ndarray] | None:
    """The arrays of a stored pair (see :func:`read_group`), read once and checked.

    Returns:
        The arrays if the group was written completely, passes its checksum and is consistent
        and finite; ``None`` otherwise.

    Raises:
        UnreadableFileError: the group's structure cannot be read (the file is damaged).
    """
    try:
        if not group.attrs.get("complete", False) or any(name not in group for name in ARRAYS):
            return None
        checksum = group.attrs.get("checksum")
        arrays = read_group(group)
    except READ_ERRORS as error:
        raise UnreadableFileError(f"{group.file.filename}: {group.name} cannot be read ({error})") from error
    if checksum is None or array_checksum(arrays) != checksum:
        return None
    n = len(arrays["scores"])
    shapes = {"keypoints0": (n, 2), "keypoints1": (n, 2), "scores": (n,), "affine": (n, 2, 2)}
    consistent = all(a.shape == shapes[name] and bool(np.isfinite(a).all()) for name, a in arrays.items())
    return arrays if consistent else None


def group_is_valid(group: h5py.Group) -> bool:
    """Whether :func:`valid_arrays` accepts the group."""
    return valid_arrays(group) is not None


def _is_current(group: h5py.Group, sizes: dict[str, tuple[int, int]] | None,
                digests: dict[str, str] | None) -> bool:
    """The pair was stored for images of these sizes and contents (those given)."""
    for side in "01":
        name = group.attrs[f"name{side}"]
        if sizes is not None and tuple(int(v) for v in group.attrs[f"size{side}"]) != sizes.get(name):
            return False
        if digests is not None and group.attrs.get(f"digest{side}") != digests.get(name):
            return False
    return True


def read_group(group: h5py.Group) -> dict[str, np.ndarray]:
    """The arrays of one stored pair: those of ``ARRAYS``, and those of ``OPTIONAL_ARRAYS`` present."""
    return {name: group[name][()] for name in ARRAYS + OPTIONAL_ARRAYS if name in group}


def stored_pairs(path: str | Path, sizes: dict[str, tuple[int, int]] | None = None,
                 digests: dict[str, str] | None = None) -> tuple[set[str], set[str]]:
    """Keys of the valid pairs in ``path`` and of the invalid ones.

    A pair is invalid when it is partial, fails its checksum, or was stored for images of other
    sizes or contents than ``sizes`` and ``digests`` say (an image replaced since). A missing
    file holds nothing.

    Args:
        path: the match file.
        sizes: image name -> ``(H, W)``, to check against (``None``: not checked).
        digests: image name -> content hash, to check against (``None``: not checked).

    Returns:
        ``(valid, invalid)`` sets of pair keys.

    Raises:
        UnreadableFileError: the file exists but it, or one of its groups, cannot be read.
    """
    if not Path(path).exists():
        return set(), set()
    valid, invalid = set(), set()
    try:
        with h5py.File(path, "r") as f:
            for key in list(f):
                group = f[key]
                ok = (isinstance(group, h5py.Group) and group_is_valid(group)
                      and _is_current(group, sizes, digests))
                (valid if ok else invalid).add(key)
    except UnreadableFileError:
        raise
    except READ_ERRORS as error:
        raise UnreadableFileError(f"{path} cannot be read ({error})") from error
    return valid, invalid


def copy_readable_pairs(source: str | Path, target: str | Path) -> int:
    """Copy every valid pair that can still be read from a damaged file into a new file.

    The file's fingerprint attribute is copied too when it can be read.

    Args:
        source: the damaged file (left as it is).
        target: the file to create (replaced if present).

    Returns:
        The number of pairs copied.
    """
    copied = 0
    with h5py.File(target, "w") as out:
        try:
            f = h5py.File(source, "r")
        except READ_ERRORS:
            return 0
        with f:
            try:
                fingerprint, keys = f.attrs.get("fingerprint"), list(f)
            except READ_ERRORS:
                return 0
            if fingerprint is not None:
                out.attrs["fingerprint"] = fingerprint
            for key in keys:
                try:
                    group = f[key]
                    arrays = valid_arrays(group) if isinstance(group, h5py.Group) else None
                    if arrays is None:
                        continue
                    attrs = dict(group.attrs)
                except READ_ERRORS:
                    continue
                target_group = out.create_group(key)
                for name, data in arrays.items():
                    target_group.create_dataset(name, data=data)
                target_group.attrs.update(attrs)
                copied += 1
    return copied


def file_fingerprint(path: str | Path) -> str | None:
    """The ``fingerprint`` attribute of a match file (the settings that produced it), if any.

    Args:
        path: an existing match file.

    Returns:
        The fingerprint, or ``None`` when the file has none.

    Raises:
        UnreadableFileError: the file cannot be read.
    """
    try:
        with h5py.File(path, "r") as f:
            value = f.attrs.get("fingerprint")
    except READ_ERRORS as error:
        raise UnreadableFileError(f"{path} cannot be read ({error})") from error
    return None if value is None else str(value)


def read_pair_matches(path: str | Path, name0: str, name1: str) -> dict[str, np.ndarray]:
    """The arrays of one pair as stored: ``keypoints0``, ``keypoints1``, ``scores`` (and ``affine``).

    Raises ``KeyError`` naming the pair if it is not stored in this order
    (:func:`pmatch_sfm.matching.dense.read_matches` reads pairs stored either way round).
    """
    with h5py.File(path, "r") as f:
        key = pair_key(name0, name1)
        if key not in f:
            raise KeyError(f"{path} has no matches for {name0} - {name1}")
        return read_group(f[key])
