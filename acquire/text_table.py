"""Column tables in text files (CSV, TSV, scope and DAQ exports), read in blocks of rows.

:class:`TextTable` reads the layout of a file from its first lines - the delimiter (comma,
tab, semicolon or whitespace, detected or given), the header row or a ``columns`` list,
the decimal mark - and then hands out the requested columns as float64 arrays, a block of
block of lines at a time (:meth:`TextTable.chunks`), so a file of any size is read in bounded
memory. Column names are used exactly as written in the header (``Time [s]``,
``Pressure [V]``), without the quotes around them. A value that is not a number in the
format of :data:`NUMBER` (``1_000``, ``0x10``, ``1,000.5`` are not) is an error naming the file,
the line and the column; a line with more or fewer fields than the header (or ``columns``)
declares is an error naming the line and both counts.
"""

from __future__ import annotations

import csv
import io
import itertools
import re
import warnings
from collections.abc import Collection, Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

from ..number_format import NUMBER, parse_number
from .sources import SourceError

__all__ = ["TextTable", "TEXT_SUFFIXES", "DELIMITERS", "NUMBER", "parse_number", "mapping_chunk_bytes", "minus_whole"]

#: The suffixes of the text tables crankpress imports (``import x.csv --map ...``).
TEXT_SUFFIXES = (".csv", ".tsv", ".txt")
#: Delimiter name (as a mapping may give it) -> the character; ``None`` = runs of whitespace.
DELIMITERS = {",": ",", "comma": ",", "\t": "\t", "tab": "\t", ";": ";", "semicolon": ";",
              "whitespace": None, " ": None}
_SNIFF_LINES = 20
#: Text per block of a mapped import (``[csv] chunk_bytes``): the default, and the range a
#: mapping may set. Below 4 KiB (a page) the per-block work outweighs the parsing (1 byte
#: blocks take minutes for a few MB); above 64 MiB a block's text and its float columns
#: (about 3 times the text) take hundreds of MB without reading any faster.
CHUNK_BYTES, MIN_CHUNK_BYTES, MAX_CHUNK_BYTES = 1 << 20, 1 << 12, 1 << 26


def mapping_chunk_bytes(value: object) -> int:
    """``[csv] chunk_bytes`` of a mapping (default :data:`CHUNK_BYTES`), checked against its range."""
    if value is None:
        return CHUNK_BYTES
    if isinstance(value, bool) or not isinstance(value, int) or not MIN_CHUNK_BYTES <= value <= MAX_CHUNK_BYTES:
        raise SourceError(f"mapping: csv.chunk_bytes = {value!r}; it must be a whole number of bytes from "
                          f"{MIN_CHUNK_BYTES} to {MAX_CHUNK_BYTES} (default {CHUNK_BYTES})")
    return value

_INK = np.ones(256, dtype=bool)  # byte -> not whitespace
_INK[[ord(c) for c in " \t\r\n\v\f"]] = False


def minus_whole(cells: Sequence[str], values: np.ndarray, offset: int) -> np.ndarray:
    """``value - offset`` of each printed number in ``cells`` (``values``: the same, read as float64),
    exact to float64 at the difference: the whole part is taken off as an integer before the
    fraction becomes a float, so ``"1700000000.000012500" - 1700000000`` is 1.25e-5, not the
    1.2636e-5 of float64's 2.4e-7 s steps at 1.7e9. A cell in another spelling (an exponent,
    ``nan``) is ``values - offset`` in float64.

    >>> float(minus_whole(["1700000000.000012500"], np.array([1700000000.0000125]), 1700000000)[0])
    1.25e-05
    """
    out = np.asarray(values, dtype=np.float64) - float(offset)
    if not len(cells):
        return out
    a = np.char.strip(np.char.strip(np.array(cells)), '"')
    parts = np.char.partition(a, ".")
    head, frac = parts[:, 0], parts[:, 2]
    neg = np.char.startswith(head, "-")
    digits = np.char.lstrip(head, "+-")
    plain = (np.char.str_len(head) - np.char.str_len(digits) <= 1) & np.char.isdigit(digits) & (
        np.char.str_len(digits) <= 15) & (np.char.isdigit(frac) | (frac == ""))
    if plain.any():
        whole = np.where(plain, digits, "0").astype(np.int64)
        fraction = np.char.add("0.", np.where(plain, frac, "")).astype(np.float64)
        sign = np.where(neg, -1, 1)
        exact = (sign * whole - offset).astype(np.float64) + sign * fraction
        out[plain] = exact[plain]
    return out


#: Text encodings a table is read in, the first that decodes its head (header, preamble): UTF-8
#: (with or without a byte-order mark), else Windows-1252, which DAQ software of European locales
#: writes ("Temp [\u00b0C]", "\u00d6l"), else Latin-1 (any byte). Numbers are ASCII in every one.
ENCODINGS = ("utf-8-sig", "cp1252", "latin-1")


def _encoding(path: Path, lines: int) -> str:
    """The first of :data:`ENCODINGS` that decodes the first ``lines`` lines of ``path``."""
    with open(path, "rb") as f:
        head = b"".join(itertools.islice(f, lines))
    for enc in ENCODINGS:
        try:
            head.decode(enc)
        except UnicodeDecodeError:
            continue
        return enc
    return ENCODINGS[-1]  # latin-1 decodes every byte


def _open(path: Path, encoding: str = "utf-8-sig") -> io.TextIOWrapper:
    return open(path, encoding=encoding)


class TextTable:
    """A delimited text file of numeric columns.

    Parameters
    ----------
    path : str or Path
        The file.
    delimiter : str, optional
        ``","``, ``"\\t"``/``"tab"``, ``";"``/``"semicolon"`` or ``"whitespace"``; detected
        from the first lines when not given.
    columns : list of str, optional
        Column names of a file without a header row (every line is data).
    decimal : str
        Decimal mark, ``"."`` or ``","`` (a comma needs another delimiter).
    skip_rows : int
        Lines to skip before the header (or the first data line).
    chunk_bytes : int
        Text per block of :meth:`chunks` (whole lines; a longer line makes a longer block).
    """

    def __init__(self, path: str | Path, *, delimiter: str | None = None, columns: Sequence[str] | None = None,
                 decimal: str = ".", skip_rows: int = 0, chunk_bytes: int = 1 << 19, table: str = "csv") -> None:
        self.path = Path(path)
        self.table = table  # the mapping table of its layout keys, for the advice (an edge file's own)
        if not self.path.is_file():
            raise SourceError(f"{self.path}: no such file")
        if decimal not in (".", ","):
            raise SourceError(f"mapping: {table}.decimal = {decimal!r}; it must be '.' or ','")
        if not (isinstance(skip_rows, int) and skip_rows >= 0):
            raise SourceError(f"mapping: {table}.skip_rows = {skip_rows!r}; it must be a whole number >= 0")
        if not (isinstance(chunk_bytes, int) and chunk_bytes >= 1):
            raise SourceError(f"mapping: csv.chunk_bytes = {chunk_bytes!r}; it must be a whole number >= 1")
        self.decimal, self.skip_rows, self.chunk_bytes = decimal, skip_rows, chunk_bytes
        try:
            self.encoding = _encoding(self.path, skip_rows + _SNIFF_LINES)
            with _open(self.path, self.encoding) as f:
                head = [line for line in itertools.islice(f, skip_rows, skip_rows + _SNIFF_LINES)]
        except (OSError, UnicodeDecodeError) as exc:
            raise SourceError(f"{self.path}: cannot be read as text: {exc}") from exc
        head = [line for line in head if line.strip()]
        if not head:
            raise SourceError(f"{self.path}: the file is empty (no line after {skip_rows} skipped)")
        if delimiter is None:
            self.delimiter = self._sniff(head[1:] if columns is None and len(head) > 1 else head)
        else:
            if delimiter not in DELIMITERS:
                raise SourceError(f"mapping: {table}.delimiter = {delimiter!r}; use one of ',', 'tab', ';', "
                                  "'whitespace'")
            self.delimiter = DELIMITERS[delimiter]
        if decimal == "," and self.delimiter == ",":
            raise SourceError(f"{self.path}: decimal ',' needs a delimiter other than ','")
        if columns is None:
            self.columns = self._split(head[0])
            self.header_lines = skip_rows + 1
        else:
            if not (isinstance(columns, list) and columns and all(isinstance(c, str) for c in columns)):
                raise SourceError(f"mapping: {table}.columns must be a list of column names, e.g. "
                                  '["Time [s]", "Pressure [V]"]')
            self.columns = list(columns)
            self.header_lines = skip_rows
            n = len(self._split(head[0]))
            if n != len(self.columns):
                raise SourceError(f"{self.path}: line {skip_rows + 1} has {n} fields, but {table}.columns names "
                                  f"{len(self.columns)}; name one column per field")
        named = [c for c in self.columns if c != ""]  # unnamed columns (trailing delimiters) cannot be mapped
        if len(set(named)) != len(named):
            dup = sorted({c for c in named if named.count(c) > 1})
            raise SourceError(f"{self.path}: column name(s) {', '.join(map(repr, dup))} appear more than once")

    @property
    def delimiter_name(self) -> str:
        return {",": "comma", "\t": "tab", ";": "semicolon", None: "whitespace"}[self.delimiter]

    def _sniff(self, lines: list) -> str | None:
        """The delimiter that splits every sample line into the same number (> 1) of fields."""
        for cand in ("\t", ";", ","):
            if cand == "," and self.decimal == ",":
                continue
            counts = {len(self._split(line, cand)) for line in lines}
            if len(counts) == 1 and counts.pop() > 1:
                return cand
        counts = {len(line.split()) for line in lines}
        if len(counts) == 1 and counts.pop() > 1:
            return None
        raise SourceError(f"{self.path}: cannot tell the delimiter from the first lines (tried tab, ';', ',' "
                          f"and whitespace); give it in the mapping: [{self.table}] delimiter = \",\" (or \"tab\", "
                          "\";\", \"whitespace\")")

    def _split(self, line: str, delimiter: str | None = "unset") -> list:
        d = self.delimiter if delimiter == "unset" else delimiter
        if d is None:
            return line.split()
        return [f.strip() for f in next(csv.reader([line.rstrip("\r\n")], delimiter=d))]

    def index(self, name: str, where: str) -> int:
        """Column number of ``name``; ``where`` names the mapping entry in the error."""
        try:
            return self.columns.index(name)
        except ValueError:
            raise SourceError(f"{self.path}: mapped column {name!r} ({where}) is not in the file; name one of its "
                              f"columns: {', '.join(repr(c) for c in self.columns)}") from None

    def chunks(self, names: Sequence[str], *, allow_empty: Collection[str] = (),
               offsets: Mapping[str, int] | None = None) -> Iterator[tuple[int, dict]]:
        """Yield ``(first line number, {name: float64 array})`` per block of whole lines
        (about ``chunk_bytes`` of text each).

        Parameters
        ----------
        names : iterable of str
            Columns to read (checked by :meth:`index`).
        allow_empty : iterable of str
            Columns whose empty cells are read as NaN (e.g. counter columns that end
            before the others); an empty cell elsewhere is an error.
        offsets : mapping of str to int, optional
            Columns read as their value minus that whole number, taken off the printed digits
            before they become a float (:func:`minus_whole`): a Unix time of 1.7e9 s printed to
            1 ns keeps its nanoseconds, which float64 resolves only to 2.4e-7 s at that value.
        """
        names = list(dict.fromkeys(names))
        cols = [self.index(n, "csv") for n in names]
        exact = {names.index(n): int(off) for n, off in (offsets or {}).items() if n in names}
        empty_ok = {self.columns.index(n) for n in allow_empty if n in self.columns}
        line_no = self.header_lines  # lines before the first data line
        with _open(self.path, self.encoding) as f:
            for _ in range(self.header_lines):
                f.readline()
            tail = ""
            while True:
                try:
                    block = f.read(self.chunk_bytes)
                except UnicodeDecodeError:
                    raise self._undecodable() from None
                text = tail + block
                if not block:
                    tail = ""
                else:
                    cut = text.rfind("\n") + 1
                    if cut == 0:  # no whole line yet
                        tail = text
                        continue
                    text, tail = text[:cut], text[cut:]
                if not text:
                    return
                first = line_no + 1
                line_no += text.count("\n") + (0 if text.endswith("\n") else 1)
                data = self._parse(text, cols, first, empty_ok)
                if exact and data.shape[0]:
                    data = self._exact(text, data, cols, exact)
                if data.shape[0]:
                    yield first, {n: data[:, i] for i, n in enumerate(names)}
                if not block:
                    return

    def read(self, names: Sequence[str], *, allow_empty: Collection[str] = ()) -> dict:
        """The whole columns at once (:meth:`chunks` concatenated)."""
        parts = [d for _, d in self.chunks(names, allow_empty=allow_empty)]
        names = list(dict.fromkeys(names))
        if not parts:
            return {n: np.zeros(0) for n in names}
        return {n: np.concatenate([p[n] for p in parts]) for n in names}

    def _parse(self, text: str, cols: list, first: int, empty_ok: set) -> np.ndarray:
        if self.decimal == ",":
            text = text.replace(",", ".")
        n_lines = text.count("\n") + (0 if text.endswith("\n") else 1)
        n_cols = len(self.columns)
        quoted = self.delimiter is not None and '"' in text
        widths = self._widths(text, n_lines, quoted)
        if not widths.any():  # blank lines only (after a header): no rows, and nothing for numpy to warn about
            return np.zeros((0, len(cols)))
        wrong = np.flatnonzero((widths != 0) & (widths != n_cols))
        cut = not text.endswith("\n")  # the file's last line, without its line end (a block ends with one)
        if wrong.size:
            k = int(wrong[0])
            raise self._width_error(first + k, int(widths[k]), text.split("\n")[k], cut=cut and k == n_lines - 1)
        # one value per field: no blank line, no empty cell, no space inside a cell
        d = None if self.delimiter is None else re.escape(self.delimiter)
        single = not quoted and not (widths == 0).any() and (
            d is None or not re.search(f"[^\\s{d}][ \t]+[^\\s{d}]", text))
        if single:
            values = self._fast(text, n_lines * n_cols)
            # empty cells as nan, then only the allowed columns may hold one
            if values is None and empty_ok and d is not None:
                values = self._fast(re.sub(f"(?:^|(?<={d}))(?={d}|$)", "nan", text, flags=re.M), n_lines * n_cols)
                if values is not None:
                    values = values.reshape(n_lines, n_cols)
                    if np.isnan(values[:, sorted(set(range(n_cols)) - empty_ok)]).any():
                        values = None  # the slow path tells an empty cell from a "nan"
            if values is not None:
                return values.reshape(n_lines, n_cols)[:, cols]
        try:  # every line has the declared width (checked above), so usecols drops no field unseen
            return np.loadtxt(io.StringIO(text), delimiter=self.delimiter, usecols=cols, ndmin=2,
                              dtype=np.float64, quotechar='"' if self.delimiter else None, comments=None)
        except ValueError:  # an empty cell or a bad value: find it (or read the allowed empty cells)
            return self._parse_slowly(text.split("\n")[:n_lines], cols, first, empty_ok, cut=cut)

    def _exact(self, text: str, data: np.ndarray, cols: list, exact: dict) -> np.ndarray:
        """``data`` with the columns ``exact`` names (index in ``cols`` -> whole number) read again
        from the text of its rows as their value minus that number (:func:`minus_whole`)."""
        if self.decimal == ",":
            text = text.replace(",", ".")
        lines = [line for line in text.split("\n") if line.strip()]
        assert len(lines) == data.shape[0]  # every path of _parse reads one row per line that is not blank
        data = data.copy()
        for k, off in exact.items():
            c = cols[k]
            if self.delimiter is None:
                cells = [line.split()[c] for line in lines]
            elif '"' in text:
                cells = [self._split(line)[c] for line in lines]
            else:
                cells = [line.split(self.delimiter)[c] for line in lines]
            data[:, k] = minus_whole(cells, data[:, k], off)
        return data

    def _widths(self, text: str, n_lines: int, quoted: bool) -> np.ndarray:
        """Fields on each line of ``text`` (0 for a blank line): counted on its bytes by numpy, or
        split by the csv module where quotes may hide a delimiter. With a delimiter, a line
        without one counts as 1 field when it is blank but the table has 1 column (the value
        count of the fast path and numpy's reader tell it from a value)."""
        if quoted:
            return np.array([len(self._split(line)) if line.strip() else 0 for line in text.split("\n")[:n_lines]],
                            dtype=np.int64)
        b = np.frombuffer(text.encode("utf-8"), dtype=np.uint8)
        if not b.size:
            return np.zeros(n_lines, dtype=np.int64)
        starts = np.concatenate(([0], np.flatnonzero(b == 10) + 1))[:n_lines]  # each line with its newline

        def per_line(mask: np.ndarray) -> np.ndarray:  # how many True bytes each line holds (positions only: small)
            return np.bincount(np.searchsorted(starts, np.flatnonzero(mask), side="right") - 1, minlength=n_lines)

        if self.delimiter is not None:
            widths = per_line(b == ord(self.delimiter)) + 1
            if len(self.columns) > 1:  # a line without a delimiter: blank (0) or one field (refused)
                ends = np.append(starts[1:], b.size)
                for k in np.flatnonzero(widths == 1):
                    widths[k] = int(_INK[b[starts[k]:ends[k]]].any())
            return widths
        ink = _INK[b]
        start = np.empty_like(ink)  # a token starts where ink follows whitespace (or the text's start)
        start[0] = ink[0]
        np.greater(ink[1:], ink[:-1], out=start[1:])
        del ink
        return per_line(start)

    def _width_error(self, line_no: int, n: int, line: str, *, cut: bool = False) -> SourceError:
        """A line of ``n`` fields where the header row (or ``csv.columns``) declares another number.

        A trailing delimiter on every data row is consistent width when the header has it too
        (its last column is then named ``""``); a row with one more, empty, field than the
        header is refused like any other, with the ``columns`` that would read such a file.
        ``cut``: the line is the file's last and has no line end; with fewer fields than declared
        the file was cut inside it (:meth:`_cut_error`).
        """
        n_fields = len(self.columns)
        declared = "the header row" if self.header_lines > self.skip_rows else f"{self.table}.columns"
        if cut and n < n_fields:
            return self._cut_error(line_no, f"it has {n} of the {n_fields} fields {declared} declares")
        hint = "; correct or delete that line"
        if n == n_fields + 1 and self.delimiter is not None and self._split(line)[-1] == "":
            hint = (f"; if every data row ends with a delimiter the header lacks, name the empty last field: "
                    f"[{self.table}] columns = [..., \"\"] with skip_rows = {self.header_lines}")
        return SourceError(f"{self.path}: line {line_no} has {n} fields, but {declared} declares {n_fields} "
                           f"({', '.join(repr(c) for c in self.columns)}){hint}")

    def _bad_cell_advice(self, line_no: int, fields: list) -> str:
        """What to do about a cell that is not a number on line ``line_no`` (1-based): a first data
        line with no number in any field is a units row under the header (``s``, ``V``, ``[bar]``),
        to be skipped; else the cell is to be corrected."""
        if line_no == self.header_lines + 1 and not any(NUMBER.fullmatch(f.strip().replace(self.decimal, "."))
                                                         for f in fields):
            names = ", ".join(f'"{c}"' for c in self.columns)
            return (f"no field of line {line_no} is a number: a units row under the header? Skip it: [{self.table}] "
                    f"skip_rows = {line_no} with columns = [{names}]")
        return "correct it, or see docs/importing.md for the number format"

    def _undecodable(self) -> SourceError:
        """The first line that is not text in :attr:`encoding` (the one the file's first lines read
        in): named with its byte offset and the byte (read again as bytes, only on this error)."""
        offset = 0
        with open(self.path, "rb") as f:
            for k, raw in enumerate(f, start=1):
                try:
                    raw.decode(self.encoding)
                except UnicodeDecodeError as exc:
                    return SourceError(f"{self.path}: line {k} (byte {offset + exc.start}) holds the byte "
                                       f"0x{raw[exc.start]:02x}, not text in {self.encoding} (the encoding its "
                                       "first lines read in); correct or delete that line, or save the file "
                                       "again in one encoding (UTF-8)")
                offset += len(raw)
        return SourceError(f"{self.path}: not text in {self.encoding}; save the file again in one encoding (UTF-8)")

    def _cut_error(self, line_no: int, what: str) -> SourceError:
        """The file ends inside line ``line_no``, its last, which has no line end and is incomplete
        (``what``): a copy or an export that stopped, not a line to correct."""
        return SourceError(f"{self.path}: the file ends inside line {line_no}: {what} and no line end, so the "
                           "file is truncated there (a copy or an export that stopped); import a complete copy, "
                           "or delete that last line to import the rows before it")

    def _fast(self, text: str, n_values: int) -> np.ndarray | None:
        """All values of whole lines by numpy's C parser, or ``None`` if they are not ``n_values``
        numbers (blank lines, empty or bad cells)."""
        flat = text if self.delimiter is None else text.replace(self.delimiter, " ")
        with warnings.catch_warnings():  # numpy warns or raises where it stops at a bad value
            warnings.simplefilter("ignore", DeprecationWarning)
            try:
                values = np.fromstring(flat, dtype=np.float64, sep=" ")
            except ValueError:
                return None
        return values if values.size == n_values else None

    def _parse_slowly(self, lines: list, cols: list, first: int, empty_ok: set, *, cut: bool = False) -> np.ndarray:
        """Line by line: blank lines skipped, allowed empty cells as NaN, the first bad cell named
        (``cut``: the last line has no line end, :meth:`_width_error`)."""
        rows = []
        n_fields = len(self.columns)
        for k, line in enumerate(lines):
            if not line.strip():
                continue
            last_cut = cut and k == len(lines) - 1
            fields = self._split(line)
            if len(fields) != n_fields:
                raise self._width_error(first + k, len(fields), line, cut=last_cut)
            row = []
            for c in cols:
                cell = fields[c]
                if cell == "" and c in empty_ok:
                    row.append(np.nan)
                    continue
                try:
                    row.append(parse_number(cell))
                except ValueError:
                    if last_cut and c == n_fields - 1:
                        raise self._cut_error(first + k, f"its last field, {fields[c]!r}, is not a number") from None
                    raise SourceError(f"{self.path}: line {first + k}, column {self.columns[c]!r}: {fields[c]!r} "
                                      f"is not a number; {self._bad_cell_advice(first + k, fields)}") from None
            rows.append(row)
        return np.array(rows, dtype=np.float64).reshape(len(rows), len(cols))
