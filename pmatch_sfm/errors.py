"""Failures whose message says everything a user needs: the command line prints it alone, exit 1."""

from __future__ import annotations


class CommandFailure(RuntimeError):
    """An input that changed since it was used, or a folder in use by another run.

    Unlike a programming error, it needs no traceback: the message names the file or folder
    and what to do.
    """
