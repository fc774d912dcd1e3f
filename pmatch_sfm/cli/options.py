"""Command-line options generated from frozen config dataclasses.

A command lists the config fields it exposes as :class:`ConfigOption` paths into its config
(``"matching.num_matches"``). The option's flag comes from the field's name, its help text from
the ``Attributes:`` entry of the field's class docstring, its value parser from the field's type,
and its default is "not given": the config's own default is the only one, and the help text
quotes it. Every command built this way also takes ``--config FILE`` (JSON or TOML) for its
whole config and ``--print-config`` to show the effective one.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import re
import types
import typing
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from ..configuration import OFF, load_config_file, to_dict
from ..strict_json import json_text

Config = TypeVar("Config")
NO_CONSTANT = object()
"""The ``const`` of a :class:`ConfigOption` that takes a value."""
SWITCHED_OFF = object()
"""What an optional field's ``off`` parses to on the command line (``None`` there means "not given")."""


@dataclasses.dataclass(frozen=True)
class ConfigOption:
    """One option that sets one field of a command's config.

    Attributes:
        path: dotted field path from the command's config (``"merge.cell_size"``); an
            intermediate optional section that is ``None`` is created with its defaults.
        flag: the option's name without ``--`` (default: the field's name with dashes).
        parse: text -> value; a ``ValueError`` is a usage error (default: from the field's type).
            A ``dict`` value sets those fields of the section at ``path``.
        help: the help text (default: the field's entry in its class docstring).
        metavar: the value's name in the help (one name per value for a fixed ``nargs``).
        switch: a ``--flag`` / ``--no-flag`` pair; for an optional section (``X | None``) on
            gives ``X()`` and off ``None``.
        aliases: further flags, without ``--``.
        choices: the values allowed.
        nargs: the option takes this many values, each read by ``parse``, into a tuple.
        const: the option takes no value and sets this one (e.g. ``False`` for a flag that
            switches a setting off).
    """

    path: str
    flag: str | None = None
    parse: Callable[[str], Any] | None = None
    help: str | None = None
    metavar: str | tuple[str, ...] | None = None
    switch: bool = False
    aliases: tuple[str, ...] = ()
    choices: tuple[str, ...] | None = None
    nargs: int | str | None = None
    const: Any = NO_CONSTANT

    @property
    def dest(self) -> str:
        """The attribute of the parsed namespace (unique per path)."""
        return "config:" + self.path


def _optional_inner(hint: Any) -> Any | None:
    """``X`` for a hint ``X | None``, else ``None``."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        present = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(present) == 1 and type(None) in typing.get_args(hint):
            return present[0]
    return None


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def resolve_field(root: type, path: str) -> tuple[type, dataclasses.Field, Any]:
    """The class that holds the field at ``path`` below ``root``, the field and its type hint.

    Raises:
        KeyError: a part of ``path`` is not a field of a config dataclass.
    """
    cls, hint = root, root
    parts = path.split(".")
    for depth, name in enumerate(parts):
        owner = _optional_inner(hint) or hint
        if not dataclasses.is_dataclass(owner):
            raise KeyError(f"{'.'.join(parts[:depth])} of {root.__name__} is not a config section")
        fields = {f.name: f for f in dataclasses.fields(owner)}
        if name not in fields:
            raise KeyError(f"{owner.__name__} has no field {name!r} (path {path!r})")
        cls, hint = owner, _hints(owner)[name]
    return cls, fields[name], hint


@functools.cache
def _attribute_docs(cls: type) -> dict[str, str]:
    """Field name -> its description in the ``Attributes:`` sections of the docstrings of ``cls`` and its bases."""
    entries: dict[str, str] = {}
    for base in reversed(cls.__mro__):
        entries.update(_own_attribute_docs(inspect.cleandoc(base.__doc__ or "")) if dataclasses.is_dataclass(base)
                       else {})
    return {name: _plain(text) for name, text in entries.items()}


def _plain(text: str) -> str:
    """Docstring markup as help text: ``literal`` plain, a cross-reference by its last name."""
    text = re.sub(r":\w+:`~?([^`]+)`", lambda m: m.group(1).rsplit(".", 1)[-1], text)
    return text.replace("``", "")


def _own_attribute_docs(doc: str) -> dict[str, str]:
    """Name -> description of the entries of a docstring's ``Attributes:`` section."""
    if "Attributes:" not in doc:
        return {}
    entries: dict[str, str] = {}
    names: list[str] = []
    for line in doc.split("Attributes:", 1)[1].splitlines():
        entry = re.match(r"^    (\w+(?:, \w+)*):(?: (.*))?$", line)
        if entry:
            names = entry.group(1).split(", ")
            for name in names:
                entries[name] = (entry.group(2) or "").strip()
        elif line.startswith("        ") and names:
            for name in names:
                entries[name] = f"{entries[name]} {line.strip()}".strip()
        elif line.strip():
            break
    return entries


def value_spelling(value: Any) -> str:
    """How a config value is written on the command line (``off`` for ``None``)."""
    if value is None:
        return OFF
    if hasattr(value, "spelling"):
        return value.spelling()
    if isinstance(value, bool):
        return "on" if value else OFF
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return ",".join(map(value_spelling, value))
    return str(value)


def _scalar_parser(hint: Any) -> Callable[[str], Any]:
    if hint is int:
        return int
    if hint is float:
        return float  # NaN and infinity too: the config's checks say what its field allows
    if hint is str:
        return str
    if dataclasses.is_dataclass(hint) and hasattr(hint, "parse"):
        return hint.parse
    raise TypeError(f"no command-line parser for {hint}: give the ConfigOption a parse")


def _parser_for(hint: Any, default: Any) -> Callable[[str], Any]:
    """Text -> value of a field of type ``hint`` and default ``default``.

    ``X | None`` whose default is a value reads ``off`` as ``None`` (switched off); where the
    default is ``None`` itself, ``None`` means "not given" and ``off`` is no value of its own.
    """
    inner = _optional_inner(hint)
    if inner is None:
        return _scalar_parser(hint)
    parse = _scalar_parser(inner)
    if default is None:
        return parse
    return lambda text: SWITCHED_OFF if text == OFF else parse(text)


def argument_type(parse: Callable[[str], Any], flag: str) -> Callable[[str], Any]:
    """``parse`` as an argparse ``type``: its ``ValueError`` message becomes the usage error's."""
    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
    convert.__name__ = flag  # argparse names the type in its messages
    return convert


def _default_of(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return dataclasses.MISSING


def _help_text(description: str, default: Any, option: ConfigOption) -> str:
    """A field's description as option help: ``None`` in the command line's words, the default at the end.

    ``None`` is "off" where the default is a value or the option is a switch (the option then
    takes ``off``), else "not given". A section's default is said only for a switch (on or off).
    """
    switched = default is not None or option.switch
    # "None: off" says what the metavar's "|off" does.
    description = re.sub(r"\s*\(None: off\)|;\s*None: off(?=\))", "", description.rstrip("."))
    description = re.sub(r"\bNone\b", OFF if switched else "not given", description)
    if option.switch:
        return f"{description} (default: {'on' if default else OFF})"
    if option.const is not NO_CONSTANT:
        return description
    if default in (dataclasses.MISSING, None, "", ()) or (dataclasses.is_dataclass(default) and
                                                     not hasattr(default, "spelling")):
        return description  # what not giving it means, the description says
    if option.nargs is not None and isinstance(default, tuple):  # as the values are given: one argument each
        return f"{description} (default: {' '.join(map(value_spelling, default))})"
    return f"{description} (default: {value_spelling(default)})"


def add_config_options(parser: argparse.ArgumentParser, config_type: type, options: Sequence[ConfigOption]) -> None:
    """Add ``options`` of a command whose whole config is a ``config_type`` to ``parser``.

    Every option's default is ``None`` (not given); the help ends with the config's default.
    """
    for option in options:
        owner, field, hint = resolve_field(config_type, option.path)
        flag = option.flag or field.name.replace("_", "-")
        flags = [f"--{name}" for name in (flag, *option.aliases)]
        text = option.help or _attribute_docs(owner).get(field.name)
        if text is None:
            raise ValueError(f"{owner.__name__}.{field.name} has no description: document it in the class "
                             "docstring's Attributes or give the ConfigOption a help")
        text = _help_text(text, _default_of(field), option).replace("%", "%%")
        metavar = option.metavar or flag.upper().replace("-", "_")
        if option.const is not NO_CONSTANT:
            parser.add_argument(*flags, dest=option.dest, action="store_const", const=option.const, default=None,
                                help=text)
            continue
        if option.switch or hint is bool:
            parser.add_argument(*flags, dest=option.dest, action=argparse.BooleanOptionalAction, default=None,
                                help=text)
            continue
        parse = option.parse or _parser_for(hint, _default_of(field))
        parser.add_argument(*flags, dest=option.dest, type=argument_type(parse, flag), default=None,
                            nargs=option.nargs, metavar=option.metavar if option.choices else metavar,
                            choices=option.choices, help=text)


def _replace_at(config: Any, parts: list[str], value: Any) -> Any:
    """``config`` with the field at ``parts`` set to ``value``; ``None`` sections on the way become defaults."""
    name, rest = parts[0], parts[1:]
    if not rest:
        return dataclasses.replace(config, **{name: value})
    section = getattr(config, name)
    if section is None:
        hint = _hints(type(config))[name]
        section = (_optional_inner(hint) or hint)()
    return dataclasses.replace(config, **{name: _replace_at(section, rest, value)})


def _flag(option: ConfigOption) -> str:
    return "--" + (option.flag or option.path.rsplit(".", 1)[-1].replace("_", "-"))


def _check_no_contradiction(args: argparse.Namespace, options: Sequence[ConfigOption]) -> None:
    """Refuse a switch turned off together with an option of the section it switches."""
    given = [o for o in options if getattr(args, o.dest, None) is not None]
    for switch in (o for o in given if o.switch and getattr(args, o.dest) is False):
        inside = [o for o in given if o.path.startswith(switch.path + ".")]
        if inside:
            raise ValueError(f"--no-{_flag(switch)[2:]} switches off what {_flag(inside[0])} sets; give one of them")


def apply_options(config: Config, args: argparse.Namespace, options: Sequence[ConfigOption]) -> Config:
    """``config`` with the options that were given on the command line applied, in ``options`` order.

    An option inside an optional section that is off switches the section on (with its
    defaults); a switch turned on keeps a section the config already has.

    Raises:
        ValueError: a switch turned off with an option of its own section.
    """
    _check_no_contradiction(args, options)
    for option in options:
        value = getattr(args, option.dest, None)
        if value is None:
            continue
        parts = option.path.split(".")
        if value is SWITCHED_OFF:
            value = None
        elif option.switch:
            _, _, hint = resolve_field(type(config), option.path)
            section = _optional_inner(hint)
            if section is not None:
                current = _value_at(config, parts)
                value = (current if current is not None else section()) if value else None
        if isinstance(value, list):  # nargs
            value = tuple(value)
        elif isinstance(value, dict):  # several fields of the section at ``path`` (see ConfigOption.parse)
            for name, field_value in value.items():
                config = _replace_at(config, [*parts, name], field_value)
            continue
        config = _replace_at(config, parts, value)
    return config


def _value_at(config: Any, parts: list[str]) -> Any:
    """The value at a field path, ``None`` where a section on the way is ``None``."""
    for name in parts:
        if config is None:
            return None
        config = getattr(config, name)
    return config


def read_config_file(config_type: type[Config], args: argparse.Namespace) -> Config:
    """The config of ``--config FILE`` (JSON or TOML), or the defaults when no file is given."""
    return load_config_file(config_type, args.config) if args.config else config_type()


def add_command_config(parser: argparse.ArgumentParser, config_type: type, options: Sequence[ConfigOption],
                       read_base: Callable[[type, argparse.Namespace], Any] = read_config_file,
                       config_help: str = "the command's whole config from a JSON or TOML (.toml) file, as "
                       "--print-config writes it; options given as well override it") -> None:
    """``--config``, ``--print-config`` and ``options`` of a command whose whole config is a ``config_type``.

    The parsed command line then carries what :func:`command_config` needs: the command's
    ``run`` receives the config, and ``--print-config`` prints it instead (see
    :func:`pmatch_sfm.cli.main.main`).

    Args:
        parser: the command's parser.
        config_type: the config dataclass.
        options: the fields it exposes.
        read_base: ``(config_type, args)`` -> the config the options apply to (default: the
            ``--config`` file, else the defaults).
        config_help: the help of ``--config``.
    """
    parser.add_argument("--config", metavar="FILE", default=None, help=config_help)
    parser.add_argument("--print-config", action="store_true", default=None,
                        help="print the effective config as JSON and exit without running")
    add_config_options(parser, config_type, options)
    parser.set_defaults(config_spec=(config_type, tuple(options), read_base))


def command_config(args: argparse.Namespace) -> Any | None:
    """The config a command parsed by :func:`add_command_config` runs with: its base, then the options.

    ``None`` for a command without a config.
    """
    spec = getattr(args, "config_spec", None)
    if spec is None:
        return None
    config_type, options, read_base = spec
    return apply_options(read_base(config_type, args), args, options)


def print_config(config: Any) -> None:
    """Print ``config`` as JSON (the ``--print-config`` output)."""
    print(json_text(to_dict(config)))
