"""The ``pmatch-sfm`` parser, with every subcommand, and the entry point."""

from __future__ import annotations

import argparse
import sys

from .. import __version__
from ..log import configure_logging
from . import benchmark, export, localize, match, reconstruct, train, train_tools
from .errors import describe_error, termination_as_interrupt
from .options import command_config, print_config

VERBOSE_HELP = "debug logging and COLMAP's own log lines (by default only its warnings show)"


def build_parser() -> argparse.ArgumentParser:
    """The ``pmatch-sfm`` argument parser with every subcommand."""
    parser = argparse.ArgumentParser(prog="pmatch-sfm", description="PMatch dense matching for COLMAP SfM")
    parser.add_argument("--version", action="version", version=f"pmatch-sfm {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", default=None, help=VERBOSE_HELP)
    subparsers = parser.add_subparsers(dest="command", required=True)
    for command in (reconstruct, localize, export, match):
        command.add_parser(subparsers)
    training = subparsers.add_parser("train", help="train PMatch: pMIM pretraining, transfer, finetuning")
    stages = training.add_subparsers(dest="stage", required=True)
    train.add_parsers(stages)
    train_tools.add_parsers(stages)
    benchmark.add_parser(subparsers)
    _add_verbose_everywhere(subparsers)
    return parser


def _add_verbose_everywhere(subparsers: argparse._SubParsersAction) -> None:
    """Accepts ``-v`` after any subcommand too (``pmatch-sfm reconstruct ... -v``)."""
    for sub in subparsers.choices.values():
        # SUPPRESS: a subcommand without -v leaves the top-level value alone.
        sub.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help=VERBOSE_HELP)
        for action in sub._actions:
            if isinstance(action, argparse._SubParsersAction):
                _add_verbose_everywhere(action)


def main(argv: list[str] | None = None) -> int:
    """Run the ``pmatch-sfm`` command line.

    Args:
        argv: the arguments (``None``: ``sys.argv[1:]``).

    Returns:
        The exit code: 0 on success, 1 for a failure, 2 for a usage error, 130 when interrupted.
        Errors are one line on standard error; ``-v`` shows the traceback of unexpected ones.
    """
    args = build_parser().parse_args(argv)
    configure_logging(bool(args.verbose))
    try:
        config = command_config(args)  # every setting checked before any work
        if getattr(args, "print_config", None):
            print_config(config)
            return 0
        with termination_as_interrupt():
            return args.run(args) if config is None else args.run(args, config)
    except KeyboardInterrupt:
        print(f"pmatch-sfm {args.command}: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    except Exception as error:
        code, message = describe_error(error)
        if args.verbose and code == 1:
            raise
        print(f"pmatch-sfm {args.command}: error: {message}", file=sys.stderr)
        return code
