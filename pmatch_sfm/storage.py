"""Where results go: output paths, free disk space, and a full disk in library errors.

Output paths are checked before any work starts, free space before each large write, and the
errors of the libraries that write (HDF5, SQLite) are recognised when the disk filled up anyway.
"""

from __future__ import annotations

import errno
import shutil
import tempfile
from pathlib import Path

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


def check_output_folder(path: Path, option: str = "-o") -> Path:
    """Create the output folder ``path`` if needed and check that files can be written in it.

    Args:
        path: the folder.
        option: the command-line option that named it, for the message.

    Returns:
        ``path``.

    Raises:
        ValueError: ``path`` is not a folder, cannot be created, or is not writable; the message
            says which and asks for another path.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{option} {path} is not a folder; name a new or an existing folder")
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
        ValueError: ``path`` is a folder or another non-regular file, or its folder cannot be
            created or written.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{option} {path} is a folder; name a file in it, e.g. {path / 'poses.txt'}")
    if path.exists() and not path.is_file():
        raise ValueError(f"{option} {path} is not a regular file; name a file in a folder")
    check_output_folder(path.parent, option)
    return path
