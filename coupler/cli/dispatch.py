"""The ``coupler`` dispatcher: one subparser per command module, then the module's ``run``.

Every command is a module with ``HELP``, ``add_args(parser)`` and
``run(args, progress) -> int`` (after meshio's ``_cli``); the dispatcher parses and hands
the module to the conventions of its family: the pipeline commands' signals and exit
codes (:func:`coupler.cli.common.run_guarded`), or the ``erosion`` group's one-line
errors (:func:`coupler.cli.erosion.common.run_guarded`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import NamedTuple

from coupler import __version__
from coupler.cli import (
    case,
    compareflow,
    ensemble,
    erosion,
    run,
    status,
    study,
    submit,
    verify,
)
from coupler.cli import common as pipeline_commands
from coupler.cli.common import CommandParser, Runner, UsageError
from coupler.cli.erosion import common as erosion_commands

__all__ = ["COMMANDS", "Command", "build_parser", "erosion_main", "main"]

DESCRIPTION = "The ``coupler`` command line: a thin layer over :mod:`coupler.pipeline` and friends."


class Command(NamedTuple):
    """A registered command: its module and how its family runs it."""

    module: ModuleType
    guard: Callable[[Runner, argparse.Namespace], int]


COMMANDS: dict[str, Command] = {
    "case": Command(case, pipeline_commands.run_guarded),
    "run": Command(run, pipeline_commands.run_guarded),
    "status": Command(status, pipeline_commands.run_guarded),
    "study": Command(study, pipeline_commands.run_guarded),
    "compare-flow": Command(compareflow, pipeline_commands.run_guarded),
    "verify": Command(verify, pipeline_commands.run_guarded),
    "ensemble": Command(ensemble, pipeline_commands.run_guarded),
    "submit": Command(submit, pipeline_commands.run_guarded),
    "erosion": Command(erosion, erosion_commands.run_guarded),
}


def build_parser() -> tuple[CommandParser, dict[str, CommandParser]]:
    """The ``coupler`` parser, and each command's subparser by name."""
    parser = CommandParser(prog="coupler", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"coupler {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="cmd", required=True)
    subparsers = {}
    for name, command in COMMANDS.items():
        subparsers[name] = sub.add_parser(name, help=command.module.HELP)
        command.module.add_args(subparsers[name])
    return parser, subparsers


def _parse(argv: Sequence[str] | None) -> argparse.Namespace | int:
    parser, subparsers = build_parser()
    try:
        args, extra = parser.parse_known_args(list(argv) if argv is not None else None)
        if extra:
            # argparse leaves unknown arguments to the top parser; a command whose
            # errors are one line (the erosion group) reports them itself
            group = subparsers[args.cmd]
            owner = group if group.one_line_prog is not None else parser
            owner.error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # --help, --version, or argparse's usage error (printed)
        return int(exc.code or 0)
    except UsageError as exc:
        print(f"{exc.prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``coupler`` command.

    Args:
        argv: Arguments without the program name (default ``sys.argv[1:]``).

    Returns:
        The exit code: 0 success, 1 a failure, 2 bad input; 130 or 143 when interrupted.
    """
    args = _parse(argv)
    if isinstance(args, int):
        return args
    command = COMMANDS[args.cmd]
    return command.guard(command.module.run, args)


def erosion_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``erosion`` alias: ``erosion X ...`` is ``coupler erosion X ...``.

    Args:
        argv: Arguments without the program name (default ``sys.argv[1:]``).
    """
    return main(["erosion", *(sys.argv[1:] if argv is None else argv)])
