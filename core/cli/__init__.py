"""The ``crankpress`` command: one subcommand per job, each with its own --help."""

from __future__ import annotations

import contextlib
import errno
import sys
from pathlib import Path

from .signals import INTERRUPTED_STATUS, command_signals, interrupted_line, signal_name_of

TYPE_CHECKING = False  # typing (~5 ms) and argparse (~7 ms) wait until main's signal handlers are in place
if TYPE_CHECKING:
    import argparse
    from collections.abc import Sequence
    from typing import Any


DESCRIPTION = """\
crankpress - acquisition, processing and cylinder-pressure reconstruction for engine
test beds. Everything runs on the built-in simulated test bed when no hardware is present.

typical session (docs/tutorial.md walks through it):
  crankpress demo                      # the whole job on the simulated test bed
  crankpress record --coast-down -o recordings/coastdown.mcap
  crankpress calibrate recordings/coastdown.mcap -o recordings/encoder.json
  crankpress record --rpm 1000 --load 10 --cycles 400 -o recordings/nominal.mcap
  crankpress process recordings/nominal.mcap --encoder recordings/encoder.json \\
      -o recordings/nominal_processed.mcap
  crankpress train recordings/nominal_processed.mcap -o models/va
  crankpress view recordings/nominal_processed.mcap --model models/va.json
"""


#: The function of ``crankpress.cli`` that registers each command (``module.function``).
#: :func:`main` builds the parser of the one command it runs with that function only
#: (``crankpress train``'s defaults import the model and numba, a second that every other
#: command would wait before its first line), the full parser for ``--help`` and an unknown
#: name; tests/cli/test_progress_cli.py checks it against the full parser.
COMMAND_MODULES = {"demo": "demo.add_demo", "record": "record.add_record", "import": "record.add_import",
                   "sim-config": "record.add_sim_config", "info": "recordings.add_info",
                   "recover": "recordings.add_recover", "engine-config": "engine.add_engine_config",
                   "calibrate": "process.add_calibrate", "process": "process.add_process", "tdc": "tdc.add_tdc",
                   "train": "model.add_train", "evaluate": "model.add_evaluate", "predict": "model.add_predict",
                   "model-info": "model.add_model_info",
                   "study": "model.add_study", "view": "viewer.add_view", "plot": "plot.add_plot",
                   "warm": "warm.add_warm", "results-dbc": "can_results.add_results_dbc",
                   "results-log": "can_results.add_results_log", "export": "export.add_export",
                   "batch": "batch.add_batch"}


def command_named(argv: Sequence[str]) -> str | None:
    """The command ``argv`` runs when only ``--debug`` comes before it (else None: the full parser)."""
    for word in argv:
        if word != "--debug":
            return word if word in COMMAND_MODULES else None
    return None


def build_parser(only: str | None = None, *, later: bool = False) -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered; with ``only`` (a key of
    :data:`COMMAND_MODULES`), that one alone; with ``later`` (``crankpress --help``), the options
    that import much added only when their command is parsed (:class:`~crankpress.cli.options.LaterCommands`)."""
    import argparse

    from .options import LaterCommands

    parser = argparse.ArgumentParser(
        prog="crankpress", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )

    class Version(argparse._VersionAction):
        """``--version`` among other words (alone, :func:`_run` answers it): the release, looked up
        only then (importlib.metadata is a tenth of ``crankpress --help``)."""

        def __call__(self, parser: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> None:
            from .. import __version__

            self.version = f"crankpress {__version__}"
            super().__call__(parser, *args, **kwargs)

    parser.add_argument("--version", action=Version)
    parser.add_argument("--debug", action="store_true",
                        help="on an error, show the Python traceback above the one-line message")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND",
                                action=LaterCommands if later else argparse._SubParsersAction)
    if only is not None:
        import importlib

        module_name, function = COMMAND_MODULES[only].rsplit(".", 1)
        getattr(importlib.import_module(f"{__name__}.{module_name}"), function)(sub)
        sub.choices[only].set_defaults(command=only)
        return parser
    from .batch import COMMANDS as BATCH
    from .can_results import COMMANDS as CAN_RESULTS
    from .demo import add_demo
    from .engine import COMMANDS as ENGINE
    from .export import COMMANDS as EXPORT
    from .model import COMMANDS as MODEL
    from .plot import COMMANDS as PLOT
    from .process import COMMANDS as PROCESS
    from .record import add_import, add_record, add_sim_config
    from .recordings import add_info, add_recover
    from .tdc import COMMANDS as TDC
    from .viewer import COMMANDS as VIZ
    from .warm import add_warm

    add_demo(sub)
    acquire = (add_record, add_import, add_info, add_recover, add_sim_config)
    for add in acquire + ENGINE + PROCESS + TDC + MODEL + VIZ + PLOT + CAN_RESULTS + (add_warm,) + EXPORT + BATCH:
        add(sub)
    for name, command in sub.choices.items():
        command.set_defaults(command=name)
    return parser


#: Exit status of an error crankpress names: bad input, a refused option, a damaged file.
ERROR_STATUS = 2

#: Exit status of an internal error: an exception crankpress did not raise on purpose (a bug
#: to report, with the ``--debug`` traceback).
INTERNAL_ERROR_STATUS = 3

#: Exceptions of the parsers of text formats crankpress reads (TOML, JSON, text encodings):
#: the file is malformed, which is the user's input to fix, not a bug.
_DECODE_ERRORS = ("TOMLDecodeError", "JSONDecodeError", "UnicodeDecodeError")


#: What to do about an error of the operating system, by errno (None: any other).
_OS_ADVICE = {
    errno.ENOSPC: "free space on that disk, or write to another one",
    errno.ENOENT: "check the path",
    errno.ENOTDIR: "check the path",
    errno.EISDIR: "give a file, not a folder",
    errno.EACCES: "check the file's permissions, or use another path",
    errno.EPERM: "check the file's permissions, or use another path",
    errno.EROFS: "write to another folder",
    errno.EEXIST: "remove it, or choose another name",
    None: "check the path and the disk",
}


def is_own_error(exc: BaseException) -> bool:
    """Whether ``exc`` says what is wrong with the input in crankpress's words (or the
    system's, for a file): an error class of crankpress, an OSError, a malformed TOML/JSON
    or text file, or a ValueError raised by a ``raise`` statement in crankpress's own code.

    Anything else (an IndexError, a ValueError from inside numpy, ``int(nan)``, an unpacking
    that did not fit) is an internal error: crankpress did not check what it should have.
    """
    if isinstance(exc, OSError) or type(exc).__module__.startswith("crankpress"):
        return True
    if type(exc).__name__ in _DECODE_ERRORS:
        return True
    if type(exc) is ValueError and exc.__traceback__ is not None:
        import linecache
        import re

        tb = exc.__traceback__
        while tb.tb_next is not None:
            tb = tb.tb_next
        module = tb.tb_frame.f_globals.get("__name__", "")
        line = linecache.getline(tb.tb_frame.f_code.co_filename, tb.tb_lineno)
        return module.split(".")[0] == "crankpress" and re.search(r"\braise\b", line) is not None
    return False


def error_line(exc: BaseException) -> str:
    """``exc`` as the one line after ``error:``: the file or option first, then what is wrong.

    crankpress's own errors (:func:`is_own_error`) name their file already; an OSError gets
    its file name put first. Running out of memory, nesting too deep for Python's stack and
    arithmetic that overflowed are said in words (the input and its options are to blame;
    ``main`` names the input). Anything else is an internal error, shown with its type
    (``main`` adds what the command was doing).
    """
    if isinstance(exc, OSError) and exc.filename is not None:
        text = f"{exc.filename}: {exc.strerror or exc}; {_OS_ADVICE.get(exc.errno, _OS_ADVICE[None])}"
    elif isinstance(exc, OSError) and exc.errno is not None:
        text = f"{exc}; {_OS_ADVICE.get(exc.errno, _OS_ADVICE[None])}"
    elif is_own_error(exc):
        text = str(exc) or type(exc).__name__
    elif isinstance(exc, MemoryError):
        text = ("not enough memory for this input with these options; use smaller sizes "
                "(chunk sizes, cycles, neurons) or a shorter input")
    elif isinstance(exc, RecursionError):
        text = "nested too deeply to be read (lists or tables within each other)"
    elif isinstance(exc, ArithmeticError):
        what = {ZeroDivisionError: "divided by zero", OverflowError: "overflowed"}.get(type(exc), "failed")
        text = f"the arithmetic {what}: a number in the input or the options is out of range; check their values"
    else:
        text = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    return " ".join(text.split())


def is_internal_error(exc: BaseException) -> bool:
    """Whether ``exc`` ends a command as an internal error (:data:`INTERNAL_ERROR_STATUS`),
    see :func:`error_line`."""
    return not (is_own_error(exc) or isinstance(exc, (MemoryError, RecursionError, ArithmeticError)))


def show_warning_as_note(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                         file: Any = None, line: str | None = None) -> None:
    """``warnings.showwarning`` of the command line: a warning that reaches it (crankpress
    prevents the numerical ones at their source) is one line ``note: <message>`` on stderr,
    without the source file, line and warning class Python would print."""
    text = " ".join(str(message).split()) or category.__name__
    with contextlib.suppress(OSError, ValueError):  # stderr closed (a broken pipe)
        print(f"note: {text}", file=sys.stderr if file is None else file)


def internal_error_line(line: str, command: str, paths: Sequence[str]) -> str:
    """The line after ``error:`` of an internal error: what the command was doing (its name and
    inputs), the exception (:func:`error_line`), and to report it."""
    on = f" on {', '.join(paths)}" if paths else ""
    return (f"internal error in crankpress {command}{on}: {line}; please report it with the output "
            "of the same command with --debug")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``crankpress`` and ``python -m crankpress``; returns the exit status.

    Every error ends as one line ``error: <file or option>: <what is wrong>`` on stderr and
    exit status 2; an exception crankpress did not expect as ``error: internal error in
    crankpress COMMAND ...`` and status 3 (``--debug`` prints the traceback first). SIGINT,
    SIGTERM and SIGHUP end any command, at any moment from this function's first line, with
    one line ``interrupted`` and status 130 (a recording: its file kept, see
    :mod:`crankpress.cli.signals`). A Python warning is a line ``note: ...``
    (:func:`show_warning_as_note`). ``argv`` None: the process's own command line (signals
    are ignored once the command has returned, while the process exits); a list: a call from
    Python, whose signal handlers are put back on return.
    """
    previous = command_signals("start")  # before any slow import: a signal now ends at once
    import warnings  # loaded at Python's start-up already

    shown = warnings.showwarning
    warnings.showwarning = show_warning_as_note
    status = INTERRUPTED_STATUS
    try:
        status = _run(argv)
    except KeyboardInterrupt as exc:
        _print_interrupted(signal_name_of(exc))
    except Exception as exc:  # before the command ran (an import, the parser): still one line
        print(f"error: internal error in crankpress: {error_line(exc)}; please report it", file=sys.stderr)
        status = INTERNAL_ERROR_STATUS
    finally:
        warnings.showwarning = shown
        if argv is None:
            command_signals("done")
        else:
            command_signals("restore", previous)
    return status


def _print_interrupted(signal_name: str | None) -> None:
    """The ``interrupted`` line on stderr, after a note for each output the command had already
    written whole (kept: a signal removes only unfinished outputs)."""
    output = sys.modules.get("crankpress.recording.output")  # not loaded: no command scope ran
    for path in output.take_committed_outputs() if output is not None else ():
        if path.exists():  # (a command may remove its output again, e.g. one without a usable cycle)
                print(f"note: {path} was written whole before the signal; kept", file=sys.stderr)
    print(interrupted_line(signal_name), file=sys.stderr)


def _run(argv: Sequence[str] | None) -> int:
    """:func:`main` under its signal handlers: parse, run the command, report an error."""
    words = list(sys.argv[1:] if argv is None else argv)
    if [w for w in words if w != "--debug"] == ["--version"]:  # what the full parser says, without building it
        from .. import __version__

        print(f"crankpress {__version__}")
        return 0
    import traceback

    from ..recording.output import declare_output, reading
    from .options import check_inputs, input_arguments, input_paths

    only = command_named(words)
    parser = build_parser(only, later=only is None)
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return ERROR_STATUS
    command_signals("work")  # from here a signal raises KeyboardInterrupt: outputs are cleaned up
    try:
        check_inputs(parser, args)
        with reading(input_paths(parser, args)):  # no output may replace a file the command reads
            if isinstance(getattr(args, "output", None), Path):
                declare_output(args.output, "output")
            if getattr(args, "viewer", None) is not None:
                from .viewer import check_viewer_save

                check_viewer_save(args)
            return int(args.func(args) or 0)
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0
    except Exception as exc:  # every error: one line, the traceback only with --debug
        from .signals import interrupting_signal

        if (name := interrupting_signal()) is not None:  # the signal, turned into another exception
            _print_interrupted(name)
            return INTERRUPTED_STATUS
        if args.debug:
            traceback.print_exc()
        line = error_line(exc)
        paths = [str(p) for _, p, _ in input_arguments(parser, args)]
        if is_internal_error(exc):
            print(f"error: {internal_error_line(line, args.command, paths)}", file=sys.stderr)
            return INTERNAL_ERROR_STATUS
        named = [v for vs in vars(args).values() for v in (vs if isinstance(vs, list) else [vs])
                 if isinstance(v, Path) and (str(v) in line or v.name in line)]
        if paths and not line.startswith("-") and not named:
            line = f"{', '.join(paths)}: {line}"  # an error from deep inside: name what was being read
        print(f"error: {line}", file=sys.stderr)
        return ERROR_STATUS
