"""How a command that fails ends: an exit code and one line that says what to do."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

from ..errors import CommandFailure
from ..model.checkpoint import CheckpointMismatchError
from ..storage import DiskFullError, is_disk_full

USAGE_ERRORS = (FileNotFoundError, ValueError, KeyError, CheckpointMismatchError)
"""Errors in what the user passed: exit code 2. Other failures exit with 1."""


def describe_error(error: Exception) -> tuple[int, str]:
    """The exit code and the one-line message of an error that ends a command.

    Args:
        error: what stopped the command.

    Returns:
        ``(code, message)``: 2 for usage errors (:data:`USAGE_ERRORS`), 1 for other failures.
    """
    detail = (error.strerror if isinstance(error, DiskFullError) else str(error)).strip()
    detail = " ".join(detail.split("\n")[0].split()) or type(error).__name__
    if is_disk_full(error):
        if not isinstance(error, DiskFullError):
            detail = f"the disk is full ({detail})"
        return 1, f"{detail}; free some space, then rerun the same command to resume"
    if isinstance(error, USAGE_ERRORS):
        return 2, detail
    if isinstance(error, (OSError, CommandFailure)):
        return 1, detail
    return 1, f"{type(error).__name__}: {detail} (rerun with -v for the traceback)"


@contextlib.contextmanager
def termination_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into ``KeyboardInterrupt`` while a command runs, so its clean-up still happens."""
    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt
    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: leave the signal alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
