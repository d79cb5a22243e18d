"""Numbers as crankpress reads them from text: the cells of a text table and the values of
command-line options, with the range an option's value must lie in.

:data:`NUMBER` is the one number format (docs/importing.md, "Text and CSV exports"):
optional sign, ASCII digits with an optional decimal point, an optional exponent, or
``nan`` / ``inf`` / ``infinity``. Python's ``float()`` accepts more (``1_000``, non-ASCII
digits), which a file or an option must not silently mean.

:func:`number` makes a checked converter (``number(float, above=0)`` is "a finite number
> 0"); it raises ValueError with a sentence saying what the value must be. The front door
(``crankpress.cli.options``) turns these into argparse types, sources use them as the
``type`` of their options.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

__all__ = ["NUMBER", "INTEGER", "parse_number", "number"]

#: A decimal number or nan / inf / infinity (any case), surrounding spaces not included.
NUMBER = re.compile(r"[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)", re.IGNORECASE)
#: A whole number: optional sign and ASCII digits.
INTEGER = re.compile(r"[+-]?[0-9]+")


def parse_number(text: str) -> float:
    """``text`` (surrounding spaces stripped) as a float; ValueError when it is not a :data:`NUMBER`."""
    s = text.strip()
    if not NUMBER.fullmatch(s):
        raise ValueError(f"{text!r} is not a number")
    return float(s)


def _g(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:g}"


def number(kind: type = float, *, above: float | None = None, at_least: float | None = None,
           at_most: float | None = None, unit: str = "", example: str | None = None,
           name: str | None = None) -> Callable[[str], float | int]:
    """A converter from text to a finite ``kind`` (float or int) within the given bounds.

    Parameters
    ----------
    kind : type
        ``float`` (a :data:`NUMBER`, finite) or ``int`` (an :data:`INTEGER`).
    above, at_least, at_most : float, optional
        Exclusive lower, inclusive lower and inclusive upper bound.
    unit : str
        Unit named in the message (``"rpm"``).
    example : str, optional
        A good value, shown in the message.
    name : str, optional
        The converter's ``__name__`` (argparse shows it for a value it cannot read).

    Returns
    -------
    callable
        ``convert(text)``: the value, or ValueError ``"must be ...; got ..."``.
    """
    parts = []
    if above is not None:
        parts.append(f"> {_g(above)}")
    if at_least is not None:
        parts.append(f">= {_g(at_least)}")
    if at_most is not None:
        parts.append(f"<= {_g(at_most)}")
    what = ("a whole number" if kind is int else "a finite number") + (" " + " and ".join(parts) if parts else "")
    what += f" {unit}" if unit else ""
    what += f", e.g. {example}" if example else ""

    def convert(text: str) -> float | int:
        s = str(text).strip()
        if kind is int:
            ok = INTEGER.fullmatch(s) is not None
            value: float | int = int(s) if ok else 0
        else:
            ok = NUMBER.fullmatch(s) is not None
            value = float(s) if ok else math.nan
            ok = ok and math.isfinite(value)
        ok = ok and (above is None or value > above) and (at_least is None or value >= at_least) and (
            at_most is None or value <= at_most)
        if not ok:
            raise ValueError(f"{text!r}: must be {what}")
        return value

    convert.__name__ = name or ("whole number" if kind is int else "number")
    convert.requirement = what  # type: ignore[attr-defined]  # the sentence, for --help and docs
    return convert
