"""Import angle-domain exports: cylinder pressure on a crank-angle axis (indicating systems, engine labs).

``crankpress import EXPORT.csv --map MAP.toml -o OUT.mcap`` (``.csv``, ``.tsv``, ``.txt`` with a
mapping that has an ``[angle]`` table, or ``.xlsx``; or an MDF file, ``.mf4``/``.mdf``, whose
channels lie on an angle master: :class:`~crankpress.acquire.mdf_import.MdfTable`, a channel
name for a column). The file is a table with a column of crank angles and one pressure column
per cylinder, in one of three forms:

* **long**: the cycles stacked, one row per angle; a new cycle starts where ``cycle_column``
  changes or, without one, where the angle restarts (falls);
* **wide**: one column per cycle and cylinder (``columns = [...]`` or a glob such as
  ``"P1 cycle *"`` or ``"P1 cycle * [bar]"`` in the channel's table: ``*`` and ``?`` the only
  wildcards, brackets the names' own), one angle column for all;
* **single**: one cycle (a long table without a restart).

Every cycle spans the 720 deg of a four-stroke cycle on the same angles: ``720 / step``
rows, or one more when both ends are given (``-360 .. 360``). The mapping says where the
angle's zero is (``zero_deg``: the file's angle of the firing TDC of cylinder 1, default 0),
its unit (``deg`` or ``rad``) and the speed (``speed_column``, ``speed_rpm``, or the
mapping's ``[operating_point] speed_rpm``); the ``[engine]``, ``[pegging]`` and
``[operating_point]`` tables are an engine description (docs/engine.md), so the pegging
method of an absolute or already pegged trace travels with the recording.

The values are recorded as they are in the file (float64 samples, the unit's factor in the
channel's scaling), one :class:`~crankpress.recording.blocks.AnalogBlock` per cycle on
``/raw/adc``: row ``i`` of cycle ``k`` is sample ``k * rows_per_cycle + i`` at convention angle
``first_deg + i * step_deg`` (0 = firing TDC of cylinder 1), its time that angle at the
declared speed. The ``angle_domain`` metadata section holds that axis
(:class:`~crankpress.recording.info.AngleAxis`); processing takes the crank angle from it,
there are no crank kinematics (docs/recording-format.md).
"""

from __future__ import annotations

import fnmatch
import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..conventions import CYCLE_DEG
from ..documents import loads_toml
from ..engine_description import EngineDescription
from ..plausibility import PRESSURE_UNITS, SPEED_RANGE_RPM, PressureSpan, named_unit_problem, speed_problem
from ..recording.blocks import AnalogBlock, AnalogChannel
from ..recording.info import MANIFOLD_CHANNEL, AngleAxis, RecordingKind
from .import_map import ENGINE_SECTIONS, add_pressure_samples, check_keys, check_pressure_samples, mapping_engine
from .mdf_import import MDF_SUFFIXES, MdfTable
from .sources import Option, Source, SourceError
from .text_table import TEXT_SUFFIXES, TextTable

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["AngleSource", "AngleMap", "load_angle_map", "is_angle_mapping", "PRESSURE_UNITS"]

#: Angle units of ``[angle] unit`` -> deg.
ANGLE_UNITS = {"deg": 1.0, "rad": 180.0 / math.pi}
#: Largest angle step, deg: coarser tables do not resolve combustion.
MAX_STEP_DEG = 2.0
#: A step may depart from the table's step by this fraction of it (angles printed to few digits).
_STEP_TOL = 0.01
_ANGLE_KEYS = {"column", "unit", "step_deg", "zero_deg", "cycle_column", "speed_column", "speed_rpm", "sheet",
               "channels"}
_CHANNEL_KEYS = {"column", "columns", "unit", "unit_per_volt", "unit_offset", "sensor"}
_TEXT_KEYS = {"delimiter", "columns", "decimal", "skip_rows"}
_ROLE_PREFIX = "p_cyl"


@dataclass
class AngleMap:
    """A parsed angle-domain mapping (``[angle]``, ``[angle.channels.p_cyl<N>]``, ``[csv]``)."""

    angle: dict
    channels: dict  # role -> table, in cylinder order
    csv: dict = field(default_factory=dict)
    text: str = ""
    #: The ``[engine]`` / ``[pegging]`` / ``[operating_point]`` tables as an engine description, None if absent.
    engine: EngineDescription | None = None

    @property
    def wide(self) -> bool:
        """One column per cycle (the channels give ``columns``)."""
        return any("columns" in t for t in self.channels.values())


def _read_toml(path: str | Path) -> tuple[dict, str]:
    try:
        text = open(path, encoding="utf-8").read()
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"mapping {path}: {exc}") from exc
    try:
        return loads_toml(text), text
    except tomllib.TOMLDecodeError as exc:
        raise SourceError(f"mapping {path}: not valid TOML: {exc}; fix the TOML (see docs/importing.md)") from exc


def is_angle_mapping(path: str | Path) -> bool:
    """Whether the mapping file ``path`` describes an angle-domain export (has an ``[angle]`` table)."""
    try:
        data, _ = _read_toml(path)
    except SourceError:
        return False
    return isinstance(data.get("angle"), dict)


def _num(where: str, v: object, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0):
        raise SourceError(f"mapping: {where} = {v!r}; it must be a {'number > 0' if positive else 'finite number'}")
    return float(v)


def load_angle_map(path: str | Path) -> AngleMap:
    """Read and validate an angle-domain mapping (errors name the table and key)."""
    data, text = _read_toml(path)
    unknown = sorted(set(data) - {"angle", "csv", *ENGINE_SECTIONS})
    if unknown:
        raise SourceError(f"mapping {path}: unknown section(s) {', '.join(unknown)} beside [angle]; "
                          f"use one of: angle, csv, {', '.join(ENGINE_SECTIONS)}")
    if "angle" not in data:
        raise SourceError(f"mapping {path}: no [angle] table (the angle column of an angle-domain export)")
    angle = dict(check_keys("angle", data["angle"], _ANGLE_KEYS))
    chans = angle.pop("channels", {})
    if not isinstance(chans, dict):
        raise SourceError("mapping: [angle.channels] must hold tables [angle.channels.p_cyl<N>]")
    if "column" not in angle or not isinstance(angle["column"], str):
        raise SourceError("mapping: [angle] needs column = \"...\" (the crank-angle column)")
    for key in ("cycle_column", "speed_column", "sheet"):
        if key in angle and not isinstance(angle[key], str):
            raise SourceError(f"mapping: [angle] {key} = {angle[key]!r} must be a string; put it in quotes")
    unit = angle.get("unit", "deg")
    if unit not in ANGLE_UNITS:
        raise SourceError(f"mapping: angle.unit = {unit!r}; use one of {', '.join(ANGLE_UNITS)}")
    if "step_deg" in angle:
        _num("angle.step_deg", angle["step_deg"], positive=True)
    if "zero_deg" in angle:
        _num("angle.zero_deg", angle["zero_deg"])
    if "speed_rpm" in angle:
        _num("angle.speed_rpm", angle["speed_rpm"], positive=True)
    if "speed_rpm" in angle and "speed_column" in angle:
        raise SourceError("mapping: [angle] gives both speed_rpm and speed_column; keep one")
    roles = []
    for role, t in chans.items():
        m = role[len(_ROLE_PREFIX):]
        if role == MANIFOLD_CHANNEL:
            m = "1000000"  # after the cylinders
        elif not (role.startswith(_ROLE_PREFIX) and m.isdigit() and int(m) >= 1 and not m.startswith("0")):
            raise SourceError(f"mapping: angle.channels.{role}: the role must be p_cyl<N> (N = 1, 2, ...) or "
                              f"{MANIFOLD_CHANNEL} (absolute manifold pressure, for two-BDC pegging)")
        check_keys(f"angle.channels.{role}", t, _CHANNEL_KEYS)
        if ("column" in t) == ("columns" in t):
            raise SourceError(f"mapping: angle.channels.{role} needs column = \"...\" (long form) or "
                              "columns = [...] / \"glob*\" (wide form: one column per cycle)")
        u = t.get("unit", "bar")
        if u not in PRESSURE_UNITS:
            raise SourceError(f"mapping: angle.channels.{role}.unit = {u!r}; use one of {', '.join(PRESSURE_UNITS)}")
        if "column" in t and (why := named_unit_problem(str(t["column"]), t, f"angle.channels.{role}.column")):
            raise SourceError(why)
        for k in ("unit_per_volt", "unit_offset"):
            if k in t:
                _num(f"angle.channels.{role}.{k}", t[k], positive=k == "unit_per_volt")
        roles.append((int(m), role))
    if not any(r != MANIFOLD_CHANNEL for _, r in roles):
        raise SourceError(f"mapping {path}: [angle.channels.p_cyl<N>] maps no pressure column")
    m = AngleMap(angle=angle, channels={r: chans[r] for _, r in sorted(roles)},
                 csv=dict(check_keys("csv", data.get("csv", {}), _TEXT_KEYS)), text=text)
    if len({"columns" in t for t in m.channels.values()}) > 1:
        raise SourceError("mapping: every angle.channels table gives column (long form) or every one columns "
                          "(wide form), not a mix")
    if m.wide and "cycle_column" in angle:
        raise SourceError("mapping: [angle] cycle_column is for the long form; the wide form has one column per cycle")
    m.engine = mapping_engine(data, path)
    return m


class _Table:
    """Named numeric columns of a text or .xlsx file, with where each value came from for errors."""

    def __init__(self, path: Path, m: AngleMap) -> None:
        self.path = path
        self.text: TextTable | None = None
        if path.suffix.lower() == ".xlsx":
            self._read_xlsx(m)
        else:
            c = m.csv
            self.text = TextTable(path, delimiter=c.get("delimiter"), columns=c.get("columns"),
                                  decimal=c.get("decimal", "."), skip_rows=c.get("skip_rows", 0))
            self.names = list(self.text.columns)
            self.first_line = self.text.header_lines + 1  # 1-based line of data row 0
            self._cache: dict = {}

    def _read_xlsx(self, m: AngleMap) -> None:
        try:
            import openpyxl  # type: ignore[import-untyped]
        except ImportError:
            raise SourceError(f"{self.path}: reading .xlsx needs openpyxl: pip install 'crankpress[xlsx]'") from None
        try:
            wb = openpyxl.load_workbook(self.path, read_only=True, data_only=True)
        except Exception as exc:  # openpyxl raises zipfile, KeyError, InvalidFileException ... on a bad file
            raise SourceError(f"{self.path}: not a readable .xlsx workbook ({type(exc).__name__}: {exc})") from None
        sheet = m.angle.get("sheet")
        if sheet is not None and sheet not in wb.sheetnames:
            raise SourceError(f"{self.path}: no sheet {sheet!r} (sheets: {', '.join(wb.sheetnames)})")
        ws = wb[sheet] if sheet is not None else wb.worksheets[0]
        skip = int(m.csv.get("skip_rows", 0))
        rows = list(ws.iter_rows(values_only=True))
        wb.close()
        if len(rows) <= skip + 1:
            raise SourceError(f"{self.path}: sheet {ws.title!r} has no data rows under its header")
        self.names = ["" if v is None else str(v).strip() for v in rows[skip]]
        self.first_line = skip + 2  # spreadsheet row of data row 0
        body = rows[skip + 1:]
        while body and all(v is None for v in body[-1]):
            body = body[:-1]
        self.sheet = ws.title
        self._cache = {}
        for j, name in enumerate(self.names):
            if not name:
                continue
            col = np.empty(len(body))
            for i, r in enumerate(body):
                v = r[j] if j < len(r) else None
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    col[i] = np.nan if v is None else _cell_error(self, name, j, i, v)
                else:
                    col[i] = float(v)
            self._cache[name] = col
        self.text = None

    def where(self, row: int) -> str:
        """``line N`` (text) or ``row N`` (spreadsheet) of data row ``row``."""
        return f"{'row' if self.text is None else 'line'} {self.first_line + row}"

    def index(self, name: str, where: str) -> None:
        if name not in self.names:
            raise SourceError(f"{self.path}: [{where}] column {name!r} is not in the file; name one of its columns: "
                              f"{', '.join(repr(n) for n in self.names if n)}")

    def glob(self, pattern: str, where: str) -> list[str]:
        """The columns ``pattern`` matches: ``*`` any text, ``?`` one character; brackets are the
        column names' own (``"P1 cycle * [bar]"``), not fnmatch's character sets."""
        literal = pattern.replace("[", "[[]")
        got = [n for n in self.names if n and fnmatch.fnmatchcase(n, literal)]
        if not got:
            raise SourceError(f"{self.path}: [{where}] columns = {pattern!r} matches no column; its columns: "
                              f"{', '.join(repr(n) for n in self.names if n)}")
        return got

    def read(self, names: list[str]) -> dict:
        want = [n for n in dict.fromkeys(names) if n not in self._cache]
        if want and self.text is not None:
            self._cache.update(self.text.read(want, allow_empty=want))
        return {n: np.asarray(self._cache[n], dtype=np.float64) for n in names}


def _cell_error(t: _Table, name: str, j: int, i: int, v: object) -> float:
    from openpyxl.utils import get_column_letter  # type: ignore[import-untyped]

    raise SourceError(f"{t.path}: sheet {t.sheet!r} cell {get_column_letter(j + 1)}{t.first_line + i} "
                      f"(column {name!r}) holds {v!r}, not a number")


@dataclass
class _Cycles:
    """The cycles of a table: angles of each cycle's rows (the file's, in deg) and the rows."""

    first_row: list  # data row of each cycle's first sample
    rows: int
    angle_deg: np.ndarray  # (rows,) of the first cycle


#: The files an angle-domain export is read from: text tables (with an ``[angle]`` mapping),
#: ``.xlsx`` workbooks, and MDF files with an angle master.
ANGLE_SUFFIXES = (*TEXT_SUFFIXES, ".xlsx", *MDF_SUFFIXES)


class AngleSource(Source):
    """An angle-domain export as a source of raw analogue blocks (see the module docstring)."""

    name = "angle"
    suffixes = (".xlsx",)
    description = "angle-domain export (pressure per crank angle; .xlsx, or .csv/.txt/.mf4 with [angle] in --map)"
    options = (
        Option("--map", Path, "mapping file (TOML) from the file's channels to roles (docs/importing.md)",
               dest="mapping"),
    )
    metadata_sections = ("angle_domain", "sensors")
    kind = RecordingKind.ANGLE_DOMAIN

    def __init__(self, path: str | Path, mapping: str | Path | AngleMap, *, speed_rpm: float | None = None) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise SourceError(f"{self.path}: no such file")
        if self.path.stat().st_size == 0:
            raise SourceError(f"{self.path}: the file is empty; give the export with its data")
        suffix = self.path.suffix.lower()
        if suffix not in ANGLE_SUFFIXES:
            raise SourceError(f"{self.path}: an angle-domain export (a mapping with an [angle] table) is read from "
                              f"{', '.join(ANGLE_SUFFIXES)} files, not {suffix or 'a file without a suffix'}: "
                              "export the pressure per crank angle as CSV or MDF4, or map a time-domain "
                              "recording's channels without [angle] (docs/importing.md, \"Angle-domain exports\")")
        self.map = mapping if isinstance(mapping, AngleMap) else load_angle_map(mapping)
        m = self.map
        a = m.angle
        if suffix in MDF_SUFFIXES:  # an MDF file's channels on an angle master
            unit = a.get("unit", "deg")
            self.table: _Table | MdfTable = MdfTable(self.path, unit, CYCLE_DEG / ANGLE_UNITS[unit])
        else:
            self.table = _Table(self.path, m)
        self.table.index(a["column"], "angle")
        for key in ("cycle_column", "speed_column"):
            if key in a:
                self.table.index(a[key], f"angle] {key}")
        self.columns: dict[str, list[str]] = {}
        for role, t in m.channels.items():
            where = f"angle.channels.{role}"
            if "column" in t:
                self.table.index(t["column"], where)
                self.columns[role] = [t["column"]]
            else:
                cols = t["columns"]
                if isinstance(cols, str):
                    cols = self.table.glob(cols, where)
                elif not (isinstance(cols, list) and cols and all(isinstance(c, str) for c in cols)):
                    raise SourceError(f"mapping: {where}.columns = {cols!r}; give a list of column names or a glob")
                for c in cols:
                    self.table.index(c, where)
                self.columns[role] = list(cols)
        counts = {role: len(c) for role, c in self.columns.items()}
        if len(set(counts.values())) > 1:
            raise SourceError(f"{self.path}: the wide form needs as many cycle columns for every cylinder; "
                              f"got {', '.join(f'{r}: {n}' for r, n in counts.items())}")
        self._read(speed_rpm)

    @classmethod
    def from_options(cls, path: str | Path, *, mapping: str | Path | None = None,  # type: ignore[override]
                     speed_rpm: float | None = None) -> AngleSource:
        """The source of ``path``; ``mapping`` (``--map``) is required. ``speed_rpm`` (the
        import's ``--rpm``, or an ``--engine`` file's operating point) is the speed when the
        mapping gives none."""
        if mapping is None:
            raise SourceError(f"{path}: importing an angle-domain export needs --map MAP.toml with an [angle] "
                              "table (docs/importing.md, \"Angle-domain exports\")")
        return cls(path, mapping, speed_rpm=speed_rpm)

    # -- reading and checking ------------------------------------------------------
    def _read(self, speed_rpm: float | None) -> None:
        a, t = self.map.angle, self.table
        names = [a["column"], *(a[k] for k in ("cycle_column", "speed_column") if k in a)]
        names += [c for cols in self.columns.values() for c in cols]
        d = t.read(names)
        theta = d[a["column"]] * ANGLE_UNITS[a.get("unit", "deg")]
        n_rows = theta.shape[0]
        # trailing rows empty in every used column (a shorter sheet) are not data
        used = np.column_stack([d[n] for n in names])
        keep = n_rows - int(np.argmax(~np.all(np.isnan(used[::-1]), axis=1))) if n_rows else 0
        if keep == 0 or np.all(np.isnan(used)):
            raise SourceError(f"{self.path}: no data rows")
        theta = theta[:keep]
        for n in names:
            d[n] = d[n][:keep]
            bad = np.flatnonzero(~np.isfinite(d[n]))
            if bad.size:
                raise SourceError(f"{self.path}: {t.where(int(bad[0]))}: column {n!r} is empty or not a number "
                                  f"(every mapped column needs a value on every row)")
        cycle_col = d.get(a.get("cycle_column", ""))
        cyc = self._cycles(theta, cycle_col)
        self.first_cycle = 0
        if cycle_col is not None:
            c0 = float(cycle_col[0])
            if c0 != round(c0):
                raise SourceError(f"{self.path}: {t.where(0)}: cycle {c0:g} in column {a['cycle_column']!r}; the "
                                  "cycle column holds whole cycle numbers")
            self.first_cycle = int(c0)
        self.step_deg = self._step(theta, cyc)
        self.zero_deg = float(a.get("zero_deg", 0.0))
        n_open = int(round(CYCLE_DEG / self.step_deg))
        if abs(n_open * self.step_deg - CYCLE_DEG) > 1e-6 * CYCLE_DEG:
            raise SourceError(f"{self.path}: the angle step {self.step_deg:g} deg does not divide the 720 deg of a "
                              "cycle")
        if cyc.rows not in (n_open, n_open + 1):
            span = (cyc.rows - 1) * self.step_deg
            raise SourceError(f"{self.path}: a cycle spans {span:g} deg ({cyc.rows} rows from "
                              f"{t.where(cyc.first_row[0])}, {self.step_deg:g} deg steps); an engine cycle is "
                              f"720 deg: {n_open} rows, or {n_open + 1} with both ends")
        self.rows_per_cycle = cyc.rows
        q = theta[0] / self.step_deg  # printed angles: on the step's lattice when they are within tolerance of it
        first_file_deg = round(q) * self.step_deg if abs(q - round(q)) < _STEP_TOL else float(theta[0])
        self.first_deg = float(first_file_deg - self.zero_deg)
        self.form = "wide" if self.map.wide else ("long" if len(cyc.first_row) > 1 else "single")
        self.values = self._values(d, cyc)  # (cycles, rows, n_ch) as in the file
        self.n_cycles = self.values.shape[0]
        self.speed_rpm, self.speed_from, self.cycle_speed_rpm = self._speed(d, cyc, speed_rpm)
        why = speed_problem(self.speed_rpm)
        if why is not None:
            raise SourceError(f"{self.path}: the speed from {self.speed_from} is {self.speed_rpm:,.0f} rpm, outside "
                              f"{SPEED_RANGE_RPM[0]:g} .. {SPEED_RANGE_RPM[1]:,.0f} rpm of a running engine; "
                              "check its value and unit")

    def _cycles(self, theta: np.ndarray, cycle_col: np.ndarray | None) -> _Cycles:
        t = self.table
        n = theta.shape[0]
        if self.map.wide:
            starts = [0]
        elif cycle_col is not None:
            starts = [0, *(np.flatnonzero(np.diff(cycle_col) != 0) + 1).tolist()]
        else:
            starts = [0, *(np.flatnonzero(np.diff(theta) < 0) + 1).tolist()]
        bounds = [*starts, n]
        lengths = np.diff(bounds)
        for k, (s, e) in enumerate(zip(bounds[:-1], bounds[1:])):
            dth = np.diff(theta[s:e])
            bad = np.flatnonzero(dth <= 0)
            if bad.size:
                i = s + int(bad[0]) + 1
                raise SourceError(f"{self.path}: {t.where(i)}: angle {theta[i]:g} deg after {theta[i - 1]:g} deg: "
                                  f"the angle must increase within a cycle (cycle {k + 1}, from {t.where(s)})")
            if lengths[k] != lengths[0]:
                raise SourceError(f"{self.path}: cycle {k + 1} ({t.where(s)} to {t.where(e - 1)}) has {lengths[k]} "
                                  f"rows, cycle 1 has {lengths[0]}: every cycle must cover the same angles "
                                  "(ragged cycles)")
            if not np.allclose(theta[s:e], theta[:lengths[0]], rtol=0.0, atol=_STEP_TOL * max(
                    float(np.median(np.diff(theta[:lengths[0]]))) if lengths[0] > 1 else 1.0, 1e-9)):
                j = s + int(np.argmax(np.abs(theta[s:e] - theta[:lengths[0]])))
                raise SourceError(f"{self.path}: {t.where(j)}: angle {theta[j]:g} deg; cycle {k + 1} must repeat the "
                                  f"angles of cycle 1 ({theta[j - s]:g} deg there)")
        return _Cycles(first_row=starts, rows=int(lengths[0]), angle_deg=theta[:lengths[0]])

    def _step(self, theta: np.ndarray, cyc: _Cycles) -> float:
        t = self.table
        dth = np.diff(cyc.angle_deg)
        if dth.size < 3:
            raise SourceError(f"{self.path}: a cycle of {cyc.rows} rows is too short for an angle axis")
        given = self.map.angle.get("step_deg")
        step = float(given) if given is not None else float(np.round(np.median(dth), 6))
        if step > MAX_STEP_DEG:
            raise SourceError(f"{self.path}: angle step {step:g} deg; at most {MAX_STEP_DEG:g} deg resolves combustion")
        off = np.flatnonzero(np.abs(dth - step) > _STEP_TOL * step)
        if off.size:
            i = int(off[0]) + 1
            raise SourceError(f"{self.path}: {t.where(i)}: angle {theta[i]:g} deg after {theta[i - 1]:g} deg: a step "
                              f"of {dth[i - 1]:g} deg where the table's step is {step:g} deg (the angles must be "
                              "uniform; set [angle] step_deg if the file's step is another)")
        return step

    def _values(self, d: dict, cyc: _Cycles) -> np.ndarray:
        roles = list(self.columns)
        if self.map.wide:
            n_cyc = len(self.columns[roles[0]])
            return np.stack([np.column_stack([d[self.columns[r][k]] for r in roles]) for k in range(n_cyc)])
        cols = np.column_stack([d[self.columns[r][0]] for r in roles])
        return np.stack([cols[s:s + cyc.rows] for s in cyc.first_row])

    def _speed(self, d: dict, cyc: _Cycles, given: float | None) -> tuple[float, str, list | None]:
        a = self.map.angle
        if "speed_column" in a:
            v = d[a["speed_column"]]
            per = [float(np.mean(v[s:s + cyc.rows])) for s in cyc.first_row] if not self.map.wide else [
                float(np.mean(v))]
            if not all(x > 0 for x in per):
                raise SourceError(f"{self.path}: speed column {a['speed_column']!r} must be > 0 rpm")
            return float(np.mean(per)), f"column {a['speed_column']!r}", per
        if "speed_rpm" in a:
            return float(a["speed_rpm"]), "mapping [angle] speed_rpm", None
        op = self.map.engine.operating_point if self.map.engine is not None else {}
        if op.get("speed_rpm"):
            return float(op["speed_rpm"]), "mapping [operating_point] speed_rpm", None
        if given is not None and given > 0:
            return float(given), "--rpm / the engine description's operating point", None
        raise SourceError(f"{self.path}: the speed is not known: give [angle] speed_column = \"...\" or "
                          "speed_rpm = ..., [operating_point] speed_rpm in the mapping, or --rpm")

    # -- source contract -------------------------------------------------------------
    @property
    def axis(self) -> AngleAxis:
        """The recording's angle axis (its ``angle_domain`` metadata)."""
        return AngleAxis(first_deg=self.first_deg, step_deg=self.step_deg, rows_per_cycle=self.rows_per_cycle,
                         cycles=self.n_cycles, speed_rpm=self.speed_rpm, first_cycle=self.first_cycle)

    @property
    def sample_rate_hz(self) -> float:
        """Rows per second at the declared speed."""
        return 6.0 * self.speed_rpm / self.step_deg

    def metadata(self) -> dict:
        chans = {role: {"columns": cols if self.map.wide else cols[0],
                        "unit": self.map.channels[role].get("unit", "bar"), "stored": "float64 samples"}
                 for role, cols in self.columns.items()}
        section = {**self.axis.to_metadata(), "zero_deg": self.zero_deg, "unit": self.map.angle.get("unit", "deg"),
                   "form": self.form, "speed_from": self.speed_from, "file": self.path.name,
                   "mapping": self.map.text}
        if self.cycle_speed_rpm is not None:
            section["cycle_speed_rpm"] = self.cycle_speed_rpm
        return {"angle_domain": section, "sensors": {"adc": chans}}

    def blocks(self) -> Iterator:
        chans = []
        for j, (role, t) in enumerate(self.map.channels.items()):
            bar = PRESSURE_UNITS[t.get("unit", "bar")]  # value = (x * unit_per_volt + unit_offset) in unit
            chans.append(AnalogChannel(role, "bar", 1.0, 0.0, bar * float(t.get("unit_per_volt", 1.0)),
                                       bar * float(t.get("unit_offset", 0.0)),
                                       str(t.get("sensor", ""))))
            span = PressureSpan()
            add_pressure_samples(span, chans[-1], self.values[..., j].ravel())
            check_pressure_samples(chans[-1], span, f"{self.path}: angle.channels.{role}")
        fs = self.sample_rate_hz
        for k in range(self.n_cycles):
            first = k * self.rows_per_cycle
            yield AnalogBlock(tuple(chans), fs, first, np.ascontiguousarray(self.values[k]), first / fs)
