"""``.npy`` and ``.npz`` files read without running code that they carry.

Arrays of plain dtypes are read as ``np.load(path, allow_pickle=False)`` reads them. Object
arrays (of strings, matrices, tuples: what LoFTR's and DKM's MegaDepth scene-info files hold)
are stored as pickles, and unpickling calls whatever function the pickle names. They are read
here by :class:`ArrayUnpickler`, which resolves only the names that numpy's own arrays, dtypes
and scalars pickle to; a pickle naming anything else (``os.system``, ``builtins.eval``, ...) is
refused before anything is called. Lists, tuples, dicts, strings, numbers and ``None`` need no
names, so every such file loads unchanged.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

_RECONSTRUCT = np.ndarray.__reduce__(np.zeros(1))[0]
_SCALAR = np.float64(0).__reduce__()[0]
_ALLOWED = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype,
            **{(module, "_reconstruct"): _RECONSTRUCT for module in ("numpy.core.multiarray",
                                                                     "numpy._core.multiarray")},
            **{(module, "scalar"): _SCALAR for module in ("numpy.core.multiarray", "numpy._core.multiarray")}}
"""The only names a pickle may resolve (numpy 1 files say ``numpy.core``, numpy 2 ``numpy._core``)."""

_HEADER_READERS = {(1, 0): npy_format.read_array_header_1_0, (2, 0): npy_format.read_array_header_2_0}


class UnsafePickleError(ValueError):
    """A pickle in a data file names code to run; none of it has run."""


class ArrayUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays of Python objects, and nothing that calls other code.

    Args:
        file: the pickle stream.
        source: the file (and member) it comes from, for the message.
    """

    def __init__(self, file: io.BufferedIOBase, source: str) -> None:
        super().__init__(file)
        self.source = source

    def find_class(self, module: str, name: str) -> object:
        """The object ``module.name`` stands for, if it is one of numpy's array parts.

        Raises:
            UnsafePickleError: any other name; nothing of it has run.
        """
        if (module, name) not in _ALLOWED:
            raise UnsafePickleError(f"{self.source} refers to {module}.{name}, which would run code when read; only "
                             "arrays, lists, strings and numbers are read: use a file from a trusted source")
        return _ALLOWED[(module, name)]


def _read_npy(data: bytes, source: str) -> np.ndarray:
    """The array of ``.npy`` file contents (``source`` names them in messages)."""
    stream = io.BytesIO(data)
    try:
        version = npy_format.read_magic(stream)
        if version not in _HEADER_READERS:
            raise ValueError(f"unsupported .npy format version {version}")
        _, _, dtype = _HEADER_READERS[version](stream)
        if not dtype.hasobject:
            stream.seek(0)
            return npy_format.read_array(stream, allow_pickle=False)
        array = ArrayUnpickler(stream, source).load()
    except (UnsafePickleError, MemoryError):
        raise
    except Exception as error:  # a damaged pickle raises many types
        raise ValueError(f"{source} is not a readable .npy array ({error})") from error
    if not isinstance(array, np.ndarray):
        raise ValueError(f"{source} holds a {type(array).__name__}, not an array")
    return array


def load_npy(path: Path) -> np.ndarray:
    """An ``.npy`` file's array, read without running code (see the module's docstring).

    Args:
        path: the file.

    Returns:
        Its array; a saved dict comes back as a 0-d object array (``.item()`` gives the dict).

    Raises:
        ValueError: the file is not an ``.npy`` array.
        UnsafePickleError: it names code to run.
    """
    return _read_npy(Path(path).read_bytes(), str(path))


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """An ``.npz`` file's arrays by name, read without running code (see the module's docstring).

    Args:
        path: the file.

    Returns:
        Each member's array under its name without ``.npy``, as ``np.load`` names them.

    Raises:
        ValueError: the file is not an ``.npz`` archive of arrays.
        UnsafePickleError: one of them names code to run.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            members = {name: archive.read(name) for name in archive.namelist()}
    except zipfile.BadZipFile as error:
        raise ValueError(f"{path} is not an .npz archive ({error})") from error
    return {name.removesuffix(".npy"): _read_npy(data, f"{path}:{name}") for name, data in members.items()}
