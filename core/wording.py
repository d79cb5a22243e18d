"""How the command line says numbers and counts: one rule each, used by every command.

* :func:`plural` - ``1 cycle``, ``2 cycles``, ``0 revolutions``.
* :func:`factor` - a ratio such as a real-time factor or a compression ratio with the
  precision it deserves (``0.43x``, ``8.2x``, ``114x``); never ``0x``.
* :func:`seconds` - a duration of data or of wall clock (``0.0530 s``, ``2.85 s``, ``48.0 s``,
  ``3 min 12 s``); never ``0.0 s`` for a duration that is not nothing.
* :func:`shell_word` - a path (or any argument) as it is typed into the command a message
  advises, quoted when it holds spaces or other characters a shell would split or expand.
* :data:`MAX_LINE_CHARS` - the widest line a command prints (tables wrap or split to fit);
  :func:`fit` wraps a line of text to it.
"""

from __future__ import annotations

import math
import textwrap

__all__ = ["MAX_LINE_CHARS", "plural", "factor", "seconds", "fit", "shell_word"]

#: The widest line any command prints, in characters.
MAX_LINE_CHARS = 100

_IRREGULAR = {"is": "are", "was": "were", "has": "have", "this": "these", "it": "they"}


def plural(count: int, singular: str, plural_form: str | None = None) -> str:
    """``count`` and the noun in the form the count takes: ``plural(1, "cycle")`` is
    ``"1 cycle"``, ``plural(3, "cycle")`` ``"3 cycles"``; ``plural_form`` for irregular nouns
    (``plural(2, "matrix", "matrices")``)."""
    if count == 1:
        return f"{count} {singular}"
    if plural_form is None:
        if singular in _IRREGULAR:
            plural_form = _IRREGULAR[singular]
        elif singular.endswith(("s", "x", "sh", "ch")):
            plural_form = singular + "es"
        else:
            plural_form = singular + "s"
    return f"{count} {plural_form}"


def span(lo: float, hi: float, fmt: str = ".0f") -> str:
    """A range of values as read: ``1000-1600``, or one value where both ends read the same (``1000``, not
    ``1000-1000``)."""
    a, b = format(lo, fmt), format(hi, fmt)
    return a if a == b else f"{a}-{b}"


def factor(value: float, unit: str = "x") -> str:
    """A ratio with two significant figures below 10 and none lost above it: ``0.0043x``,
    ``0.43x``, ``8.2x``, ``114x``. A ratio that is not a finite number > 0 is ``-``."""
    if not (math.isfinite(value) and value > 0):
        return "-"
    if value >= 99.5:
        return f"{value:.0f}{unit}"
    if value >= 9.95:
        return f"{value:.1f}{unit}"
    return f"{value:.2g}{unit}"


def seconds(value_s: float) -> str:
    """A duration in seconds as read on a test bed: three significant figures below 100 s
    (``0.0530 s``, ``2.85 s``, ``48.0 s``), whole seconds up to 10 min, minutes and seconds
    above. Below 1 ms: ``< 1 ms``; not a finite number >= 0: ``-``."""
    if not (math.isfinite(value_s) and value_s >= 0):
        return "-"
    if value_s < 1e-3:
        return "< 1 ms" if value_s > 0 else "0 s"
    if value_s < 99.95:
        digits = max(0, 2 - math.floor(math.log10(value_s)))
        return f"{value_s:.{digits}f} s"
    if value_s < 600:
        return f"{value_s:.0f} s"
    minutes, rest = divmod(round(value_s), 60)
    return f"{minutes} min {rest} s"


#: Stands for a space inside a quoted command while a line is wrapped (never printed).
_KEEP = "\x00"


def fit(line: str) -> str:
    """``line`` wrapped at spaces into lines of at most :data:`MAX_LINE_CHARS` characters, the
    continuation lines indented two spaces more than ``line``. A command quoted in backticks
    stays on one line (to be copied whole), as does a word longer than the line."""
    if len(line) <= MAX_LINE_CHARS:
        return line
    indent = line[:len(line) - len(line.lstrip())]
    parts = line.strip().split("`")
    text = "`".join(p.replace(" ", _KEEP) if i % 2 else p for i, p in enumerate(parts))
    wrapped = textwrap.wrap(text, MAX_LINE_CHARS, initial_indent=indent, subsequent_indent=indent + "  ",
                            break_long_words=False, break_on_hyphens=False)
    return "\n".join(wrapped).replace(_KEEP, " ")


def shell_word(arg: object) -> str:
    """``arg`` (a path, an option value) as one word of a shell command line: itself when it is
    safe as it is, else quoted, so that a command a message advises can be pasted as it is printed
    (``shell_word("day 1/run.mcap")`` is ``"'day 1/run.mcap'"``, ``shell_word("run.mcap")`` is
    ``"run.mcap"``)."""
    import shlex

    return shlex.quote(str(arg))
