"""JSON that every parser reads: non-finite numbers are written as ``null``.

Python's ``json`` writes ``NaN``, ``Infinity`` and ``-Infinity`` by default, which RFC 8259
forbids and strict parsers (JavaScript's ``JSON.parse``, ``jq``, most languages' libraries)
reject. Every JSON file and line that the package and the pipelines write goes through
:func:`json_text`: a float that is NaN or infinite (a median of no errors, a failed query's
error) becomes ``null``, "no value", and anything else non-finite that is left is an error.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any


def finite_or_none(data: Any) -> Any:
    """``data`` with every NaN or infinite float, in nested dicts, lists and tuples, replaced by ``None``.

    Args:
        data: JSON-like data; tuples come back as lists, other values unchanged.

    Returns:
        The data, safe to write as strict JSON where it is JSON-compatible at all.
    """
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {key: finite_or_none(value) for key, value in data.items()}
    if isinstance(data, list | tuple):
        return [finite_or_none(value) for value in data]
    return data


def json_text(data: Any, indent: int | None = None, default: Callable[[Any], Any] | None = None) -> str:
    """``data`` as strict JSON text: non-finite floats are ``null`` (:func:`finite_or_none`).

    Args:
        data: JSON-compatible data.
        indent: as ``json.dumps`` (``None``: one line).
        default: turns other objects into JSON-compatible data, as ``json.dumps``'s (its
            results get the same replacement).

    Returns:
        The text, without ``NaN`` or ``Infinity``.
    """
    convert = None if default is None else (lambda value: finite_or_none(default(value)))
    return json.dumps(finite_or_none(data), indent=indent, default=convert, allow_nan=False)


def write_json(path: Path, data: Any, indent: int | None = 2, default: Callable[[Any], Any] | None = None) -> Path:
    """Write ``data`` to ``path`` as strict JSON (:func:`json_text`).

    Args:
        path: the file, replaced if present.
        data: JSON-compatible data.
        indent: as ``json.dumps`` (default 2).
        default: as :func:`json_text`'s.

    Returns:
        ``path``.
    """
    path = Path(path)
    path.write_text(json_text(data, indent, default))
    return path
