"""What the command modules share, declared once: how a subcommand is registered
(:func:`add_command`) and the options of the commands that write a file
(``-o/--output``, ``--overwrite``, ``-q/--quiet``), spelt and explained the same way everywhere.
"""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_command", "add_output", "add_overwrite", "add_quiet", "add_write_options"]


def add_output(parser, help: str, *, required: bool = False, **kwargs) -> None:
    """``-o/--output PATH``: the file (or stem) the command writes; ``help`` says which."""
    parser.add_argument("-o", "--output", type=Path, required=required, help=help, **kwargs)


def add_overwrite(parser) -> None:
    """``--overwrite``: replace an existing output (commands refuse to by default)."""
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output file")


def add_quiet(parser, help: str = "no progress bar") -> None:
    """``-q/--quiet``: no progress bar."""
    parser.add_argument("-q", "--quiet", action="store_true", help=help)


def add_write_options(parser, output_help: str | None = None, *, required: bool = False,
                      quiet: bool = True) -> None:
    """``-o/--output`` (when ``output_help`` is given), ``--overwrite`` and, with ``quiet``,
    ``-q/--quiet``, in that order: the options of a command that writes a recording."""
    if output_help is not None:
        add_output(parser, output_help, required=required)
    add_overwrite(parser)
    if quiet:
        add_quiet(parser)


def add_command(sub, name: str, run, *, help: str, description: str, epilog: str):
    """Register subcommand ``name`` on ``sub`` and return its parser.

    ``help`` is its line in ``crankpress --help``; ``description`` and ``epilog`` (the
    examples, kept as written) make its own ``--help``; ``run(args)`` does the job.
    """
    p = sub.add_parser(name, help=help, description=description, epilog=epilog,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=run)
    return p
