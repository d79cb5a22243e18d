"""The ``crankpress`` command: one subcommand per job, each with its own --help."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from .. import __version__

DESCRIPTION = """\
crankpress - acquisition, processing and cylinder-pressure reconstruction for engine
test beds. Everything runs on the built-in simulated test bed when no hardware is present.

typical session (docs/tutorial.md walks through it):
  crankpress demo                      # the whole job on the simulated test bed
  crankpress record --coast-down -o recordings/coastdown.mcap
  crankpress calibrate recordings/coastdown.mcap -o recordings/encoder.json
  crankpress record --rpm 1000 --load 10 --cycles 400 -o recordings/nominal.mcap
  crankpress process recordings/nominal.mcap --encoder recordings/encoder.json -o recordings/nominal_p.mcap
  crankpress train recordings/nominal_p.mcap -o models/va
  crankpress view recordings/nominal_p.mcap --model models/va.json
"""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    from .demo import add_demo
    from .engine import COMMANDS as ENGINE
    from .model import COMMANDS as MODEL
    from .process import COMMANDS as PROCESS
    from .record import add_import, add_record, add_sim_config
    from .recordings import add_info, add_recover
    from .tdc import COMMANDS as TDC
    from .viewer import COMMANDS as VIZ

    parser = argparse.ArgumentParser(
        prog="crankpress", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"crankpress {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="on an error, show the Python traceback above the one-line message")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    add_demo(sub)
    acquire = (add_record, add_import, add_info, add_recover, add_sim_config)
    for add in acquire + ENGINE + PROCESS + TDC + MODEL + VIZ:
        add(sub)
    for name, command in sub.choices.items():
        command.set_defaults(command=name)
    return parser


def error_line(exc: BaseException) -> str:
    """``exc`` as the one line after ``error:``: the file or option first, then what is wrong.

    crankpress's own errors name their file already; an OSError gets its file name put
    first; anything else is shown with its type (the file is added by the caller's context).
    """
    if isinstance(exc, OSError) and exc.filename is not None:
        text = f"{exc.filename}: {exc.strerror or exc}"
    else:
        text = str(exc) or type(exc).__name__
        if not type(exc).__module__.startswith("crankpress") and type(exc) is not ValueError:
            text = f"{type(exc).__name__}: {text}"
    return " ".join(text.split())


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``crankpress`` and ``python -m crankpress``; returns the exit status.

    Every error ends as one line ``error: <file or option>: <what is wrong>`` on stderr and
    exit status 2 (``--debug`` prints the traceback first); Ctrl-C, SIGTERM and SIGHUP
    during a recording end it with status 130.
    """
    import traceback

    from ..recording.output import declare_output, reading
    from .options import check_inputs, input_arguments, input_paths

    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        check_inputs(parser, args)
        with reading(input_paths(parser, args)):  # no output may replace a file the command reads
            if isinstance(getattr(args, "output", None), Path):
                declare_output(args.output, "output")
            if getattr(args, "viewer", None) is not None:
                from .viewer import check_viewer_save

                check_viewer_save(args)
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0
    except Exception as exc:  # every error: one line, the traceback only with --debug
        if args.debug:
            traceback.print_exc()
        line = error_line(exc)
        paths = [str(p) for _, p, _ in input_arguments(parser, args)]
        named = [v for v in vars(args).values() if isinstance(v, Path) and (str(v) in line or v.name in line)]
        if paths and not line.startswith("-") and not named:
            line = f"{', '.join(paths)}: {line}"  # an error from deep inside: name what was being read
        print(f"error: {line}", file=sys.stderr)
        return 2
