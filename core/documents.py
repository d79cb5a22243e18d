"""The one way crankpress parses a TOML or JSON document: with a limit on its nesting.

Python's TOML and JSON parsers recurse once per nested list or table, so a document nested a
few thousand deep ends in a RecursionError (and one nested deeply by dotted table names, a
structure that later code walks recursively). :func:`loads_toml` and :func:`loads_json` refuse
a document nested deeper than :data:`MAX_NESTING` before parsing it, with the parser's own
error class (``tomllib.TOMLDecodeError``, ``json.JSONDecodeError``), so that every caller's
handling of a malformed file names the file for this case too.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["MAX_NESTING", "loads_json", "loads_toml", "read_toml"]

#: Deepest nesting of lists and tables accepted. crankpress's own documents nest at most 5
#: deep (a model's JSON: document, section, list of layers, list of rows, a row; a recording's
#: metadata section: section, table, list); 64 leaves room for any hand-written file and stays
#: far below the ~1000 frames Python's parsers would need.
MAX_NESTING = 64

#: Strings, comments and brackets of a TOML text: the brackets outside strings and comments nest.
_TOML_TOKENS = re.compile("|".join((
    r"'''.*?'''",  # multi-line literal string
    r'"""(?:\\.|[^\\])*?"""',  # multi-line basic string
    r'"(?:\\.|[^"\\\n])*"',  # basic string
    r"'[^'\n]*'",  # literal string
    r"#[^\n]*",  # comment
    r"[\[\]{}]",
)), re.DOTALL)
#: Strings and brackets of a JSON text.
_JSON_TOKENS = re.compile(r'"(?:\\.|[^"\\])*"|[\[\]{}]')


def _too_deep_at(text: str, tokens: re.Pattern[str]) -> int | None:
    """Index of the first ``[`` or ``{`` (outside strings and TOML's comments) that opens
    level :data:`MAX_NESTING` + 1, or None."""
    if sum(text.count(c) for c in "[{") <= MAX_NESTING:
        return None  # cannot nest deeper than it has brackets
    depth = 0
    for m in tokens.finditer(text):
        c = m.group()
        if c in ("[", "{"):
            depth += 1
            if depth > MAX_NESTING:
                return m.start()
        elif c in ("]", "}"):
            depth -= 1
    return None


def _deepest_value(value: Any) -> int:
    """Nesting depth of parsed lists and dicts (a scalar: 0), without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        v, depth = stack.pop()
        if isinstance(v, (dict, list)):
            depth += 1
            deepest = max(deepest, depth)
            if depth <= MAX_NESTING:
                stack.extend((x, depth) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


def _too_deep() -> str:
    return f"nested more than {MAX_NESTING} lists or tables deep (crankpress reads at most {MAX_NESTING})"


def loads_toml(text: str) -> dict[str, Any]:
    """``tomllib.loads(text)``, refusing nesting deeper than :data:`MAX_NESTING`
    (``tomllib.TOMLDecodeError``, with the line)."""
    where = _too_deep_at(text, _TOML_TOKENS)
    if where is not None:
        raise tomllib.TOMLDecodeError(f"{_too_deep()} (at line {text.count(chr(10), 0, where) + 1})")
    data = tomllib.loads(text)
    depth = _deepest_value(data)
    if depth > MAX_NESTING:  # deep by dotted keys and table names, which the parser builds without recursing
        raise tomllib.TOMLDecodeError(_too_deep())
    return data


def loads_json(text: str | bytes) -> Any:
    """``json.loads(text)``, refusing nesting deeper than :data:`MAX_NESTING`
    (``json.JSONDecodeError``, with the position)."""
    if isinstance(text, (bytes, bytearray)):
        text = text.decode("utf-8")
    where = _too_deep_at(text, _JSON_TOKENS)
    if where is not None:
        raise json.JSONDecodeError(_too_deep(), text, where)
    return json.loads(text)


def read_toml(path: str | Path) -> dict[str, Any]:
    """The TOML file at ``path``, by :func:`loads_toml` (an OSError, a UnicodeDecodeError or a
    ``tomllib.TOMLDecodeError`` for the caller to name the file with)."""
    with open(path, "rb") as fh:
        return loads_toml(fh.read().decode("utf-8"))
