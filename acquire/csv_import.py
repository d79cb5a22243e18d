"""Import text and CSV exports (scopes, DAQ software, logic analysers) through a mapping.

``crankpress import EXPORT.txt --map MAP.toml -o OUT.mcap`` (``.csv``, ``.tsv``, ``.txt``).
The file is a table of numeric columns (:class:`~crankpress.acquire.text_table.TextTable`:
delimiter detected or given, header row or ``[csv] columns``, decimal comma), read in
blocks of rows. The mapping's roles:

* ``[analog.channels.<role>] column = "Pressure [V]"``: float samples of a uniformly
  sampled column, recorded losslessly as float64 (or quantised to int16 codes when the
  table gives ``quantise_step``), streamed block by block;
* ``[sampled.<name>] column = ...``: a sampled pulse or tooth signal, edges extracted as
  for TDMS (the column is held in memory, 8 bytes a row);
* ``[counters.<rev|deg>] column = ...``: integer counter ticks, one row per edge (empty
  cells after the last edge of a shorter train are allowed);
* ``[edges.<name>] column = "Channel 0"``: a logic analyser's edge list, rows of the time
  of a change and the 0/1 levels (in this file, or in ``file = ...`` beside it); every
  0 -> 1 change is an edge of a tooth wheel (``kind = "teeth"``) or an encoder train
  (``kind = "encoder"``, name ``rev`` or ``deg``).

Times count from the first data row of the imported file. Sampled data (analogue roles,
``[sampled.*]``) need a uniform sample rate: ``[csv] sample_rate_hz``, or the
``time_column`` (in ``time_unit``): the rate is taken over the uniform start of its first
100 001 rows, and every step of the whole column must stay within 1 % of it; the first
line that departs is named. A column printed more coarsely than 1 % of its step (72 kHz
printed to 1 us: steps of 13 and 14 us) is taken at its printed precision
(:func:`time_quantum`): the rate is the least-squares slope of its uniform start, every
step must lie within one quantum of ``1 / rate``, and every row within one quantum (plus
what the rate's own uncertainty adds over the rows) of the uniform time line from row 0,
so the mean rate over the whole file agrees too. A ``sample_rate_hz`` stated beside a time
column is compared with the column's rate over its first rows (within 2 %), and every row of the
whole column must lie within half a sample plus its printed precision of row 0 plus ``i / rate``
(:class:`_StatedRateTime`): rows lost or repeated, or a drifting clock, anywhere in the file.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..plausibility import PressureSpan
from ..recording.blocks import AnalogBlock, Marker
from .import_map import (
    TIME_UNITS,
    UNIFORM_STEP_TOL,
    ImportMap,
    MappedFileSource,
    WheelTeeth,
    add_pressure_samples,
    analog_column,
    build_blocks,
    cam_metadata,
    check_pressure_samples,
    check_rate,
    check_spans,
    check_speed,
    counters_metadata,
    edge_windows,
    glitch_us_of,
    load_map,
    sampled_cam_metadata,
    sampled_encoder_metadata,
    scaling_source,
    stated_wheel,
    wheel_teeth,
)
from .sources import Option, SourceError
from .text_table import TEXT_SUFFIXES, TextTable, mapping_chunk_bytes

__all__ = ["CsvSource"]

#: Rows of the time column from which the sample rate is taken (a fixed count: the rate does
#: not depend on how the file is cut into blocks).
RATE_ROWS = 100_001
_UNIFORM_TOL = UNIFORM_STEP_TOL
#: Decimal places searched for the printed precision of a time column (``time_quantum``).
_MAX_DECIMALS = 15
_EPS = float(np.finfo(np.float64).eps)
_STATE_RATE = "if they are, and the column only rounds their times, state the rate: [csv] sample_rate_hz = ..."


class CsvSource(MappedFileSource):
    """A text or CSV export as a source of raw blocks (see the module docstring)."""

    name = "csv"
    suffixes = TEXT_SUFFIXES
    description = "text/CSV export (scope, DAQ, logic analyser): columns mapped by --map"
    metadata_sections = ("csv", "sensors")

    options = (*MappedFileSource.options,
               Option("--allow-outside-paths", bool, "read the files a mapping's file = entries name even outside "
                      "the data file's and the mapping's folders (refused by default)", False))

    @classmethod
    def from_options(cls, path: str | Path, *, mapping: str | Path | None = None, block_s: float = 0.1,
                     allow_outside_paths: bool = False, **options: Any) -> CsvSource:
        """The source of ``path``; ``mapping`` (``--map``) is required."""
        src = super().from_options(path, mapping=mapping, block_s=block_s, allow_outside_paths=allow_outside_paths,
                                   **options)
        assert isinstance(src, CsvSource)
        return src

    def __init__(self, path: str | Path, mapping: str | Path | ImportMap, *, block_s: float = 0.1,
                 allow_outside_paths: bool = False) -> None:
        self.path = Path(path)
        self.allow_outside_paths = allow_outside_paths
        if not self.path.exists():
            raise SourceError(f"{self.path}: no such file")
        self.map = mapping if isinstance(mapping, ImportMap) else load_map(mapping)
        self.block_s = block_s
        c = self.map.csv
        if self.path.stat().st_size == 0:
            raise SourceError(f"{self.path}: the file is empty; give the export with its data")
        self.table = self._table(self.path)
        unit = c.get("time_unit", "s")
        if unit not in TIME_UNITS:
            raise SourceError(f"mapping: csv.time_unit = {unit!r}; use one of {', '.join(TIME_UNITS)}")
        self.time_scale = TIME_UNITS[unit]
        self.time_column = c.get("time_column")
        for where, t in self.map.entries():
            if "column" not in t:
                raise SourceError(f"mapping: [{where}] needs column for a text/CSV file; add column = \"...\"")
            if not t.get("file"):
                self.table.index(t["column"], where)
        if self.time_column is not None:
            self.table.index(self.time_column, "csv.time_column")
        edge_tables = {name: self._edge_table(name, t) for name, t in self.map.edges.items() if t.get("file")}
        if self.map.edges and self.time_column is None:
            raise SourceError("mapping: [edges.*] need the time of each row: [csv] time_column = \"...\"")
        self.t_first_s = None
        self._fs = None
        self._quantum_s = 0.0  # the time column's printed precision, when it decides the rate (else 0)
        self._quantum_rows = 1  # the rows the rate was fitted over, then
        self._float_s = 0.0  # what float64 resolves of the time column's values (s), when the rate is taken from it
        self._stated_slack_s = 0.0  # the time column's printed precision (s), when a rate is stated beside it
        self.time_notes: list[str] = []  # how the rate was taken from the time column, said at import
        sampled_roles = self.map.analog_channels or self.map.sampled
        if sampled_roles:
            self._fs = self._sample_rate()
        elif self.time_column is not None:
            head = self._head_time()
            self.t_first_s = float(head[0]) if head.size else 0.0
        self._exact_time = self._exact_time_origin() if self.map.edges else None
        self.duration_s = None
        self._whole: dict[str, np.ndarray] | None = None  # the counter and sampled columns, once read
        self._sampled_notes: list[str] = []
        #: The edge lists, read, deglitched and decided (polarity, wheel) before any block.
        self.edge_lists = {name: _EdgeList(self, name, t, edge_tables.get(name, self.table))
                           for name, t in self.map.edges.items()}

    # -- layout ----------------------------------------------------------------
    def _table(self, path: Path, own: dict | None = None, table: str = "csv") -> TextTable:
        """The text table of ``path``: laid out as ``[csv]`` says, or, when ``own`` (an edge file's
        table) gives any of the layout keys ``delimiter``, ``decimal``, ``skip_rows``, ``columns``, as
        those alone say (the rest detected or the defaults: not the data file's)."""
        layout = ("delimiter", "decimal", "skip_rows", "columns")
        c = dict(self.map.csv)
        if own is not None and any(k in own for k in layout):
            c = {**{k: v for k, v in c.items() if k not in layout}, **{k: own[k] for k in layout if k in own}}
        return TextTable(path, delimiter=c.get("delimiter"), columns=c.get("columns"), decimal=c.get("decimal", "."),
                         skip_rows=c.get("skip_rows", 0), chunk_bytes=mapping_chunk_bytes(c.get("chunk_bytes")),
                         table=table)

    def _edge_table(self, name: str, t: dict) -> TextTable:
        p = self.map.named_file(f"edges.{name}", t["file"], self.path.parent, allow_outside=self.allow_outside_paths)
        if not p.is_file():
            what = "not a regular file" if p.exists() else "no such file"
            raise SourceError(f"mapping: edges.{name}.file = {t['file']!r}: {what} {p}")
        table = self._table(p, t, f"edges.{name}")
        table.index(t["column"], f"edges.{name}")
        if self.time_column is None:
            raise SourceError(f"mapping: edges.{name} needs [csv] time_column (the time of each row)")
        if "time_column" in t:
            table.index(t["time_column"], f"edges.{name}.time_column")
        else:
            table.index(self.time_column, "csv.time_column")
        return table

    def _head_time(self, *, as_printed: bool = False, minus: int | None = None) -> np.ndarray:
        """The time column's first :data:`RATE_ROWS` values, in s (``as_printed``: in its unit);
        ``minus``: minus that whole number, exactly (:meth:`TextTable.chunks` ``offsets``)."""
        got, n = [], 0
        offsets = {self.time_column: minus} if minus is not None else None
        for _, d in self.table.chunks([self.time_column], offsets=offsets):
            got.append(d[self.time_column])
            n += got[-1].shape[0]
            if n >= RATE_ROWS:
                break
        t = np.concatenate(got)[:RATE_ROWS] if got else np.zeros(0)
        return t if as_printed else t * self.time_scale

    def _exact_time_origin(self) -> tuple[int, float] | None:
        """``(whole, first)`` for reading the edge lists' times exactly: a whole number near the
        time column's first value (in its unit), taken off the printed digits before they become
        floats (:meth:`TextTable.chunks` ``offsets``), and that first value minus it. None where
        float64 resolves the column's values to 0.1 ns anyway (times under 4.5e5 s, about 5 days)."""
        assert self.t_first_s is not None and self.time_column is not None  # the edge lists need them
        printed_first = self.t_first_s / self.time_scale
        if float(np.spacing(abs(printed_first))) * self.time_scale <= 1e-10:
            return None
        whole = math.floor(printed_first)
        head = next(iter(self.table.chunks([self.time_column], offsets={self.time_column: whole})), None)
        return whole, float(head[1][self.time_column][0]) if head is not None else 0.0

    def _sample_rate(self) -> float:
        fs = self.map.csv.get("sample_rate_hz")
        if fs is not None:
            if not (isinstance(fs, (int, float)) and math.isfinite(fs) and fs > 0):
                raise SourceError(f"mapping: csv.sample_rate_hz = {fs!r}; it must be a number > 0 Hz")
            if self.time_column is not None:
                printed = self._head_time(as_printed=True)
                t = printed * self.time_scale
                self.t_first_s = float(t[0]) if t.size else 0.0
                # how far a row may lie from row 0 + i / fs over the whole file (_StatedRateTime):
                # half a sample, plus the column's printed precision and what float64 resolves there
                if printed.size:
                    self._stated_slack_s = (time_quantum(printed) + float(np.spacing(np.max(np.abs(printed))))) \
                        * self.time_scale
                # the column's own rate: its mean step over these rows (right for a column printed coarsely)
                # or its median step (right across a gap), whichever is nearer the stated rate
                own_steps = [float(t[-1] - t[0]) / (t.size - 1), float(np.median(np.diff(t)))] if t.size > 2 else []
                own_steps = [st for st in own_steps if st > 0]
                if own_steps:
                    step = min(own_steps, key=lambda st: abs(1.0 / st - float(fs)))
                    check_rate(float(fs), 1.0 / step, f"{self.path}: csv.sample_rate_hz",
                               f"the time column {self.time_column!r} (a step of {step:.9g} s over its first "
                               f"{t.size} rows, time_unit = \"{self.map.csv.get('time_unit', 's')}\")")
            return float(fs)
        if self.time_column is None:
            raise SourceError("mapping: sampled columns need a sample rate: [csv] time_column = \"...\" or "
                              "sample_rate_hz = ...")
        printed = self._head_time(as_printed=True)
        t = printed * self.time_scale
        if t.size < 2:
            raise SourceError(f"{self.path}: time column {self.time_column!r} has {t.size} row(s); at least 2 are "
                              "needed for the sample rate")
        self.t_first_s = float(t[0])
        dt = np.diff(t)
        step = float(np.median(dt))
        if not step > 0:
            raise SourceError(f"{self.path}: time column {self.time_column!r} does not increase over its first "
                              f"{t.size} rows; {_STATE_RATE}")
        off = np.flatnonzero(np.abs(dt - step) > _UNIFORM_TOL * step)
        # the printed precision of the rows before the first step that departs by more than a step (no
        # precision finer than the step moves one that far: a gap, or a value such as 1e308 that would
        # set the precision alone); that step is named by the uniform check of the blocks
        wild = np.flatnonzero(np.abs(dt - step) > step)
        head = printed[:int(wild[0]) + 1] if wild.size else printed
        # what float64 resolves of the values read (a Unix-epoch time, 1.7e9 s: 2.4e-7 s) rounds them too
        q_float = float(np.spacing(np.max(np.abs(head)))) * self.time_scale if head.size else 0.0
        q = time_quantum(head) * self.time_scale + q_float
        self._float_s = q_float
        # the column's printed precision decides only where it alone makes the steps depart
        quantised = bool(off.size) and q > _UNIFORM_TOL * step and abs(dt[off[0]] - step) <= _quantum_tol(q, step)
        mean_step = float(head[-1] - head[0]) / (head.size - 1) * self.time_scale
        if quantised and 2 * q >= mean_step:
            # rounding to q moves a step by up to q: a repeated row (a step of 0) or a lost one (2 steps)
            # is then within q of the usual step too, so the printed precision cannot tell them apart
            j = int(off[0])
            raise SourceError(f"{self.path}: line {self.table.header_lines + 2 + j}: time column "
                              f"{self.time_column!r} steps by {dt[j]:.9g} s{_step_kind(dt[j])}, its usual step is "
                              f"{step:.9g} s (a mean step of {mean_step:.9g} s), and the column is printed to {q:.9g} s"
                              f"{_float_note(q_float, step)}, "
                              "no finer than half that step: a row repeated or lost there cannot be told from "
                              "rounding. Correct the file there if a row is repeated or missing; if the samples "
                              "are uniform and only their printed times are not, state the rate: "
                              "[csv] sample_rate_hz = ...")
        if quantised:
            off = np.flatnonzero(np.abs(dt - step) > _quantum_tol(q, step))
        k = int(off[0]) if off.size else dt.size  # the uniform stretch before any departure (reported later)
        if k == 0:
            raise SourceError(f"{self.path}: line {self.table.header_lines + 2}: time column {self.time_column!r} "
                              f"steps by {dt[0]:.9g} s, its usual step is {step:.9g} s: the samples are not uniform; "
                              f"{_STATE_RATE}")
        if q_float > 1e-10:  # the rate from the printed digits, not from their float64 rounding
            t = self._head_time(minus=math.floor(printed[0])) * self.time_scale
        if not quantised:
            return k / float(t[k] - t[0])
        i = np.arange(k + 1, dtype=np.float64) - k / 2
        fs = float(i @ i) / float(i @ (t[:k + 1] - t[:k + 1].mean()))  # 1 / least-squares step
        if q * fs >= 1:
            raise SourceError(f"{self.path}: time column {self.time_column!r} is printed to {q:.9g} s"
                              f"{_float_note(q_float, 1 / fs)}, no finer than its step of about {1 / fs:.9g} s: too "
                              "coarse to give the sample rate; state the rate: [csv] sample_rate_hz = ...")
        self._quantum_s, self._quantum_rows = q, k
        unit = self.map.csv.get("time_unit", "s")
        steps = np.unique(np.round(np.diff(printed[:k + 1]) / (q / self.time_scale)))
        shown = " and ".join(f"{v * q / self.time_scale:.9g}" for v in steps[:3]) + (" ..." if steps.size > 3 else "")
        self.time_notes.append(f"csv.time_column {self.time_column!r} is printed to {q / self.time_scale:.9g} "
                               f"{unit}{_float_note(q_float, 1 / fs)} (steps of {shown} {unit}): {fs:.9g} Hz "
                               "from the least-squares step of its "
                               f"first {k + 1} rows, every row checked against it within that precision "
                               "([csv] sample_rate_hz = ... states a rate instead)")
        return fs

    # -- source contract ---------------------------------------------------------
    def metadata(self) -> dict:
        chans = {}
        for role, t in self.map.analog_channels.items():
            stored = (f"int16 codes (quantised, step {t['quantise_step']})" if "quantise_step" in t
                      else "float64 samples")
            chans[role] = {"column": t["column"], "scaling": scaling_source(t, {}), "stored": stored}
        csv = {"file": self.path.name, "delimiter": self.table.delimiter_name,
               "decimal": self.table.decimal, "encoding": self.table.encoding, "columns": self.table.columns,
               "header": self.map.csv.get("columns") is None, "sample_rate_hz": self._fs,
               "time_column": self.time_column, "analog": chans, "mapping": self.map.text}
        # where the counter trains lie (trigger_ticks, a period train's first_edge_ticks): processing
        # places the edges by these, as the import placed them
        counters = (counters_metadata(self.map, self._read_whole, origin=str(self.path)) if self.map.counters
                    else sampled_encoder_metadata(self.map))
        sensors: dict = {"counters": counters, **sampled_cam_metadata(self.map)}
        if self.edge_lists:
            csv["edges"] = {name: e.meta for name, e in self.edge_lists.items()}
        cams = [e for e in self.edge_lists.values() if e.kind == "cam"]
        if cams:
            sensors["cam"] = cam_metadata(cams[0].name, cams[0].t, cams[0].falling)
        return {"csv": csv, "sensors": sensors}

    def notes(self) -> list[str]:
        """What the import decided: the rate of a quantised time column, each edge list's glitches,
        polarity, wheel and cam, the sampled signals' glitches."""
        return self.time_notes + [n for e in self.edge_lists.values() for n in e.notes] + super().notes()

    def blocks(self) -> Iterator:
        streams = [self._whole_column_blocks(), self._main_stream()]
        streams += [e.blocks() for e in self.edge_lists.values()]
        yield from heapq.merge(*streams, key=lambda b: b.time_s)

    # -- counters and sampled signals: whole columns, through the shared builder --------
    def _whole_columns(self) -> dict[str, np.ndarray]:
        """The counter and sampled columns, read once (by :meth:`metadata` or the blocks)."""
        if self._whole is None:
            m = self.map
            names = [t["column"] for t in (*m.counters.values(), *m.sampled.values())]
            self._whole = self.table.read(names, allow_empty={t["column"] for t in m.counters.values()})
        return self._whole

    def _read_whole(self, where: str, table: dict) -> tuple[np.ndarray, dict, float | None]:
        """The checked values of a mapped counter or sampled column (a ``ChannelReader``)."""
        v = self._whole_columns()[table["column"]]
        if where.startswith("counters."):
            bad = ~np.isnan(v) & ((v != np.floor(v)) | (v < 0) | (v >= 2.0**32))
            if bad.any():
                i = int(np.argmax(bad))
                raise SourceError(f"{self.path}: line {self.table.header_lines + 1 + i}: {where}: column "
                                  f"{table['column']!r} holds {float(v[i])!r}; counter ticks must be whole numbers "
                                  "0 .. 2**32 - 1: map the column of the counter's raw values (not times or "
                                  "scaled ones), or correct the line")
            v = v[~np.isnan(v)].astype(np.uint32)
        if v.size == 0:
            raise SourceError(f"{self.path}: mapped column {table['column']!r} ({where}) is empty; map a column "
                              "that holds samples")
        return v, {}, self._fs

    def _whole_column_blocks(self) -> list:
        m = self.map
        if not (m.counters or m.sampled):
            return []
        span = None  # the streamed analogue rows, row 0 at t = 0, for the counters' span to agree with
        if m.analog_channels and m.counters and self._fs:
            span = (0.0, next(iter(self._whole_columns().values())).shape[0] / self._fs)
        out = build_blocks(dataclasses.replace(m, analog_channels={}, edges={}), self._read_whole,
                           block_s=self.block_s, origin=str(self.path), notes=self._sampled_notes,
                           rates_exact=False, analog_span_s=span, clock=self._clock)
        self._whole = None  # the blocks hold what is needed now
        return out

    def _clock(self) -> str:
        """Where the analogue rows' time comes from, for the advice of :func:`check_spans`."""
        if self.time_column is not None and "sample_rate_hz" not in self.map.csv:
            return f"csv.time_unit = {self.map.csv.get('time_unit', 's')!r} of the time column {self.time_column!r}"
        return "csv.sample_rate_hz"

    # -- the streamed part: analogue samples of the imported file ------------------------
    def _main_stream(self) -> Iterator:
        m = self.map
        if not m.analog_channels:
            return
        names = [t["column"] for t in m.analog_channels.values()]
        if self.time_column is not None:
            names.append(self.time_column)
        analog = _AnalogBlocks(self, self._fs)
        check: _UniformTime | _StatedRateTime | None = None
        if self.time_column is not None:
            check = _StatedRateTime(self, self._fs) if "sample_rate_hz" in m.csv else _UniformTime(self, self._fs)
        rows = 0
        for first_line, d in self.table.chunks(names):
            n = next(iter(d.values())).shape[0]
            if check is not None:
                check.feed(d[self.time_column] * self.time_scale - self.t_first_s, first_line)
            rows += n
            yield from analog.feed(d, first_line)
        if rows == 0:
            raise SourceError(f"{self.path}: the file holds no data rows")
        # the edge lists' times, read by the same time_unit (their files' too), must span the rows'
        assert self._fs is not None  # set by __init__ for rows to stream
        check_spans({f"edges.{n}": e.edges for n, e in self.edge_lists.items()}, (0.0, rows / self._fs),
                    str(self.path), lambda: f"{self._clock()} and the edge files' time columns")
        yield from analog.flush()


def time_quantum(t: np.ndarray) -> float:
    """The precision a time column is printed to, in its own unit (0: no coarser than float64).

    The larger of two: the printed digits, the largest ``10**-d`` of which every value is a
    whole multiple (``%.6f`` seconds: 1e-6; whole microseconds: 1), and the step quantum, the
    smallest difference between the column's distinct steps when every step is a whole
    multiple of it (the ticks of a timer that is not decimal). ``t`` is the column as read,
    before ``time_unit`` scales it.
    """
    t = np.asarray(t, dtype=np.float64)
    if t.size < 2 or not np.isfinite(t).all():
        return 0.0
    top = float(np.max(np.abs(t)))
    digits = 0.0
    for d in range(_MAX_DECIMALS + 1):
        x = t * 10.0**d
        if max(top * 10.0**d, 1.0) * 16 * _EPS > 1e-3:
            break  # float64 no longer resolves this decimal
        if np.all(np.abs(x - np.rint(x)) <= 16 * _EPS * np.maximum(np.abs(x), 1.0)):
            digits = 10.0**-d
            break
    dt = np.diff(t)
    step = float(np.median(dt))
    noise = 64 * _EPS * top + 1e-9 * abs(step)  # what float64 leaves of a step of exact values
    u = np.sort(dt[dt > 0])
    distinct = u[np.concatenate([[True], np.diff(u) > noise])] if u.size else u
    if not step > 0 or distinct.size < 2:
        return digits
    q = float(np.min(np.diff(distinct)))
    n = distinct / q
    return max(digits, q) if np.all(np.abs(n - np.rint(n)) * q <= noise) else digits


def _step_kind(step: float) -> str:
    """What a step that does not increase means, for an error naming it (empty for an increasing one)."""
    if step == 0:
        return " (the time stamp of the line before repeated: a row written twice?)"
    return " (back in time: rows out of order, or a restart?)" if step < 0 else ""


def _float_note(q_float: float, step: float) -> str:
    """Why a time column is coarse when float64 itself cannot resolve its values finely."""
    if q_float <= _UNIFORM_TOL * step:
        return ""
    return (f" (float64 resolves only {q_float:.3g} s at its values: an absolute time such as a Unix time? "
            "a column of times since the first row reads exactly)")


def _quantum_tol(q: float, step: float) -> float:
    """How far a step of a column printed to ``q`` may stray from the true step (float64 slack included)."""
    return q * (1 + 1e-9) + 1e-9 * step


class _UniformTime:
    """Checks, across blocks, that every step of the time column is within 1 % of ``1 / fs``.

    A column whose printed precision decided the rate (``src._quantum_s``) is checked at that
    precision instead: every step within one quantum of ``1 / fs``, every row within one
    quantum of row 0 plus ``i / fs`` (widened by the rate's uncertainty over its fit rows).
    """

    def __init__(self, src: CsvSource, fs: float) -> None:
        self.src, self.dt = src, 1.0 / fs
        self.q = src._quantum_s
        self.fit_rows = src._quantum_rows
        self.tol = _quantum_tol(self.q, self.dt) if self.q else _UNIFORM_TOL * self.dt
        self.prev: float | None = None
        self.rows = 0

    def feed(self, t_s: np.ndarray, first_line: int) -> None:
        t = t_s if self.prev is None else np.concatenate([[self.prev], t_s])
        bad = np.flatnonzero(np.abs(np.diff(t) - self.dt) > self.tol)
        if bad.size:
            k = int(bad[0]) + (0 if self.prev is None else -1)  # row index in this block of the later sample
            line = first_line + k + 1
            step = float(np.diff(t)[bad[0]])
            within = f"within its printed precision {self.q:.9g} s" if self.q else "within 1 %"
            within += _float_note(self.src._float_s, self.dt)
            raise SourceError(f"{self.src.path}: line {line}: time column {self.src.time_column!r} steps by "
                              f"{step:.9g} s{_step_kind(step)}, not {self.dt:.9g} s (1 / {1 / self.dt:.9g} Hz, "
                              "from its first rows) "
                              f"{within}: the samples are not uniform (a gap, a restart?); {_STATE_RATE}")
        if self.q and t_s.size:
            i = self.rows + np.arange(t_s.size, dtype=np.float64)
            dev = t_s - i * self.dt
            allowed = self.q * (1 + 1.5 * i / self.fit_rows) + 64 * _EPS * np.abs(t_s) + 1e-9 * self.dt
            far = np.flatnonzero(np.abs(dev) > allowed)
            if far.size:
                j = int(far[0])
                raise SourceError(f"{self.src.path}: line {first_line + j}: time column {self.src.time_column!r} "
                                  f"reads {t_s[j]:.9g} s after row 0, {dev[j]:.3g} s off row {int(i[j])} / "
                                  f"{1 / self.dt:.9g} Hz (the rate of its first rows), more than its printed "
                                  f"precision {self.q:.9g} s allows: the mean rate over the file is not that rate "
                                  f"(a drifting clock?); {_STATE_RATE}")
        self.rows += t_s.size
        if t_s.size:
            self.prev = float(t_s[-1])


class _StatedRateTime:
    """Checks, across blocks, that the rows of the time column lie within half a sample (plus the
    column's printed precision) of row 0 plus ``i / fs`` at the stated ``[csv] sample_rate_hz``:
    rows lost or repeated anywhere in the file, or a clock that drifts from the stated rate, are
    refused naming the first line off (the stated rate is compared with the column's own only
    over its first rows, :meth:`CsvSource._sample_rate`). A single row off between rows on the
    line is a time stamp printed wrong, not a sample lost (the samples are those of the stated
    rate) and passes; two rows off in a row do not."""

    def __init__(self, src: CsvSource, fs: float) -> None:
        self.src, self.fs = src, fs
        self.tol_s = 0.5 / fs + src._stated_slack_s
        self.rows = 0
        self.pending: tuple | None = None  # (line, time, row) of the previous block's last row, when off

    def feed(self, t_s: np.ndarray, first_line: int) -> None:
        if not t_s.size:
            return
        i = self.rows + np.arange(t_s.size, dtype=np.float64)
        off = ~(np.abs(t_s - i / self.fs) <= self.tol_s)  # a NaN time is off too
        if self.pending is not None and off[0]:
            self._refuse(*self.pending)
        two = np.flatnonzero(off[:-1] & off[1:])
        if two.size:
            j = int(two[0])
            self._refuse(first_line + j, float(t_s[j]), int(i[j]))
        self.pending = (first_line + t_s.size - 1, float(t_s[-1]), int(i[-1])) if off[-1] else None
        self.rows += t_s.size

    def _refuse(self, line: int, t_s: float, row: int) -> None:
        dev = t_s - row / self.fs
        own = f" (the column's mean rate up to there: {row / t_s:.9g} Hz)" if row and t_s > 0 else ""
        unit = self.src.map.csv.get("time_unit", "s")
        raise SourceError(f"{self.src.path}: line {line}: time column {self.src.time_column!r} reads {t_s:.9g} s "
                          f"after row 0, {dev:+.3g} s ({dev * self.fs:+.3g} samples) off row {row} / {self.fs:.9g} "
                          f"Hz (csv.sample_rate_hz, time_unit = \"{unit}\"), the row after it too{own}: "
                          "more than half a sample (plus the column's printed precision), so rows are lost or "
                          "repeated there, or the clock does not run at the stated rate; correct the file there, "
                          "or leave out sample_rate_hz to take the rate from the time column")


class _AnalogBlocks:
    """Analogue blocks of ``round(block_s * fs)`` rows, the same however the rows arrive."""

    def __init__(self, src: CsvSource, fs: float) -> None:
        self.src, self.fs = src, fs
        self.per = max(1, int(round(src.block_s * fs)))
        self.pending: list = []
        self.first = 0  # sample index of the first pending row
        self.chans: tuple | None = None
        self.spans: dict[str, PressureSpan] = {}  # each channel's samples so far (plausibility)

    def feed(self, d: dict, first_line: int) -> list:
        chans, cols = [], []
        for role, t in self.src.map.analog_channels.items():
            v = d[t["column"]]
            bad = ~np.isfinite(v)
            if bad.any():
                raise SourceError(f"{self.src.path}: line {first_line + int(np.argmax(bad))}, column {t['column']!r}: "
                                  f"{v[bad][0]} is not a finite number (analog.channels.{role}); correct or delete "
                                  "that line")
            chan, v = analog_column(role, t, {}, v, str(self.src.path))
            span = self.spans.setdefault(role, PressureSpan())
            add_pressure_samples(span, chan, v)
            check_pressure_samples(chan, span, f"{self.src.path}: analog.channels.{role}", final=False)
            chans.append(chan)
            cols.append(v)
        self.chans = self.chans or tuple(chans)
        self.pending.append(np.stack(cols, axis=1).astype(np.result_type(*cols), copy=False))
        have = sum(p.shape[0] for p in self.pending)
        if have < self.per:
            return []
        rows = np.concatenate(self.pending)
        k = (rows.shape[0] // self.per) * self.per
        out = [self._block(rows[a:a + self.per]) for a in range(0, k, self.per)]
        self.pending = [rows[k:]]
        return out

    def _block(self, codes):

        b = AnalogBlock(self.chans, float(self.fs), self.first, np.ascontiguousarray(codes), self.first / self.fs)
        self.first += codes.shape[0]
        return b

    def flush(self) -> list:
        for chan in self.chans or ():  # the direction of a trace, over the whole file
            check_pressure_samples(chan, self.spans[chan.name], f"{self.src.path}: analog.channels.{chan.name}")
        rows = np.concatenate(self.pending) if self.pending else np.zeros((0, 0))
        self.pending = []
        return [self._block(rows)] if rows.shape[0] else []


class _EdgeList:
    """One ``[edges.<name>]`` edge list, read whole (its transitions only), glitches dropped,
    the edge polarity and the wheel decided, and cut into blocks.

    Blocks cover windows ``[k block_s, (k + 1) block_s)`` of edge time. ``notes`` says what
    was decided and why (printed by ``import``), ``metadata`` the same for ``csv.edges``.
    """

    def __init__(self, src: CsvSource, name: str, table: dict, table_reader: TextTable) -> None:
        from .sampled_edges import close_edges, drop_glitches

        self.name, self.t, self.block_s = name, table, src.block_s
        where = f"edges.{name}"
        origin = str(table_reader.path)
        self.kind = table.get("kind", "cam" if name == "cam" else "teeth")
        self.timer_hz = float(table.get("timer_hz", 80e6))
        if not (self.timer_hz > 0 and math.isfinite(self.timer_hz)):
            raise SourceError(f"mapping: {where}.timer_hz = {self.timer_hz}; it must be > 0 Hz")
        t_s, level = _read_transitions(src, table_reader, table["column"], where, table.get("time_column"))
        self.glitch_us = glitch_us_of(table, self.kind)
        t_s, level, self.glitch_s = drop_glitches(t_s, level, self.glitch_us * 1e-6)
        self.notes: list[str] = []
        self.meta: dict = {"kind": self.kind, "glitch_us": self.glitch_us, "glitches_dropped": int(self.glitch_s.size)}
        if self.glitch_us > 0:
            self.notes.append(f"{where}: {self.glitch_s.size} glitches dropped (pulses or double edges narrower "
                              f"than glitch_us = {self.glitch_us:g} us)")
        rising, falling = t_s[level], t_s[~level]
        self._suggest = ""
        if self.kind == "teeth":
            self.falling = self._polarity(origin, where, rising, falling)
        else:
            self.falling = bool(table.get("falling", False))
        self.edges = falling if self.falling else rising
        self.meta["edge"] = "falling" if self.falling else "rising"
        self.close_s = self.edges[:0]  # double edges kept, of an unfiltered encoder train
        if self.kind == "encoder" and self.glitch_us == 0:
            self.close_s, note = close_edges(self.edges, where)
            self.meta["close_edges"] = int(self.close_s.size)
            if note:
                self.notes.append(note)
        self.teeth: WheelTeeth | None = None
        if self.kind == "teeth":
            try:
                self.teeth = wheel_teeth(origin, name, table, self.edges, where)
            except SourceError as e:
                raise SourceError(f"{e} ({self._suggest})" if self._suggest else str(e)) from None
            self.meta["wheel"] = self.teeth.wheel.name
            self.meta["wheel_from"] = self.teeth.wheel_from
            self.notes.append(self.teeth.note)
            check_speed(self.edges, self.teeth.wheel.n_teeth, f"{origin}: {where}")
        elif self.kind == "encoder" and name == "rev":
            check_speed(self.edges, 1, f"{origin}: {where}")
        if self.kind == "cam":
            self.meta["edge_deg"] = table.get("edge_deg")
            self.notes.append(f"{where}: cam, {self.edges.size} {self.meta['edge']} edges"
                              + (f" at {table['edge_deg']:g} deg after the firing TDC of cylinder 1"
                                 if "edge_deg" in table else " (no edge_deg: it cannot fix the cycle phase)"))

    def _polarity(self, origin: str, where: str, rising: np.ndarray, falling: np.ndarray) -> bool:
        """``falling`` as stated, else the edge whose gap is clean in more revolutions; a note
        either way, suggesting the other edge when the used one loses most revolutions."""
        from .sampled_edges import detect_wheel, gap_quality

        stated = stated_wheel(where, self.t)
        guesses = {fall: detect_wheel(e) for fall, e in ((False, rising), (True, falling))}
        found = [g.wheel for g in guesses.values() if g is not None and g.wheel is not None]
        wheel = stated or (found[0] if found else None)  # the wheel either edge shows, measured on both
        quality = {}
        for fall, e in ((False, rising), (True, falling)):
            guess = guesses[fall]
            if wheel is None:
                quality[fall] = (0, 0)
            elif wheel.single_gap:
                quality[fall] = gap_quality(e, wheel.missing)
            else:  # several gaps: the revolutions that show the pattern
                n = guess.revolutions if guess is not None else 0
                quality[fall] = (round(guess.share * n) if guess is not None and guess.wheel == wheel else 0, n)
        word = {False: "rising", True: "falling"}
        if "falling" in self.t:
            fall = bool(self.t["falling"])
            why = "stated (falling = " + ("true" if fall else "false") + ")"
        else:
            fall = quality[True][0] > quality[False][0]
            why = "chosen"
        self.meta["edge_from"] = "mapping" if "falling" in self.t else "the cleaner gap"
        self.meta["clean_gaps"] = {word[f]: list(q) for f, q in quality.items()}
        (c, n), (c2, n2) = quality[fall], quality[not fall]
        note = f"{where}: {word[fall]} edges {why}: {c} of {n} gaps clean ({word[not fall]} edges: {c2} of {n2})"
        self._suggest = ""
        if c2 > c and (n == 0 or c < 0.5 * n):
            self._suggest = (f"{c2} of {n2} gaps of the {word[not fall]} edges are clean, {c} of {n} of the "
                             f"{word[fall]} edges: try falling = {'true' if not fall else 'false'}")
            note += f"; the {word[not fall]} edges are cleaner: try falling = {'true' if not fall else 'false'}"
        self.notes.append(note)
        return fall

    def blocks(self) -> Iterator:
        """Tooth or counter blocks of the edges and a Marker per glitch, in time order."""
        from .sampled_edges import counter_block, double_edge_markers

        edges = self.edges
        topic = f"/raw/{'teeth' if self.kind == 'teeth' else 'encoder'}/{self.name}"
        out: list = [Marker(float(g), "glitch", f"edges.{self.name}: transitions narrower than "
                            f"{self.glitch_us:g} us dropped", topic, {"glitch_us": f"{self.glitch_us:g}"})
                     for g in self.glitch_s]
        out += double_edge_markers(self.close_s, f"edges.{self.name}", topic)
        if self.teeth is not None:
            out += self.teeth.blocks(self.timer_hz, self.block_s)
        else:
            out += [counter_block(edges[a:b], channel=self.name, timebase_hz=self.timer_hz, first_edge=a)
                    for a, b in edge_windows(edges, self.block_s)]
        out.sort(key=lambda blk: blk.time_s)
        yield from out


def _read_transitions(src: CsvSource, table: TextTable, column: str, where: str,
                      time_column: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(t_s, level)`` of every change of a 0/1 level column (times from the imported file's
    first row, ``level`` the level after it); the first row sets the level before."""
    times, levels = [], []
    prev: bool | None = None
    rows = 0
    # a time column of large values (a Unix time, 1.7e9 s: float64 steps of 2.4e-7 s) is read as its
    # value minus a whole number near its first, exactly (CsvSource._exact_time_origin)
    time_column = time_column or src.time_column
    assert time_column is not None  # the edge lists need [csv] time_column (CsvSource)
    offsets = {time_column: src._exact_time[0]} if src._exact_time is not None else None
    t_first_s = src.t_first_s or 0.0
    for _, d in table.chunks([column, time_column], offsets=offsets):
        high = d[column] >= 0.5
        if not high.size:
            continue
        rows += high.size
        before = np.concatenate([[high[0] if prev is None else prev], high[:-1]])
        change = high != before
        t = d[time_column][change]
        times.append((t - src._exact_time[1]) * src.time_scale if src._exact_time is not None
                     else t * src.time_scale - t_first_s)
        levels.append(high[change])
        prev = bool(high[-1])
    if rows == 0:
        raise SourceError(f"{table.path}: {where}: the file holds no data rows")
    return np.concatenate(times), np.concatenate(levels)
