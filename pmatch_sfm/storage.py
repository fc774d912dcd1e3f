"""Disk space: checks before writing, and recognising a full disk in the errors of libraries."""

from __future__ import annotations

import errno
import shutil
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
