"""What the command modules share, declared once: how a subcommand is registered
(:func:`add_command`), the options of the commands that write a file
(``-o/--output``, ``--overwrite``, ``-q/--quiet``), spelt and explained the same way everywhere,
and the checked types of numeric options (:func:`option_type`, :data:`POSITIVE_FLOAT` ...):
a value outside its range is refused by argparse, naming the option, before any work starts.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..number_format import number

if TYPE_CHECKING:
    from ..recording.output import OutputKind

__all__ = ["add_command", "add_when_parsed", "LaterCommands",
           "add_input", "add_inputs", "add_output", "add_overwrite", "beside_input", "output_or_default",
           "add_quiet", "add_write_options",
           "check_inputs", "refuses_existing", "option_type", "POSITIVE_FLOAT", "FINITE_FLOAT", "POSITIVE_INT",
           "NON_NEGATIVE_INT", "SEED", "FRACTION", "crank_step"]


def option_type(convert: Callable[[str], Any]) -> Callable[[str], Any]:
    """``convert`` as an argparse ``type``: its ValueError message becomes the error argparse
    prints (``argument --rpm: 'nan': must be a finite number > 0 rpm``) instead of argparse's
    ``invalid number value``."""
    if convert in (str, Path) or getattr(convert, "is_option_type", False):
        return convert

    def checked(text: str) -> Any:
        try:
            return convert(text)
        except (TypeError, ValueError) as exc:
            raise argparse.ArgumentTypeError(str(exc) or f"invalid value {text!r}") from None

    checked.__name__ = getattr(convert, "__name__", "value")
    checked.is_option_type = True  # type: ignore[attr-defined]
    return checked


#: A finite number > 0 (rates, durations, speeds, steps).
POSITIVE_FLOAT = option_type(number(float, above=0))
#: A finite number (a load, an angle).
FINITE_FLOAT = option_type(number(float))
#: A whole number >= 1 (counts, sizes).
POSITIVE_INT = option_type(number(int, at_least=1))
#: A whole number >= 0 (gaps, delays).
NON_NEGATIVE_INT = option_type(number(int, at_least=0))
#: A random seed: a whole number from 0 to 2**32 - 1 (what numpy's generators take).
SEED = option_type(number(int, at_least=0, at_most=2**32 - 1))
#: A fraction: a number > 0 and <= 1.
FRACTION = option_type(number(float, above=0, at_most=1))

#: The fine crank-angle grid every analysis grid is a multiple of, deg.
FINE_GRID_DEG = 0.1


def crank_step(divides_deg: float, at_most_deg: float, example: str) -> Callable[[str], float]:
    """A ``--step`` type: a crank-angle grid step in deg, a whole multiple of the 0.1 deg fine grid
    that divides ``divides_deg`` (so the grid repeats every cycle, or every half-cycle),
    at most ``at_most_deg``."""
    positive = number(float, above=0, unit="deg")

    def step(text: str) -> float:
        value = float(positive(text))
        tenths = value / FINE_GRID_DEG
        ok = value <= at_most_deg and abs(tenths - round(tenths)) < 1e-6
        ok = ok and abs(divides_deg / value - round(divides_deg / value)) < 1e-6
        if not ok:
            raise ValueError(f"{text!r}: must be a whole multiple of the {FINE_GRID_DEG:g} deg fine grid that "
                             f"divides {divides_deg:g}, at most {at_most_deg:g} deg; e.g. {example}")
        return value

    step.__name__ = "crank step"
    return option_type(step)


def add_output(parser: argparse.ArgumentParser, help: str, *, required: bool = False, **kwargs: Any) -> None:
    """``-o/--output PATH``: the file (or stem) the command writes; ``help`` says which (and its
    default: :func:`beside_input` for an output made from an input)."""
    parser.add_argument("-o", "--output", type=Path, required=required, help=help, **kwargs)


def beside_input(kind: OutputKind, tag: str = "", example: str = "x.mcap") -> str:
    """The ``-o`` help's default of an output of ``kind`` made from an input, shown on ``example``
    by :func:`~crankpress.recording.output.default_output` itself: ``default: beside the input,
    x.mcap -> x_processed.mcap``."""
    from ..recording.output import default_output

    return f"default: beside the input, {example} -> {default_output(example, kind, tag).as_posix()}"


def output_or_default(args: argparse.Namespace, source: Path, kind: OutputKind, tag: str = "") -> Path:
    """``-o`` when given, else the default beside ``source``
    (:func:`~crankpress.recording.output.default_output`), announced as the command's output
    (:func:`~crankpress.recording.output.declare_output`) and stored in ``args.output``."""
    from ..recording.output import declare_output, default_output

    if args.output is None:
        args.output = default_output(source, kind, tag)
        declare_output(args.output, "output")
    return Path(args.output)


def add_overwrite(parser: argparse.ArgumentParser) -> None:
    """``--overwrite``: replace an existing output (commands refuse to by default; an input is
    never replaced, with ``--overwrite`` neither)."""
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing output file (never one of the inputs)")


def add_adc_clock_option(parser: argparse._ActionsContainer) -> None:
    """``--adc-clock-ppm PPM``: the ADC's clock against the counters' (``process``, ``tdc``, ``batch``)."""
    parser.add_argument("--adc-clock-ppm", type=FINITE_FLOAT, default=0.0, metavar="PPM",
                        help="the ADC's sample clock runs PPM ppm fast against the counters' (negative: slow), as "
                             "`process` measures it when it warns that the pressure drifts against the crank: the "
                             "samples are placed on the crank at the stated rate times 1 + PPM 1e-6 (also for "
                             "estimating the TDC offset); a derived file stores it in its provenance (default 0)")


def add_quiet(parser: argparse.ArgumentParser, help: str = "no progress bar") -> None:
    """``-q/--quiet``: no progress bar."""
    parser.add_argument("-q", "--quiet", action="store_true", help=help)


def add_write_options(parser: argparse.ArgumentParser, output_help: str | None = None, *, required: bool = False,
                      quiet: bool = True) -> None:
    """``-o/--output`` (when ``output_help`` is given), ``--overwrite`` and, with ``quiet``,
    ``-q/--quiet``, in that order: the options of a command that writes a recording."""
    if output_help is not None:
        add_output(parser, output_help, required=required)
    add_overwrite(parser)
    if quiet:
        add_quiet(parser)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """A command's --help: the description's and epilog's lines of prose wrapped to the terminal,
    the lines that start with a space (examples, layouts) and empty lines kept as written."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        import textwrap

        return "\n".join(indent + line if not line or line[0] == " " else
                         textwrap.fill(line, width, initial_indent=indent, subsequent_indent=indent,
                                       break_on_hyphens=False, break_long_words=False)
                         for line in text.splitlines())


def add_command(sub: argparse._SubParsersAction, name: str, run: Callable[[argparse.Namespace], Any], *, help: str,
                description: str, epilog: str) -> argparse.ArgumentParser:
    """Register subcommand ``name`` on ``sub`` and return its parser.

    ``help`` is its line in ``crankpress --help``; ``description`` and ``epilog`` (the
    examples, kept as written; prose wrapped: :class:`HelpFormatter`) make its own ``--help``;
    ``run(args)`` does the job.
    """
    p = sub.add_parser(name, help=help, description=description, epilog=epilog, formatter_class=HelpFormatter)
    p.set_defaults(func=run)
    return p


class LaterCommands(argparse._SubParsersAction):
    """The subcommands of the parser :func:`crankpress.cli.main` builds for ``crankpress --help``
    (and an unknown command): a command's options that import much (:func:`add_when_parsed`)
    are added only if that command is parsed after all."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.later: dict[str, Callable[[], None]] = {}

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        add = self.later.pop(values[0], None) if values else None
        if add is not None:
            add()
        super().__call__(parser, namespace, values, option_string)


def add_when_parsed(sub: argparse._SubParsersAction, name: str, add: Callable[[], None]) -> None:
    """``add()``, the options of command ``name`` that need heavy imports (``record`` and ``import``
    import every source, and with them numpy): at once, or on the parser of ``crankpress --help``
    (:class:`LaterCommands`) when command ``name`` is parsed."""
    if isinstance(sub, LaterCommands):
        sub.later[name] = add
    else:
        add()


def add_input(parser: argparse._ActionsContainer, *flags: str, expects: str,
              names: Callable[[Path], list[Path]] | None = None, **kwargs: Any) -> argparse.Action:
    """A file the command reads (``type=Path``); ``expects`` says what it must be ("a .mcap
    recording"). :func:`check_inputs` refuses a missing, empty, special or folder path before
    the command starts, naming the file (and option) and what was expected. ``names(path)``:
    the further files that file makes the command read (a model's weights), also in the
    command's input set (:func:`input_paths`)."""
    action = parser.add_argument(*flags, type=Path, **kwargs)
    action.expects = expects  # type: ignore[attr-defined]  # read back by input_arguments (getattr)
    action.names = names  # type: ignore[attr-defined]
    return action


GLOB_CHARS = "*?["


class _ExpandGlobs(argparse.Action):
    """Paths of a ``nargs="+"`` input; an argument that names no file but holds ``* ? [`` is
    a pattern (a quoted glob, which the shell did not expand), replaced by the files it
    matches, sorted; a pattern that matches nothing is kept for :func:`check_inputs` to name."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        import glob

        paths: list[Path] = []
        for v in values:
            matches = sorted(glob.glob(v)) if any(c in v for c in GLOB_CHARS) and not Path(v).exists() else []
            paths.extend(Path(m) for m in matches or [v])
        setattr(namespace, self.dest, paths)


def add_inputs(parser: argparse.ArgumentParser, *flags: str, expects: str, **kwargs: Any) -> argparse.Action:
    """One or more files the command reads (``nargs="+"``, quoted glob patterns expanded);
    checked one by one as :func:`add_input` does."""
    action = parser.add_argument(*flags, nargs="+", action=_ExpandGlobs, **kwargs)
    action.expects = expects  # type: ignore[attr-defined]  # read back by input_arguments (getattr)
    return action


def input_problem(path: Path, expects: str) -> str | None:
    """What is wrong with ``path`` as an input that must be ``expects`` (None: nothing seen yet).

    A FIFO, a device or a socket is refused before it is opened (reading one would block)."""
    from ..recording.output import not_regular

    kind = not_regular(path)
    if kind is not None:
        return f"is {kind}, not a regular file; copy it to a file first (expected {expects})"
    if path.is_dir():
        return f"is a directory; give {expects}"
    if not path.exists() and any(c in str(path) for c in GLOB_CHARS):
        return f"no file matches this pattern; check it (expected {expects})"
    if not path.exists():
        return f"no such file; check the path (expected {expects})"
    try:
        with open(path, "rb") as f:
            empty = not f.read(1)
    except OSError as exc:
        return f"cannot be read ({exc.strerror}); check its permissions (expected {expects})"
    if empty:
        return f"is empty (0 bytes); give {expects}"
    return None


def input_arguments(parser: argparse.ArgumentParser,
                    args: argparse.Namespace) -> list[tuple[argparse.Action, Path, str]]:
    """``(action, path, expects)`` of every input file given to the subcommand of ``args``
    (the arguments declared with :func:`add_input`)."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    name = getattr(args, "command", None)
    command = sub.choices.get(name) if name is not None else None
    found: list[tuple[argparse.Action, Path, str]] = []
    for action in command._actions if command is not None else ():
        expects = getattr(action, "expects", None)
        path = getattr(args, action.dest, None)
        if expects is not None and path is not None:
            found.extend((action, Path(p), expects) for p in (path if isinstance(path, list) else [path]))
    return found


def check_inputs(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Raise ValueError ``PATH: what is wrong`` for the first bad input file of ``args``:
    missing, a folder, unreadable or empty."""
    for action, path, expects in input_arguments(parser, args):
        problem = input_problem(Path(path), expects)
        if problem is not None:
            flag = f"{action.option_strings[-1]} " if action.option_strings else ""
            raise ValueError(f"{flag}{path}: {problem}")


def input_paths(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[Path]:
    """Every input file given to the subcommand of ``args`` and the files they name
    (:func:`add_input`'s ``names``): the start of the command's input set
    (:func:`crankpress.recording.output.reading`), to which readers add what they resolve."""
    paths: list[Path] = []
    for action, path, _ in input_arguments(parser, args):
        paths.append(path)
        names = getattr(action, "names", None)
        if names is not None and path.is_file():
            paths.extend(names(path))
    return paths


def refuses_existing(out: Path, overwrite: bool, inputs: tuple = (), what: OutputKind | None = None) -> bool:
    """True (after saying so on stderr) when ``out`` exists and ``--overwrite`` was not given,
    or ``out`` is one of ``inputs`` (refused with ``--overwrite`` too); ``what``: a recording
    unless given."""
    from ..recording.output import OutputKind, check_output

    try:
        check_output(out, inputs=inputs, overwrite=overwrite, what=what or OutputKind.RECORDING)
    except (FileExistsError, ValueError, IsADirectoryError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return True
    return False
