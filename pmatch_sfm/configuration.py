"""Frozen dataclass configs to and from plain data (JSON), with unknown keys as errors."""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

OFF = "off"
"""The spelling of an optional setting that is switched off (``None``), on the command line and in files."""


def check_positive(name: str, value: float, unit: str = "") -> None:
    """Raise ``ValueError`` unless ``value`` is a finite number above zero (NaN and infinity are refused).

    Args:
        name: the setting, for the message.
        value: its value.
        unit: what it counts (e.g. ``"pixels"``), for the message.
    """
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        what = f"a positive number of {unit}" if unit else "a positive finite number"
        raise ValueError(f"{name} must be {what}, got {value}")


def from_dict(cls: type[T], data: Mapping[str, Any], where: str = "config") -> T:
    """Build dataclass ``cls`` from ``data``.

    Nested dataclasses, tuples and optional tuples are rebuilt, missing keys take their defaults,
    unknown keys raise ``ValueError`` naming them and the place.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} must be a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} in {where}; expected a subset of {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    return cls(**{key: _convert(hints[key], value, f"{where}.{key}") for key, value in data.items()})


def _convert(hint: Any, value: Any, where: str) -> Any:
    if dataclasses.is_dataclass(hint) and isinstance(value, Mapping):
        return from_dict(hint, value, where)
    if dataclasses.is_dataclass(hint) and isinstance(value, str) and hasattr(hint, "parse"):
        try:
            return hint.parse(value)
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from None
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):  # ``X | None``: convert as X unless None or "off"
        present = [a for a in typing.get_args(hint) if a is not type(None)]
        if value == OFF and present != [str]:
            return None
        return value if value is None or len(present) != 1 else _convert(present[0], value, where)
    if origin is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(hint)
        inner = args[0] if len(args) == 2 and args[1] is Ellipsis else None
        if inner is not None:
            return tuple(_convert(inner, v, f"{where}[{i}]") for i, v in enumerate(value))
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    return _checked_scalar(hint, value, where)


_SCALARS = {bool: "true or false", int: "a whole number", float: "a number", str: "a string"}


def _checked_scalar(hint: Any, value: Any, where: str) -> Any:
    """``value`` checked against a scalar field type ``hint``.

    Whole numbers become floats where a float is asked for (so ``2`` and ``2.0`` are one setting);
    a value of another type is a ``ValueError``.
    """
    if dataclasses.is_dataclass(hint):
        raise ValueError(f"{where}: expected a table of settings, got {value!r}")
    if hint not in _SCALARS:
        return value
    numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is float and numeric:
        return float(value)
    if not (isinstance(value, hint) and (hint is bool or not isinstance(value, bool))):
        raise ValueError(f"{where}: expected {_SCALARS[hint]}, got {value!r}")
    return value


def to_dict(config: Any) -> dict[str, Any]:
    """Plain JSON-compatible data of a dataclass config (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def load_json_config(cls: type[T], path: str | Path) -> T:
    """Read a JSON file into ``cls`` (see :func:`from_dict`), with the file named in errors."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not valid JSON: {error}") from error
    return from_dict(cls, data, str(path))


def load_config_file(cls: type[T], path: str | Path) -> T:
    """Read a JSON or TOML (``.toml``) file into ``cls`` (see :func:`from_dict`).

    TOML has no null: an optional setting is switched off with the string ``"off"``, and a
    setting with a spelling (``propagation = "4,8:0.05:0.8"``) may be given as that string.
    """
    path = Path(path)
    if path.suffix.lower() != ".toml":
        return load_json_config(cls, path)
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        raise ValueError(f"{path}: TOML config files need Python 3.11 or later; write the config as JSON "
                         "(--print-config writes one)") from None
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path} is not valid TOML: {error}") from error
    return from_dict(cls, data, str(path))


def colon_fields(text: str, max_fields: int, build: Callable[[list[str]], T], expected: str) -> T:
    """``build`` of the ``:``-separated fields of a setting's spelling (e.g. ``5:0.7``).

    Raises:
        ValueError: more than ``max_fields`` fields, or a ``ValueError`` of ``build``; the
            message says what was ``expected``.
    """
    fields = text.split(":")
    try:
        if len(fields) > max_fields:
            raise ValueError("too many fields")
        return build(fields)
    except ValueError as error:
        raise ValueError(f"expected {expected} or '{OFF}', got {text!r} ({error})") from None


def parse_setting(cls: type[T], text: str) -> T | None:
    """An optional setting from its spelling: ``None`` for ``off``, else ``cls.parse(text)``."""
    return None if text == OFF else cls.parse(text)


def setting_spelling(value: Any) -> str:
    """The spelling :func:`parse_setting` reads back: ``off`` for ``None``, else ``value.spelling()``."""
    return OFF if value is None else value.spelling()
