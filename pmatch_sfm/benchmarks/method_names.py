"""The names of the methods the benchmarks compare, read without building anything.

* ``pmatch`` / ``pmatch:<weights>``: this project, shipped weights by name or a checkpoint path;
  suffixes ``-propagation:<spelling>``, ``-subpixel:<spelling>`` and ``-selection:<spelling>`` set
  the propagation, the sub-pixel refinement and the selection as ``--propagation``,
  ``--subpixel`` and ``--selection`` do (``pmatch-propagation:off``,
  ``pmatch:<weights>-subpixel:5:0.7:0.8``, ``pmatch-propagation:off-subpixel:off-selection:off``);
* ``sift``: COLMAP's SIFT extraction and matching;
* the learned sparse peers of :mod:`.peers`: :data:`PEERS`.

Reading a name checks its spelling only (a checkpoint is looked for when the method is built),
so a misspelt method is an error before any work.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from ..configuration import parse_setting
from ..matching.propagation import PropagationConfig
from ..matching.selection import SelectionConfig
from ..matching.subpixel import SubpixelConfig

SIFT = "sift"
PEERS = ("aliked-lightglue", "disk-lightglue", "xfeat-lighterglue")
"""The learned sparse peers, built by :func:`pmatch_sfm.benchmarks.peers.peer_methods`."""
PMATCH_STEPS: Mapping[str, Callable[[str], Any]] = {
    name: functools.partial(parse_setting, cls)
    for name, cls in (("propagation", PropagationConfig), ("subpixel", SubpixelConfig), ("selection", SelectionConfig))}
"""Suffix step -> reader of its spelling (``off`` or the config's spelling)."""
METHOD_NAMES = f"pmatch, pmatch:<weights or checkpoint>, {SIFT}, {', '.join(PEERS)}"
"""The methods, as the messages and the help list them."""


@dataclass(frozen=True)
class PMatchName:
    """A ``pmatch`` method name, read.

    Attributes:
        weights: shipped weights name or checkpoint path (``None``: the default weights).
        steps: the settings its suffixes give, by step (``propagation``, ``subpixel``,
            ``selection``; ``None`` switches a step off).
    """

    weights: str | None
    steps: Mapping[str, Any]


def parse_pmatch_name(name: str) -> PMatchName | None:
    """``name`` read as ``pmatch[:<weights>][-<step>:<spelling>]...``, or ``None`` if it is not one.

    Raises:
        ValueError: a ``pmatch`` name that sets a step twice or spells a setting wrongly.
    """
    base, *suffixes = re.split(f"-({'|'.join(PMATCH_STEPS)}):", name)
    if base != "pmatch" and not base.startswith("pmatch:"):
        return None
    steps = suffixes[::2]
    if len(set(steps)) < len(steps):
        raise ValueError(f"method {name!r} sets a step twice")
    try:
        settings = {step: PMATCH_STEPS[step](spelling) for step, spelling in zip(steps, suffixes[1::2], strict=True)}
    except ValueError as error:
        raise ValueError(f"method {name!r}: {error}") from None
    return PMatchName(base.partition(":")[2] or None, settings)


def check_method_name(name: str) -> str:
    """``name`` if it names a method (see the module docstring).

    Raises:
        ValueError: naming ``name`` and the methods there are.
    """
    if name == SIFT or name in PEERS or parse_pmatch_name(name) is not None:
        return name
    raise ValueError(f"unknown method {name!r}; the methods are {METHOD_NAMES}")
