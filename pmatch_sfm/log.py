"""How much the command line prints: Python logging and COLMAP's own (glog) log.

COLMAP logs through glog from C++, writing straight to the process's standard error, so Python's
``logging`` cannot filter it; its level is set through ``pycolmap.logging`` instead. By default
only COLMAP's warnings and errors show; ``verbose`` brings back its information lines.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

# glog severities: 0 INFO, 1 WARNING, 2 ERROR, 3 FATAL.
COLMAP_INFO, COLMAP_WARNING = 0, 1


def set_colmap_verbosity(verbose: bool) -> bool:
    """Shows COLMAP's information lines only when ``verbose``; warnings and errors always show.

    Args:
        verbose: True to print every COLMAP log line, False for warnings and errors only.

    Returns:
        True when the level was set, False when pycolmap is not installed (e.g. a training-only
        machine), where there is nothing to quieten.
    """
    try:
        import pycolmap
    except ImportError:
        return False
    pycolmap.logging.minloglevel = COLMAP_INFO if verbose else COLMAP_WARNING
    return True


@contextlib.contextmanager
def colmap_verbosity(verbose: bool) -> Iterator[None]:
    """Sets COLMAP's log level for a block of code and restores the previous one afterwards.

    Args:
        verbose: as for :func:`set_colmap_verbosity`.

    Yields:
        Nothing; the level applies inside the ``with`` block.
    """
    try:
        import pycolmap
    except ImportError:
        yield
        return
    previous = pycolmap.logging.minloglevel
    set_colmap_verbosity(verbose)
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = previous


def configure_logging(verbose: bool = False) -> None:
    """Sets up the command line's logging: Python's handlers and COLMAP's level.

    Args:
        verbose: True for debug messages of this package and COLMAP's information lines; False
            (the default) for this package's information and warnings and COLMAP's warnings only.
    """
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    set_colmap_verbosity(verbose)
