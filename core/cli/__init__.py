"""The ``crankpress`` command: one subcommand per job, each with its own --help."""

from __future__ import annotations

import argparse
import sys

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
    from ..demo import add_demo
    from .acquire import COMMANDS as ACQUIRE
    from .model import COMMANDS as MODEL
    from .process import COMMANDS as PROCESS
    from .viewer import COMMANDS as VIZ

    parser = argparse.ArgumentParser(
        prog="crankpress", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"crankpress {__version__}")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    add_demo(sub)
    for add in ACQUIRE + PROCESS + MODEL + VIZ:
        add(sub)
    return parser


def main(argv=None) -> int:
    """Entry point of ``crankpress`` and ``python -m crankpress``; returns the exit status."""
    from ..acquire.sources import SourceError
    from ..model.io import ModelFileError
    from ..process.calibration import CalibrationError
    from ..recording.reader import RecordingError
    from ..recording.recorder import RecordingExistsError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (RecordingError, RecordingExistsError, SourceError, CalibrationError, ModelFileError, FileExistsError,
            FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0
