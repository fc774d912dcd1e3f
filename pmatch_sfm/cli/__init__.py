"""The ``pmatch-sfm`` command line: one module per command, options generated from the configs.

Each command module holds its parser (``add_parser``), the table of config fields it exposes
(:class:`~pmatch_sfm.cli.options.ConfigOption`) and ``run``, which builds the config and calls
one function of the library; :mod:`.options` turns the configs into options.
"""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
