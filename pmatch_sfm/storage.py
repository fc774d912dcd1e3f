"""Where results go: output paths, free disk space, and a full disk in library errors.

Output paths are checked before any work starts, free space before each large write, and the
errors of the libraries that write (HDF5, SQLite) are recognised when the disk filled up anyway.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import fnmatch
import os
import shutil
import tempfile
from collections.abc import Collection, Iterator, Mapping, Sequence
from pathlib import Path

from .errors import CommandFailure

WRITE_MARGIN = 16 * 2**20
"""Bytes kept free beyond an estimate of what a write needs (file metadata, logs, other writers)."""

_FULL_DISK_MESSAGES = ("no space left on device", "database or disk is full", "disk quota exceeded")


class DiskFullError(OSError):
    """The disk has no room for what is about to be written; ``strerror`` says what and where."""

    def __init__(self, message: str):
        """Create the error.

        Args:
            message: what could not be written, and how much space was free.
        """
        super().__init__(errno.ENOSPC, message)


def require_free_space(folder: Path, needed: int, what: str) -> None:
    """Raise :class:`DiskFullError` unless ``folder``'s file system has ``needed`` bytes free.

    Args:
        folder: an existing folder on the file system to be written.
        needed: bytes the write needs, margin included.
        what: what is to be written, for the message.

    Raises:
        DiskFullError: fewer than ``needed`` bytes are free.
    """
    free = shutil.disk_usage(folder).free
    if free < needed:
        raise DiskFullError(f"not enough free space in {folder} for {what} "
                            f"({needed / 2**20:.1f} MB needed, {free / 2**20:.1f} MB free)")


def is_disk_full(error: BaseException) -> bool:
    """Whether ``error`` (from the OS, HDF5 or SQLite) means that the disk is full.

    Args:
        error: any exception.

    Returns:
        True for ``ENOSPC`` / ``EDQUOT`` errors and for library messages saying so.
    """
    if isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(error).lower()
    return any(message in text for message in _FULL_DISK_MESSAGES)


def _refuse_dangling_link(path: Path, option: str, kind: str) -> None:
    """Raise ``ValueError`` if ``path`` or one of its parents is a symbolic link to nothing.

    Args:
        path: the output path.
        option: the command-line option that named it, for the message.
        kind: ``"folder"`` or ``"file"``, what to choose instead.
    """
    link = next((p for p in (path, *path.parents) if p.is_symlink() and not p.exists()), None)
    if link is not None:
        where = f"{option} {path}" if link == path else f"{option} {path}: {link}"
        raise ValueError(f"{where} is a dangling symbolic link (to {os.readlink(link)}, which does not exist); "
                         f"remove it or choose another {kind}")


def check_output_folder(path: Path, option: str = "-o") -> Path:
    """Create the output folder ``path`` if needed and check that files can be written in it.

    Args:
        path: the folder.
        option: the command-line option that named it, for the message.

    Returns:
        ``path``.

    Raises:
        ValueError: ``path`` is not a folder (a file, or a symbolic link to nothing, itself or a
            parent), cannot be created, or is not writable; the message says which and asks for
            another path.
    """
    path = Path(path)
    _refuse_dangling_link(path, option, "folder")
    if path.exists() and not path.is_dir():
        what = "a file, not a folder" if path.is_file() else "not a folder"
        raise ValueError(f"{option} {path} is {what}; name a new or an existing folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as error:
        reason = error.strerror or str(error)
        raise ValueError(f"{option} {path} cannot be written ({reason}); choose another folder") from error
    return path


def check_output_file(path: Path, option: str = "-o") -> Path:
    """Check that the output file ``path`` can be written, creating its folder if needed.

    Args:
        path: the file; an existing regular file is replaced later.
        option: the command-line option that named it, for the message.

    Returns:
        ``path``.

    Raises:
        ValueError: ``path`` is a folder, another non-regular file or a symbolic link to nothing
            (itself or a parent), or its folder cannot be created or written.
    """
    path = Path(path)
    _refuse_dangling_link(path, option, "file")
    if path.is_dir():
        raise ValueError(f"{option} {path} is a folder; name a file in it, e.g. {path / 'poses.txt'}")
    if path.exists() and not path.is_file():
        raise ValueError(f"{option} {path} is not a regular file; name a file in a folder")
    check_output_folder(path.parent, option)
    return path


def check_output_avoids_inputs(output: Path, entries: Sequence[str], inputs: Mapping[str, Path | str | None], *,
                               option: str = "-o", given: Path | None = None,
                               may_nest_in: Collection[str] = ()) -> None:
    """Refuse an output folder whose writes or replacements would reach an input.

    A command writes (and may replace or delete) only ``entries`` directly inside ``output``.
    It would touch an input when ``output`` is that input or lies inside it (except for the
    inputs named in ``may_nest_in``, which only ever gain the new output folder), when the
    input is one of those entries or lies inside one, or when an existing entry is a symbolic
    link into an input (writes follow links). Paths are compared with their links resolved.

    Args:
        output: the output folder (it need not exist yet).
        entries: names or ``fnmatch`` patterns of what the command writes in ``output``.
        inputs: what each input is (for the message) -> its path (``None``: not given).
        option: the command-line option that named ``output``, for the message.
        given: the path as the option gave it, when that is a file in ``output`` (for the message).
        may_nest_in: names of ``inputs`` that ``output`` may lie inside.

    Raises:
        ValueError: the output would reach an input; the message names both.
    """
    out, shown = Path(output).resolve(), given or output
    given_inputs = {what: Path(path).resolve() for what, path in inputs.items() if path is not None}
    for what, input_path in given_inputs.items():
        if out == input_path or (input_path in out.parents and what not in may_nest_in):
            where = "would write into" if given is not None else ("is" if out == input_path else "lies inside")
            raise ValueError(f"{option} {shown} {where} {what} {inputs[what]}; outputs never go into an input folder: "
                             "choose a place outside it")
        if out in input_path.parents and _is_entry(input_path.relative_to(out).parts[0], entries):
            entry = out / input_path.relative_to(out).parts[0]
            relation = "is" if entry == input_path else "holds"
            raise ValueError(f"{option} {shown} would replace {entry}, which {relation} {what} {inputs[what]}; "
                             "choose another output folder")
    links = [child for child in (out.iterdir() if out.is_dir() else ()) if child.is_symlink()
             and _is_entry(child.name, entries)]
    for link in links:
        target = link.resolve()
        for what, input_path in given_inputs.items():
            if target == input_path or input_path in target.parents:
                raise ValueError(f"{option} {shown}: {link} is a symbolic link to {target}, in {what} "
                                 f"{inputs[what]}, which writing would follow; remove the link")


def _is_entry(name: str, entries: Sequence[str]) -> bool:
    """Whether ``name`` is one of ``entries`` (names or ``fnmatch`` patterns)."""
    return any(fnmatch.fnmatchcase(name, pattern) for pattern in entries)


LOCK_FILE = ".pmatch-sfm.lock"
"""The advisory lock file that a run keeps in its output folder while it works."""


@contextlib.contextmanager
def folder_lock(folder: Path) -> Iterator[None]:
    """Hold an advisory lock on ``folder`` so that two runs never write into it at once.

    The lock (``flock`` on :data:`LOCK_FILE`, which records the holder's process id) is released
    when the block ends or the process dies; the file stays.

    Args:
        folder: an existing folder.

    Raises:
        CommandFailure: another process holds the lock; the message gives its process id.
    """
    path = Path(folder) / LOCK_FILE
    with open(path, "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            raise CommandFailure(f"another pmatch-sfm run is using {folder} (pid {holder}); wait for it to "
                                 "finish or choose another output folder") from None
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
