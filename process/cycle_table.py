"""The per-cycle result table: one row per cycle x cylinder of a processed recording, on pyarrow.

:func:`cycle_table` turns a derived recording's ``/derived/cycles`` into a
:class:`pyarrow.Table`: the recording's name, its source's SHA-256, the operating point
(``speed_rpm``, ``load_nm`` of its ``test_point`` metadata) and every field of
:class:`~crankpress.recording.blocks.CycleMetrics` in the block's order (a field added to the
block appears without a change here): integers (``cycle``, ``cylinder``, the ``flags`` bit set of
:class:`~crankpress.recording.blocks.CycleFlag`, the ``combustion`` value of
:class:`~crankpress.recording.blocks.CombustionClass`) as int64, figures as float64, ``source``
as a string. With a ``crankpress predict`` output its figures join on (cycle, cylinder) as
``reconstructed_<field>`` (an outer join: a row of either side is kept), and its ``outside_validity``
and ``implausible_reconstruction`` markers are the boolean columns :data:`OUTSIDE_COLUMN` and
:data:`IMPLAUSIBLE_COLUMN`. The schema carries :data:`TABLE_VERSION` and each column's unit.

A campaign is a Parquet dataset partitioned by recording (hive layout),
``ROOT/cycles/recording=<key>/part-0.parquet`` (:func:`write_partition`), with the failures
of a batch in ``ROOT/failures.parquet`` (:func:`write_failures`); :func:`read_campaign` reads it.

:func:`trace_table` is the angle-domain traces in long form (one row per cycle x cylinder x crank
angle); :func:`write_table` writes either table as one Parquet or CSV file (``crankpress export``).
"""

from __future__ import annotations

import contextlib
import enum
import math
import os
import time
import urllib.parse
from collections.abc import Iterable, Iterator
from dataclasses import fields
from pathlib import Path

import pyarrow as pa  # type: ignore[import-untyped]
import pyarrow.parquet as pq  # type: ignore[import-untyped]

from ..recording.blocks import CombustionClass, CycleFlag, CycleMetrics
from ..recording.info import (
    EVENTS_TOPIC,
    IMPLAUSIBLE_KIND,
    OUTSIDE_VALIDITY_KIND,
    PREDICTED_CYCLES_TOPIC,
    missing_data,
)

__all__ = ["TABLE_VERSION", "VERSION_KEY", "CYCLES_TOPIC", "PREDICTED_CYCLES_TOPIC", "RECONSTRUCTED_PREFIX",
           "OUTSIDE_COLUMN", "IMPLAUSIBLE_COLUMN", "KEY_FIELDS", "cycle_table", "table_schema", "write_partition",
           "write_failures", "recording_key", "partition_path", "read_campaign", "FAILURES_NAME", "trace_table",
           "TRACE_COLUMNS", "TABLE_FORMATS", "write_table", "missing_data", "operating_point", "trace_schema",
           "trace_batches", "TRACE_BATCH_CYCLES"]

#: Version of the table's layout (schema metadata :data:`VERSION_KEY`): raised when a column changes
#: meaning or type; a column added at the end (a new CycleMetrics field) keeps it.
TABLE_VERSION = 1
#: The schema metadata key of :data:`TABLE_VERSION`.
VERSION_KEY = b"crankpress.cycle_table_version"
#: Where a derived recording keeps its CycleMetrics (a prediction keeps the reconstruction's on
#: :data:`~crankpress.recording.info.PREDICTED_CYCLES_TOPIC`).
CYCLES_TOPIC = "/derived/cycles"
#: Prefix of a prediction's columns.
RECONSTRUCTED_PREFIX = "reconstructed_"
#: The column of a prediction's ``outside_validity`` markers (bool: the model reconstructed that
#: cycle outside its validity range; null where it reconstructed no row), after the reconstructed ones.
OUTSIDE_COLUMN = "outside_validity"
#: The column of a prediction's ``implausible_reconstruction`` markers (bool: the reconstruction of that
#: cycle is no possible pressure, its ``reconstructed_*`` figures NaN; null where it reconstructed no row),
#: after :data:`OUTSIDE_COLUMN`. Read from the markers, so a prediction written before its
#: ``reconstructed_flags`` carried ``IMPLAUSIBLE_RECONSTRUCTION`` says it too.
IMPLAUSIBLE_COLUMN = "implausible_reconstruction"
#: The columns a prediction joins on.
KEY_FIELDS = ("cycle", "cylinder")
#: The enumerations of integer fields (their values in the field metadata ``description``).
_ENUMS: dict[str, type[enum.IntEnum] | type[enum.IntFlag]] = {"flags": CycleFlag, "combustion": CombustionClass}
#: The columns of :func:`trace_table`: name -> (type, unit).
TRACE_COLUMNS = {"recording": (pa.string(), ""), "cycle": (pa.int64(), ""), "cylinder": (pa.int64(), ""),
                 "theta_deg": (pa.float64(), "deg"), "pressure_bar": (pa.float64(), "bar"),
                 "omega_rad_s": (pa.float64(), "rad/s"), "alpha_rad_s2": (pa.float64(), "rad/s^2")}
#: Engine cycles per record batch of :func:`trace_batches` (a 0.1 deg grid: 7200 rows a cylinder and cycle).
TRACE_BATCH_CYCLES = 32
#: The file formats of :func:`write_table` (their suffixes: :class:`~crankpress.recording.output.OutputKind`).
TABLE_FORMATS = ("parquet", "csv", "xlsx")
#: Rows of an Excel sheet below its header line (the format's limit, 2**20 rows in all).
XLSX_MAX_ROWS = 2**20 - 1
#: An undefined figure (NaN) in an Excel workbook: the error value Excel's charts and functions leave out
#: (pandas.read_excel reads it as NaN); a missing value (null) is an empty cell.
XLSX_NAN = "#N/A"
#: The failures table of a batch, beside ``cycles/``.
FAILURES_NAME = "failures.parquet"
#: What to do with a ``crankpress predict`` output given as the processed recording (:func:`missing_data`).
_EXPORT_IT = "export the processed recording it was made from, with --prediction for its reconstructed figures"
_PART_NAME = "part-0.parquet"


def _kind(field_type: object) -> pa.DataType:
    """The arrow type of a CycleMetrics field of annotation ``field_type``."""
    if field_type in ("int", int):
        return pa.int64()
    if field_type in ("float", float):
        return pa.float64()
    if field_type in ("str", str):
        return pa.string()
    raise TypeError(f"CycleMetrics field type {field_type!r} has no column type in process/cycle_table.py")


def _unit(name: str, kind: pa.DataType) -> str:
    """The unit of a figure, by the unit its name ends in (:func:`~crankpress.process.can_results.figure_encoding`)."""
    if not pa.types.is_floating(kind):
        return ""
    from .can_results import ResultsCanError, figure_encoding

    try:
        return figure_encoding(name).unit
    except ResultsCanError:
        return ""


def _field(name: str, kind: pa.DataType, unit: str = "", description: str = "") -> pa.Field:
    meta = {}
    if unit:
        meta[b"unit"] = unit.encode()
    if description:
        meta[b"description"] = description.encode()
    return pa.field(name, kind, metadata=meta or None)


def _metric_fields(prefix: str = "", skip: Iterable[str] = ()) -> list[pa.Field]:
    out = []
    for f in fields(CycleMetrics):
        if f.name in skip:
            continue
        kind = _kind(f.type)
        values = _ENUMS.get(f.name)
        desc = (f"{values.__name__} ({'bit set' if issubclass(values, enum.IntFlag) else 'value'}: "
                + ", ".join(f"{int(m)} {m.name}" for m in values) + ")") if values else ""
        out.append(_field(prefix + f.name, kind, _unit(f.name, kind), desc))
    return out


def table_schema(*, predicted: bool = False) -> pa.Schema:
    """The table's schema (:data:`TABLE_VERSION` in its metadata, each figure's unit in its field's)."""
    head = [_field("recording", pa.string(), description="the recording's partition key (recording_key)"),
            _field("source_sha256", pa.string(), description="SHA-256 of the raw recording processed"),
            _field("speed_rpm", pa.float64(), "rpm", "the test point's speed (NaN: not stated; operating_point)"),
            _field("load_nm", pa.float64(), "N m", "the test point's load (NaN: not stated)")]
    cols = head + _metric_fields()
    if predicted:
        cols += _metric_fields(RECONSTRUCTED_PREFIX, skip=KEY_FIELDS)
        cols.append(_field(OUTSIDE_COLUMN, pa.bool_(), description=(
            f"the prediction's {OUTSIDE_VALIDITY_KIND} marker: the cycle lies outside the model's validity range "
            "(its band is NaN); null where the model reconstructed no row")))
        cols.append(_field(IMPLAUSIBLE_COLUMN, pa.bool_(), description=(
            f"the prediction's {IMPLAUSIBLE_KIND} marker: the reconstruction of the cycle is no possible pressure "
            "(its reconstructed figures are NaN); null where the model reconstructed no row")))
    return pa.schema(cols, metadata={VERSION_KEY: str(TABLE_VERSION).encode()})


def _read_metrics(path: str | Path, topic: str) -> tuple[list[CycleMetrics], dict, set[str], dict[str, set[int]]]:
    """The CycleMetrics of ``topic`` in (cycle, cylinder) order, the metadata and the topics of ``path``,
    and the cycles its ``outside_validity`` and ``implausible_reconstruction`` markers name (a prediction's;
    :data:`OUTSIDE_COLUMN`, :data:`IMPLAUSIBLE_COLUMN`), by marker kind."""
    from ..recording.blocks import Marker
    from ..recording.reader import open_recording

    rec = open_recording(path)
    rows: list[CycleMetrics] = []
    marked: dict[str, set[int]] = {OUTSIDE_VALIDITY_KIND: set(), IMPLAUSIBLE_KIND: set()}
    for _, _, b in rec.iter_messages([topic, EVENTS_TOPIC]):
        if isinstance(b, CycleMetrics):
            rows.append(b)
        elif isinstance(b, Marker) and b.kind in marked and b.topic == topic:
            cycle = str(b.extra.get("cycle", ""))
            if cycle.lstrip("-").isdigit():
                marked[b.kind].add(int(cycle))
    rows.sort(key=lambda b: (b.cycle, b.cylinder))
    return rows, rec.metadata, {t.topic for t in rec.topics()}, marked


def _number(value: object) -> float:
    """A metadata number as float (NaN when missing or not a number)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return math.nan
    return float(value)


def operating_point(metadata: dict) -> tuple[float, float]:
    """``(speed_rpm, load_nm)`` of a recording's metadata: its ``test_point``, else for the speed the
    one an angle-domain import declared (its ``angle_domain`` section); NaN where neither says."""
    from ..recording.info import ANGLE_SECTION

    tp = metadata.get("test_point") or {}
    speed = _number(tp.get("speed_rpm"))
    if math.isnan(speed):
        speed = _number((metadata.get(ANGLE_SECTION) or {}).get("speed_rpm"))
    return speed, _number(tp.get("load_nm"))


def _check_same_source(derived: str | Path, prov: dict, predicted: str | Path, pred_metadata: dict) -> None:
    """ValueError when the prediction ``predicted`` was made from another raw recording than ``derived``:
    both provenances name a ``source_sha256`` (``predict`` copies the processed file's) and they differ.
    Without one on either side the join's own check (a cycle and cylinder in common) is all there is."""
    pred_prov = pred_metadata.get("provenance") if isinstance(pred_metadata, dict) else None
    pred_prov = pred_prov if isinstance(pred_prov, dict) else {}
    ours, theirs = prov.get("source_sha256"), pred_prov.get("source_sha256")
    if not (isinstance(ours, str) and isinstance(theirs, str)) or ours == theirs:
        return

    def named(p: dict, sha: str) -> str:
        src = p.get("source_recording")
        return f"{src} (SHA-256 {sha[:12]}...)" if isinstance(src, str) else f"SHA-256 {sha[:12]}..."

    made = pred_metadata.get("prediction")
    of = made.get("recording") if isinstance(made, dict) else None
    raise ValueError(f"{predicted}: a prediction of another recording: it was made from "
                     f"{of + ', processed from ' if isinstance(of, str) else ''}{named(pred_prov, theirs)}, and "
                     f"{derived} from {named(prov, ours)}; give the `crankpress predict` output of this processed "
                     f"recording (`crankpress predict --model MODEL {derived}` writes one)")


def cycle_table(derived: str | Path, *, recording: str, source_sha256: str | None = None,
                predicted: str | Path | None = None) -> pa.Table:
    """The per-cycle table of a processed recording: one row per cycle x cylinder, in cycle order.

    Parameters
    ----------
    derived : str or Path
        A processed recording (``crankpress process``).
    recording : str
        The ``recording`` column (in a campaign, :func:`recording_key`).
    source_sha256 : str, optional
        The raw recording's SHA-256; None: the derived file's provenance ``source_sha256``.
    predicted : str or Path, optional
        A ``crankpress predict`` output of ``derived``: its CycleMetrics join on (cycle, cylinder) as
        ``reconstructed_<field>``, an outer join: every cylinder cycle of either side is a row, the
        side that has none NaN (null for integers and strings) there; and :data:`OUTSIDE_COLUMN`
        and :data:`IMPLAUSIBLE_COLUMN` from its ``outside_validity`` and ``implausible_reconstruction``
        markers.

    Raises
    ------
    ValueError
        ``derived`` has no ``/derived/cycles`` (a raw recording: process it first), or ``predicted``
        no ``/model/cycles`` or none of its cycles.
    """
    rows, metadata, topics, _ = _read_metrics(derived, CYCLES_TOPIC)
    if not rows:
        raise ValueError(missing_data(derived, topics, "per-cycle figures", CYCLES_TOPIC,
                                      prediction=_EXPORT_IT))
    speed_rpm, load_nm = operating_point(metadata)
    prov = metadata.get("provenance") or {}
    if source_sha256 is None:
        sha = prov.get("source_sha256")
        source_sha256 = sha if isinstance(sha, str) else None
    schema = table_schema(predicted=predicted is not None)
    measured = {(b.cycle, b.cylinder): b for b in rows}
    reconstructed: dict[tuple[int, int], CycleMetrics] = {}
    marked: dict[str, set[int]] = {}
    if predicted is not None:
        pred_rows, pred_metadata, _, marked = _read_metrics(predicted, PREDICTED_CYCLES_TOPIC)
        if not pred_rows:
            raise ValueError(f"{predicted}: no reconstructed cycles (no {PREDICTED_CYCLES_TOPIC} messages); "
                             "give a `crankpress predict` output (.mcap)")
        _check_same_source(derived, prov, predicted, pred_metadata)
        reconstructed = {(b.cycle, b.cylinder): b for b in pred_rows}
        if not measured.keys() & reconstructed.keys():
            raise ValueError(f"{predicted}: no cycle and cylinder in common with {derived}; give the "
                             "`crankpress predict` output of this processed recording")
    keys = sorted(measured.keys() | reconstructed.keys())  # the outer join: a row of either side is kept
    n = len(keys)
    columns: dict[str, list] = {"recording": [recording] * n, "source_sha256": [source_sha256] * n,
                                "speed_rpm": [speed_rpm] * n, "load_nm": [load_nm] * n}

    def side(by_key: dict[tuple[int, int], CycleMetrics], name: str, column: str) -> list:
        missing = math.nan if schema.field(column).type == pa.float64() else None
        return [getattr(by_key[k], name) if k in by_key else missing for k in keys]

    names = [f.name for f in fields(CycleMetrics)]
    for name in names:
        columns[name] = [k[KEY_FIELDS.index(name)] for k in keys] if name in KEY_FIELDS else \
            side(measured, name, name)
    if predicted is not None:
        for name in names:
            if name not in KEY_FIELDS:
                columns[RECONSTRUCTED_PREFIX + name] = side(reconstructed, name, RECONSTRUCTED_PREFIX + name)
        for column, kind in ((OUTSIDE_COLUMN, OUTSIDE_VALIDITY_KIND), (IMPLAUSIBLE_COLUMN, IMPLAUSIBLE_KIND)):
            columns[column] = [k[0] in marked[kind] if k in reconstructed else None for k in keys]
    return pa.Table.from_pydict(columns, schema=schema)


def recording_key(path: Path, inputs_root: Path) -> str:
    """The partition name of recording ``path``: its path relative to ``inputs_root`` (the common
    folder of a batch's inputs) without its suffix, "/" written "__" (``runs/a/p1.mcap`` under
    ``runs`` -> ``a__p1``); unique within a batch (unless a file or folder name holds ``__`` itself:
    ``a__p1.mcap`` beside ``a/p1.mcap``).

    Raises
    ------
    ValueError
        ``path`` does not lie under ``inputs_root``.
    """
    path, root = Path(path), Path(inputs_root)
    try:
        rel = path.relative_to(root) if path.is_absolute() == root.is_absolute() else \
            path.resolve().relative_to(root.resolve())
    except ValueError:
        raise ValueError(f"{path} is not under the inputs' folder {root}; pass the common folder of the "
                         "inputs") from None
    return "__".join(rel.with_suffix("").parts)


def partition_path(root: str | Path, recording: str) -> Path:
    """``root/cycles/recording=<recording>/part-0.parquet`` (the name URI-escaped, as pyarrow reads it back)."""
    return Path(root) / "cycles" / f"recording={urllib.parse.quote(recording, safe='')}" / _PART_NAME


def _write_atomic(table: pa.Table, path: Path) -> Path:
    """Write ``table`` to ``path`` through a temporary name in its folder, then rename (replacing)."""
    from ..recording.output import temp_name

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(temp_name(path.name, os.urandom(4).hex(), hidden=True))
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_partition(table: pa.Table, root: str | Path, recording: str) -> Path:
    """Write one recording's :func:`cycle_table` as its partition of the campaign at ``root``
    (:func:`partition_path`, replacing an older one), atomically; returns the file.

    The ``recording`` column is left out of the file: the partition's folder name carries it
    (``pyarrow.dataset.dataset(root / "cycles", partitioning="hive")`` and
    ``pandas.read_parquet(root / "cycles")`` restore it; :func:`read_campaign` as a string always).
    """
    if "recording" in table.column_names:
        table = table.drop_columns(["recording"])
    return _write_atomic(table, partition_path(root, recording))


def write_failures(rows: Iterable[tuple[str | Path, str] | tuple[str | Path, str, float]], root: str | Path) -> Path:
    """Write a batch's failures as ``root/failures.parquet`` (columns ``path``, ``reason`` and
    ``time``: UTC, when it failed; rows of (path, reason) get the time of the call); returns the file."""
    now = time.time()
    paths, reasons, times = [], [], []
    for row in rows:
        paths.append(str(row[0]))
        reasons.append(str(row[1]))
        times.append(float(row[2]) if len(row) > 2 else now)  # type: ignore[misc]
    schema = pa.schema([pa.field("path", pa.string()), pa.field("reason", pa.string()),
                        pa.field("time", pa.timestamp("us", tz="UTC"))],
                       metadata={VERSION_KEY: str(TABLE_VERSION).encode()})
    table = pa.Table.from_pydict({"path": paths, "reason": reasons,
                                  "time": [int(round(t * 1e6)) for t in times]}, schema=schema)
    return _write_atomic(table, Path(root) / FAILURES_NAME)


def read_campaign(root: str | Path) -> pa.Table:
    """Every recording's rows of the campaign at ``root`` (:func:`write_partition`): ``recording`` a
    string column (also for names that look like numbers), the columns of every partition (a
    recording without a prediction has its ``reconstructed_*`` columns null)."""
    import pyarrow.dataset as ds  # type: ignore[import-untyped]

    folder = Path(root) / "cycles"
    part_schema = pa.schema([pa.field("recording", pa.string())])
    part = ds.partitioning(part_schema, flavor="hive")
    found = ds.dataset(folder, format="parquet", partitioning=part)
    schema = pa.unify_schemas([f.physical_schema for f in found.get_fragments()] + [part_schema])
    return ds.dataset(folder, format="parquet", partitioning=part, schema=schema).to_table()


def trace_schema() -> pa.Schema:
    """The schema of :func:`trace_table` (:data:`TRACE_COLUMNS`, the units, :data:`TABLE_VERSION`)."""
    return pa.schema([_field(name, kind, unit) for name, (kind, unit) in TRACE_COLUMNS.items()],
                     metadata={VERSION_KEY: str(TABLE_VERSION).encode()})


def trace_batches(derived: str | Path, *, recording: str, cycles_per_batch: int = TRACE_BATCH_CYCLES
                  ) -> Iterator[pa.RecordBatch]:
    """:func:`trace_table` as record batches of ``cycles_per_batch`` engine cycles each (schema
    :func:`trace_schema`), so that a writer holds one batch of the long form at a time.

    Raises
    ------
    ValueError
        ``derived`` has no ``/derived/pressure`` (a raw recording, or one processed without pressure),
        raised at once (before the first batch is asked for).
    """
    import numpy as np

    from ..recording import blocks as B
    from ..recording.reader import open_recording
    from .dataset import _indicated, kinematics_on_grid

    rec = open_recording(derived)
    kin: list[B.Kinematics] = []
    pressure: dict[int, B.CylinderPressure] = {}
    metric_rows: dict[int, dict[int, B.CycleMetrics]] = {}
    for _, _, b in rec.iter_messages(["/derived/kinematics", "/derived/pressure", CYCLES_TOPIC]):
        if isinstance(b, B.Kinematics):
            kin.append(b)
        elif isinstance(b, B.CylinderPressure):
            pressure[b.cycle] = b
        elif isinstance(b, CycleMetrics):
            metric_rows.setdefault(b.cycle, {})[b.cylinder] = b
    if not pressure:
        raise ValueError(missing_data(derived, {t.topic for t in rec.topics()}, "cylinder pressures",
                                      "/derived/pressure", prediction=_EXPORT_IT))
    blocks = [pressure[k] for k in sorted(pressure)]
    step = blocks[0].step_deg
    n, n_cyl = blocks[0].pressure_bar.shape
    cylinders = np.array(_indicated((rec.metadata.get("provenance") or {}).get("indicated_cylinders"),
                                    metric_rows, n_cyl), dtype=np.int64)
    grid = kinematics_on_grid(kin, step) if kin else None
    schema = trace_schema()

    def batch(part: list[B.CylinderPressure]) -> pa.RecordBatch:
        theta = np.stack([b.theta0_deg + step * np.arange(n) for b in part])  # (cycles, n)
        omega = np.full(theta.shape, np.nan)
        alpha = np.full(theta.shape, np.nan)
        if grid is not None:
            lo, w, a = grid
            for i, b in enumerate(part):
                idx = int(round(b.theta0_deg / step)) - lo + np.arange(n)
                ok = (idx >= 0) & (idx < w.shape[0])
                omega[i, ok], alpha[i, ok] = w[idx[ok]], a[idx[ok]]

        def per_cylinder(x: np.ndarray) -> np.ndarray:  # (cycles, n) -> the same for every cylinder, flat
            return np.repeat(x[:, None, :], n_cyl, axis=1).ravel()

        columns = [pa.repeat(recording, len(part) * n_cyl * n),
                   np.repeat(np.array([b.cycle for b in part], dtype=np.int64), n * n_cyl),
                   np.tile(np.repeat(cylinders, n), len(part)), per_cylinder(theta),
                   np.stack([b.pressure_bar for b in part]).transpose(0, 2, 1).ravel(),
                   per_cylinder(omega), per_cylinder(alpha)]
        return pa.RecordBatch.from_arrays(columns, schema=schema)

    def batches() -> Iterator[pa.RecordBatch]:
        for i in range(0, len(blocks), max(int(cycles_per_batch), 1)):
            yield batch(blocks[i:i + cycles_per_batch])

    return batches()


def trace_table(derived: str | Path, *, recording: str) -> pa.Table:
    """The angle-domain traces of a processed recording in long form: one row per cycle x indicated
    cylinder x crank angle (:data:`TRACE_COLUMNS`), in cycle, cylinder and angle order.

    ``theta_deg`` is the crank angle of each sample in the convention frame, continuous over the
    recording (``720 cycle + theta``, not restarted per cycle: the per-cycle angle is
    ``theta_deg - 720 cycle``), ``pressure_bar`` the cylinder's
    pegged pressure (``/derived/pressure``), ``omega_rad_s`` and ``alpha_rad_s2`` the crank speed and
    acceleration at that angle (``/derived/kinematics``; the same for every cylinder of a cycle): the
    arrays of :func:`~crankpress.process.dataset.load_cycles` for the cycles it keeps, and also the
    cycles it leaves out (clipped, without kinematics). Where the crank kinematics do not cover a sample
    (an angle-domain import has none at all) they are NaN.

    Raises
    ------
    ValueError
        ``derived`` has no ``/derived/pressure`` (a raw recording, or one processed without pressure).
    """
    return pa.Table.from_batches(list(trace_batches(derived, recording=recording)), schema=trace_schema())


def _write_xlsx(batches: Iterable[pa.RecordBatch], schema: pa.Schema, path: Path, sheet: str, output: Path) -> None:
    """``batches`` as one sheet ``sheet`` of an Excel workbook at ``path``, the temporary file of ``output``
    (openpyxl's write-only mode, a row at a time): a header line of the column names, then the values,
    floats to 16 significant digits (openpyxl's ``%.16g``: within half a unit of the 16th digit, Excel
    shows 15; the Parquet and CSV exports keep every bit), NaN as :data:`XLSX_NAN`, null an empty cell.

    Raises
    ------
    ValueError
        More rows than a sheet holds (:data:`XLSX_MAX_ROWS`): says to write CSV or Parquet.
    """
    try:
        import openpyxl  # type: ignore[import-untyped]
    except ImportError:
        raise ValueError(f"-o {output}: writing .xlsx needs openpyxl: pip install 'crankpress[xlsx]' (or write "
                         "--format csv, which Excel opens)") from None
    wb = openpyxl.Workbook(write_only=True)
    ws = wb.create_sheet(sheet)
    ws.append(schema.names)
    rows = 0
    try:
        for b in batches:
            rows += b.num_rows
            if rows > XLSX_MAX_ROWS:
                raise ValueError(f"-o {output}: more than the {XLSX_MAX_ROWS} rows an Excel sheet holds below its "
                                 "header; write --format csv or parquet (pandas, polars, DuckDB read them whole)")
            columns = [c.to_pylist() for c in b.columns]
            for row in zip(*columns, strict=True):
                ws.append([XLSX_NAN if isinstance(v, float) and math.isnan(v) else v for v in row])
    except BaseException:  # end the sheet's writer and remove its temporary file (openpyxl's own, not ours)
        with contextlib.suppress(Exception):
            ws.close()
        sheet_file = getattr(getattr(ws, "_writer", None), "out", None)
        if isinstance(sheet_file, str):
            with contextlib.suppress(OSError):
                os.remove(sheet_file)
        raise
    wb.save(path)


def write_table(table: pa.Table | Iterable[pa.RecordBatch], path: str | Path, *, fmt: str,
                schema: pa.Schema | None = None, inputs: Iterable[str | Path] = (), overwrite: bool = False,
                sheet: str = "table") -> Path:
    """Write ``table`` (a table, or record batches of ``schema``) as one file of format ``fmt``
    (:data:`TABLE_FORMATS`: Parquet with its schema, units and version; CSV with a header line, NaN
    as ``nan``, a missing value empty; an Excel workbook of one sheet ``sheet``, NaN as ``#N/A``, a
    missing value empty: :func:`_write_xlsx`) at ``path``, a batch at a time, atomically and never over
    an input or, without ``overwrite``, an existing file."""
    from ..recording.output import OutputKind, atomic_output

    if fmt not in TABLE_FORMATS:
        raise ValueError(f"format {fmt!r}: expected one of {', '.join(TABLE_FORMATS)}")
    if isinstance(table, pa.Table):
        schema, batches = table.schema, table.to_batches()
    elif schema is None:
        raise TypeError("write_table: record batches need their schema")
    else:
        batches = table
    what = {"parquet": OutputKind.PARQUET, "csv": OutputKind.CSV, "xlsx": OutputKind.XLSX}[fmt]
    with atomic_output(path, inputs=inputs, overwrite=overwrite, what=what) as tmp:
        if fmt == "xlsx":
            _write_xlsx(batches, schema, Path(tmp), sheet, Path(path))
        elif fmt == "parquet":
            with pq.ParquetWriter(tmp, schema) as writer:
                for b in batches:
                    writer.write_batch(b)
        else:
            import pyarrow.csv as pcsv  # type: ignore[import-untyped]

            with pcsv.CSVWriter(tmp, schema) as writer:
                for b in batches:
                    writer.write_batch(b)
    return Path(path)
