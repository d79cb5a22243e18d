"""The engine description (docs/engine.md) and its file formats: the engine TOML and the
``engine`` section of recording metadata.

:class:`EngineDescription` is what a user says about an engine: the geometry
(:class:`~crankpress.engine.EngineGeometry`) plus the TDC offset (sign convention in
:data:`crankpress.conventions.TDC_OFFSET_CONVENTION`; None = not known), the encoder,
pegging, sensors and operating point, and where it came from (:class:`EngineSource`).
:func:`load_engine` reads it from a TOML file, :meth:`EngineDescription.to_toml` writes one,
:func:`set_tdc_offset_text` sets the offset in a user's file keeping every other line, and
:meth:`EngineDescription.from_metadata` / :meth:`EngineDescription.to_metadata` convert the
``engine`` section of a recording's metadata. This module is the one reader and writer of
those formats.
"""

from __future__ import annotations

import enum
import math
import re
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from crankpress.conventions import CYCLE_DEG
from crankpress.documents import loads_toml
from crankpress.engine import EngineGeometry
from crankpress.plausibility import geometry_problem
from crankpress.wording import plural

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["EngineDescription", "EngineSource", "EngineFileError", "load_engine", "firing_order_to_tdc_deg",
           "DEFAULT_ORIGIN", "PEGGING_METHODS", "index_angle_deg", "corrected_firing_tdc_deg",
           "set_tdc_offset_text", "default_engine_warning"]


class EngineSource(enum.Enum):
    """Where an engine description came from."""

    RECORDING = "recording"  #: the ``engine`` section of a recording's metadata
    MAPPING = "mapping"  #: the ``[engine]`` table of an import mapping
    ENGINE_FILE = "engine file"  #: an ``--engine`` TOML file
    DEFAULT = "built-in default"  #: nothing described the engine


def index_angle_deg(tdc_offset_deg: float | None, cylinder_tdc_offset_deg: Sequence[float] | None) -> float:
    """Where the index edge (or reference tooth) lies in the convention frame, deg:
    ``tdc_offset_deg`` (0 when None) minus the correction of cylinder 1 (0 when None), so
    that 0 deg is the corrected firing TDC of cylinder 1."""
    corr0 = cylinder_tdc_offset_deg[0] if cylinder_tdc_offset_deg is not None else 0.0
    return float((tdc_offset_deg or 0.0) - corr0)


def corrected_firing_tdc_deg(firing_tdc_deg: Sequence[float],
                             cylinder_tdc_offset_deg: Sequence[float] | None) -> tuple[float, ...]:
    """Every cylinder's firing TDC with its correction, relative to the corrected firing TDC
    of cylinder 1, deg (``firing_tdc_deg`` unchanged when the corrections are None)."""
    if cylinder_tdc_offset_deg is None:
        return tuple(float(t) for t in firing_tdc_deg)
    c0 = cylinder_tdc_offset_deg[0]
    return tuple(float(t + c - c0) for t, c in zip(firing_tdc_deg, cylinder_tdc_offset_deg))


#: ``EngineDescription.origin`` of the built-in defaults (no description anywhere).
DEFAULT_ORIGIN = "built-in defaults (no engine description)"
#: Largest per-cylinder TDC correction, deg (larger angles belong in ``firing_tdc_deg``).
MAX_CYLINDER_TDC_OFFSET_DEG = 30.0
#: Values of ``[pegging] method``.
#: ``"absolute"`` (an absolute sensor) and ``"none"`` (a trace pegged already) keep the pressure as recorded.
PEGGING_METHODS = ("auto", "manifold", "polytropic", "fixed", "absolute", "none", "two_point", "exhaust")

_MM_PER_M = 1000.0
_TABLES = ("engine", "encoder", "pegging", "sensors", "operating_point")
_ENGINE_KEYS = ("name", "bore_mm", "stroke_mm", "conrod_mm", "compression_ratio", "cylinders", "firing_order",
                "firing_tdc_deg", "tdc_offset_deg", "cylinder_tdc_offset_deg", "crankcase_pressure_bar")
_ENCODER_KEYS = ("ppr", "teeth", "missing")
_PEGGING_KEYS = ("method", "intake_bdc_bar", "polytropic_n", "exhaust_bar")
_SENSOR_KEYS = ("sensor", "unit", "unit_per_volt", "unit_offset")
_OPERATING_KEYS = ("speed_rpm", "load_nm", "mode")
#: Keys of the ``engine`` section of recording metadata that :meth:`EngineDescription.from_metadata` reads.
METADATA_KEYS = ("bore_m", "stroke_m", "conrod_m", "compression_ratio", "n_cylinders", "firing_tdc_deg",
                 "crankcase_pressure_bar", "tdc_offset_deg", "cylinder_tdc_offset_deg", "name")


class EngineFileError(ValueError):
    """An engine description (file, mapping table or metadata) is invalid; the message names
    the file, the table and the key and says what is valid."""


def _firing_order_comment(firing_tdc_deg: Sequence[float]) -> str:
    """The comment beside ``firing_tdc_deg`` in a written description: the same TDCs as a ``firing_order``
    where the cylinders fire evenly (``[1, 3, 4, 2]`` for ``[0, 540, 180, 360]``), else that only the
    angles can say it."""
    tdc = [float(t) % CYCLE_DEG for t in firing_tdc_deg]
    order = sorted(range(len(tdc)), key=lambda c: tdc[c])
    if all(abs(tdc[c] - CYCLE_DEG * i / len(tdc)) < 1e-9 for i, c in enumerate(order)):
        return f"or firing_order = [{', '.join(str(c + 1) for c in order)}]: position i fires at 720 i / n"
    return "fires unevenly: only the angles say it (a firing_order puts position i at 720 i / n)"


def firing_order_to_tdc_deg(firing_order: Iterable[int]) -> tuple[float, ...]:
    """Firing TDC of each cylinder (cylinder 1 first), deg, from a firing order.

    The cylinder at position ``i`` of the firing order fires at ``720 i / n`` deg; the
    order must start with cylinder 1 (0 deg = its firing TDC).

    Examples
    --------
    >>> firing_order_to_tdc_deg([1, 3, 4, 2])
    (0.0, 540.0, 180.0, 360.0)
    """
    order = [int(c) for c in firing_order]
    n = len(order)
    if sorted(order) != list(range(1, n + 1)):
        raise ValueError(f"firing_order {order} must name every cylinder 1..{n} once")
    if order[0] != 1:
        raise ValueError(f"firing_order {order} must start with cylinder 1 (0 deg is its firing TDC)")
    tdc = [0.0] * n
    for i, c in enumerate(order):
        tdc[c - 1] = CYCLE_DEG * i / n
    return tuple(tdc)


def _number(where: str, key: str, value: Any, *, lo: float | None = None, hi: float | None = None,
            lo_open: bool = True, hi_open: bool = True, integer: bool = False) -> Any:
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(value):
        kind = "a whole number" if integer else "a number"
        raise EngineFileError(f"{where}: {key} = {value!r} must be {kind}")
    bad_lo = lo is not None and (value <= lo if lo_open else value < lo)
    bad_hi = hi is not None and (value >= hi if hi_open else value > hi)
    if bad_lo or bad_hi:
        rng = (f"{'(' if lo_open else '['}{'-inf' if lo is None else lo}, "
               f"{'inf' if hi is None else hi}{')' if hi_open else ']'}")
        raise EngineFileError(f"{where}: {key} = {value!r} must lie in {rng}")
    return int(value) if integer else float(value)


def _check_geometry(where: str, bore_mm: float, stroke_mm: float, conrod_mm: float, compression_ratio: float,
                    suffix: str) -> None:
    """Refuse an implausible geometry (:func:`~crankpress.plausibility.geometry_problem`), naming
    the key (``bore`` + ``suffix``, ..., ``compression_ratio``) before any volume is computed."""
    problem = geometry_problem(bore_mm, stroke_mm, conrod_mm, compression_ratio)
    if problem is not None:
        quantity, why = problem
        key = quantity if quantity == "compression_ratio" else quantity + suffix
        raise EngineFileError(f"{where}: {key}: {why}; correct the value")


def _table(where: str, data: Any, allowed: Sequence[str]) -> dict:
    if not isinstance(data, dict):
        raise EngineFileError(f"{where} must be a table")
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise EngineFileError(f"{where}: unknown key(s) {', '.join(unknown)}; use one of: {', '.join(allowed)}")
    return data


def _number_list(where: str, key: str, value: Any, n: int) -> list:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise EngineFileError(f"{where}: {key} = {value!r} must be a list of {n} numbers (one per cylinder)")
    return [_number(where, f"{key}[{i}]", v) for i, v in enumerate(value)]


@dataclass(frozen=True)
class EngineDescription:
    """What a user says about an engine (docs/engine.md).

    Parameters
    ----------
    geometry : EngineGeometry
        Bore, stroke, con-rod, compression ratio, cylinders and their nominal firing TDCs.
    tdc_offset_deg : float or None
        The 1 ppr index edge (encoder) or the reference tooth (wheel) lies this many crank
        deg after the firing TDC of cylinder 1 (:data:`crankpress.conventions.TDC_OFFSET_CONVENTION`);
        None = not known (the encoder path takes 0, the tooth path stays in the wheel frame).
    cylinder_tdc_offset_deg : tuple of float
        Per-cylinder correction of its firing TDC, deg: cylinder ``c`` fires at
        ``firing_tdc_deg[c] + cylinder_tdc_offset_deg[c]`` (zeros when not given).
    crankcase_pressure_bar : float
        Crankcase pressure, bar absolute.
    encoder : dict
        ``{"ppr": N}`` or ``{"teeth": N, "missing": M}``.
    pegging : dict
        ``{"method": ..., "intake_bdc_bar": ...}`` as given (kept for the pressure stage).
    sensors : dict
        Per channel: ``{"sensor": ..., "unit": ..., "unit_per_volt": ..., "unit_offset": ...}``.
    operating_point : dict
        ``speed_rpm``, ``load_nm``, ``mode`` when the recording does not know them.
    name : str
    origin : str
        Where the description came from, for messages (a file name, a mapping, a recording).
    source : EngineSource
        Which kind of place that is (not compared: two equal engines from different places
        are equal). One source for every value: a recording's engine is resolved all or
        nothing (an ``--engine`` file, else the recording's ``engine`` section, which an
        import mapping's ``[engine]`` table became, else the built-in defaults), never merged
        key by key from several places. The keys a file or section leaves out are the format's
        defaults (those of ``crankpress engine-config``), except ``tdc_offset_deg``, which is
        then not known.
    """

    geometry: EngineGeometry = field(default_factory=EngineGeometry)
    tdc_offset_deg: float | None = None
    cylinder_tdc_offset_deg: tuple | None = None
    crankcase_pressure_bar: float = 1.0
    encoder: dict = field(default_factory=lambda: {"ppr": 360})
    pegging: dict = field(default_factory=lambda: {"method": "auto"})
    sensors: dict = field(default_factory=dict)
    operating_point: dict = field(default_factory=dict)
    name: str = "default"
    origin: str = DEFAULT_ORIGIN
    source: EngineSource = field(default=EngineSource.DEFAULT, compare=False)
    #: Whether the description states its ``[encoder]`` (a file's table; else the default ``ppr = 360``).
    encoder_stated: bool = field(default=False, compare=False)

    def __post_init__(self) -> None:
        n = self.geometry.n_cylinders
        corr = self.cylinder_tdc_offset_deg
        corr = (0.0,) * n if corr is None else tuple(float(v) for v in corr)
        if len(corr) != n:
            raise EngineFileError(f"{self.origin}: cylinder_tdc_offset_deg has {len(corr)} entries, "
                                  f"the engine has {n} cylinders")
        object.__setattr__(self, "cylinder_tdc_offset_deg", corr)

    # ---- derived -------------------------------------------------------------------------
    @property
    def is_default(self) -> bool:
        """True for the built-in defaults (nothing described the engine)."""
        return self.source is EngineSource.DEFAULT

    @property
    def index_angle_deg(self) -> float:
        """Where the index edge lies in the convention frame, deg (:func:`index_angle_deg`)."""
        return index_angle_deg(self.tdc_offset_deg, self.cylinder_tdc_offset_deg)

    def corrected_geometry(self) -> EngineGeometry:
        """The geometry with every firing TDC corrected (``firing_tdc_deg[c] +
        cylinder_tdc_offset_deg[c]``), relative to the corrected firing TDC of cylinder 1."""
        tdc = corrected_firing_tdc_deg(self.geometry.firing_tdc_deg, self.cylinder_tdc_offset_deg)
        return EngineGeometry(self.geometry.bore_m, self.geometry.stroke_m, self.geometry.conrod_m,
                              self.geometry.compression_ratio, self.geometry.n_cylinders, tdc)

    def summary(self) -> str:
        """One line: ``79.0 x 76.5 mm, conrod 135.0 mm, 3 cylinders, CR 10, TDC offset 0 deg``
        (``TDC offset not known`` when it is None)."""
        g = self.geometry
        offset = "not known" if self.tdc_offset_deg is None else f"{self.tdc_offset_deg:g} deg"
        return (f"{g.bore_m * _MM_PER_M:.1f} x {g.stroke_m * _MM_PER_M:.1f} mm, "
                f"conrod {g.conrod_m * _MM_PER_M:.1f} mm, {plural(g.n_cylinders, 'cylinder')}, "
                f"CR {g.compression_ratio:g}, TDC offset {offset}")

    # ---- metadata ------------------------------------------------------------------------
    def to_metadata(self, *, with_source: bool = False) -> dict:
        """The engine as plain data (SI units, deg; ``tdc_offset_deg`` only when known): what
        the engine is, e.g. a model's validity range, equal for equal engines. With
        ``with_source``, the ``engine`` section of a recording's metadata: also ``source``,
        the :class:`EngineSource` value, which :meth:`from_metadata` reads back, ``pegging``
        when it is not ``auto`` (how the recorded pressure is to be pegged travels with it: an
        absolute sensor, a trace pegged already; not part of what the engine is) and ``sensors``
        when it states channel scalings (an import or a recording made with ``--engine`` keeps
        them, so that ``process`` without ``--engine`` scales the channels as with it)."""
        md = self.geometry.to_dict()
        md.update(crankcase_pressure_bar=self.crankcase_pressure_bar)
        if self.tdc_offset_deg is not None:
            md["tdc_offset_deg"] = self.tdc_offset_deg
        md.update(cylinder_tdc_offset_deg=list(self.cylinder_tdc_offset_deg or ()), name=self.name)
        if with_source:
            md["source"] = self.source.value
            if self.pegging.get("method", "auto") != "auto":
                md["pegging"] = dict(self.pegging)
            if self.sensors:  # the channel scalings stated with it travel with it too (``process`` applies them)
                md["sensors"] = {ch: dict(t) for ch, t in self.sensors.items()}
        return md

    @classmethod
    def from_metadata(cls, engine: dict, origin: str = "the recording's metadata",
                      source: EngineSource | None = None) -> EngineDescription:
        """From the ``engine`` section of recording metadata; missing keys take the defaults
        (``tdc_offset_deg`` None), others (e.g. ``displacement_m3``) are ignored. ``source``:
        where it came from (default: the section's ``source`` key, else
        :attr:`EngineSource.RECORDING`)."""
        where = f"{origin}: engine"
        if not isinstance(engine, dict):
            raise EngineFileError(f"{where} must be a table, got {type(engine).__name__}")
        d = EngineGeometry()
        n = _number(where, "n_cylinders", engine.get("n_cylinders", d.n_cylinders), lo=1, hi=24,
                    lo_open=False, hi_open=False, integer=True)
        tdc = engine.get("firing_tdc_deg", d.firing_tdc_deg if n == d.n_cylinders else None)
        if tdc is None:
            tdc = tuple(CYCLE_DEG * i / n for i in range(n))
        tdc = tuple(_number_list(where, "firing_tdc_deg", tdc, n))
        lengths = {k: _number(where, k, engine.get(k, getattr(d, k)), lo=0.0)
                   for k in ("bore_m", "stroke_m", "conrod_m", "compression_ratio")}
        _check_geometry(where, lengths["bore_m"] * _MM_PER_M, lengths["stroke_m"] * _MM_PER_M,
                        lengths["conrod_m"] * _MM_PER_M, lengths["compression_ratio"], "_m")
        try:
            geo = EngineGeometry(**lengths, n_cylinders=n, firing_tdc_deg=tdc)
        except ValueError as exc:
            raise EngineFileError(f"{where}: {exc}") from None
        corr = engine.get("cylinder_tdc_offset_deg")
        offset = engine.get("tdc_offset_deg")
        if source is None:
            try:
                source = EngineSource(engine.get("source", EngineSource.RECORDING.value))
            except ValueError:
                raise EngineFileError(f"{where}: source = {engine.get('source')!r}; valid: "
                                      f"{', '.join(s.value for s in EngineSource)}") from None
        pegging = _pegging(f"{where}.pegging", engine.get("pegging", {"method": "auto"}))
        sensors = _sensors(f"{where} [sensors]", engine.get("sensors", {}))
        return cls(geo, None if offset is None else _number(where, "tdc_offset_deg", offset, lo=-360.0, hi=360.0),
                   None if corr is None else tuple(_number_list(where, "cylinder_tdc_offset_deg", corr, n)),
                   _number(where, "crankcase_pressure_bar", engine.get("crankcase_pressure_bar", 1.0), lo=0.0),
                   pegging=pegging, sensors=sensors, name=str(engine.get("name", "default")), origin=origin,
                   source=source)

    # ---- files ---------------------------------------------------------------------------
    @classmethod
    def from_tables(cls, data: dict, origin: str, source: EngineSource = EngineSource.ENGINE_FILE
                    ) -> EngineDescription:
        """From the tables of an engine file or an import mapping (``engine``, ``encoder``,
        ``pegging``, ``sensors``, ``operating_point``; each optional). ``origin`` names the
        file in every error; ``source`` says which kind of file it is."""
        unknown = sorted(set(data) - set(_TABLES))
        if unknown:
            raise EngineFileError(f"{origin}: unknown table(s) {', '.join(unknown)}; valid: {', '.join(_TABLES)}")
        d = EngineGeometry()
        eng = _table(f"{origin}: [engine]", data.get("engine", {}), _ENGINE_KEYS)
        w = f"{origin}: [engine]"
        mm = {k: _number(w, k, eng.get(k, getattr(d, k[:-3] + "_m") * _MM_PER_M), lo=0.0)
              for k in ("bore_mm", "stroke_mm", "conrod_mm")}
        cr = _number(w, "compression_ratio", eng.get("compression_ratio", d.compression_ratio), lo=1.0)
        n = _number(w, "cylinders", eng.get("cylinders", d.n_cylinders), lo=1, hi=24, lo_open=False,
                    hi_open=False, integer=True)
        tdc = None
        if "firing_order" in eng:
            order = eng["firing_order"]
            if not isinstance(order, list) or len(order) != n or not all(
                    isinstance(c, int) and not isinstance(c, bool) for c in order):
                raise EngineFileError(f"{w}: firing_order = {order!r} must list the {n} cylinder numbers "
                                      f"1..{n} in firing order; give them all (e.g. {list(range(1, n + 1))}), "
                                      "or correct cylinders")
            try:
                tdc = firing_order_to_tdc_deg(order)
            except ValueError as exc:
                raise EngineFileError(f"{w}: {exc}") from None
        if "firing_tdc_deg" in eng:
            given = tuple(_number_list(w, "firing_tdc_deg", eng["firing_tdc_deg"], n))
            if given[0] != 0.0 or not all(0.0 <= t < CYCLE_DEG for t in given) or len(set(given)) != n:
                raise EngineFileError(f"{w}: firing_tdc_deg = {list(given)} must start with 0 (cylinder 1) and "
                                      f"hold {n} different angles in [0, 720) deg")
            import numpy as np  # here: the engine file's reader is imported by every --help

            if tdc is not None and not np.allclose(given, tdc, rtol=0.0, atol=1e-9):
                raise EngineFileError(f"{w}: firing_order {eng['firing_order']} gives firing_tdc_deg "
                                      f"{list(tdc)}, but firing_tdc_deg = {list(given)}; give one of the two")
            tdc = given
        if tdc is None:
            tdc = d.firing_tdc_deg if n == d.n_cylinders else tuple(CYCLE_DEG * i / n for i in range(n))
        if not 0.0 < mm["stroke_mm"] / 2.0 < mm["conrod_mm"]:
            raise EngineFileError(f"{w}: conrod_mm = {mm['conrod_mm']} must be longer than half the stroke "
                                  f"(stroke_mm / 2 = {mm['stroke_mm'] / 2})")
        _check_geometry(w, mm["bore_mm"], mm["stroke_mm"], mm["conrod_mm"], cr, "_mm")
        geo = EngineGeometry(mm["bore_mm"] / _MM_PER_M, mm["stroke_mm"] / _MM_PER_M, mm["conrod_mm"] / _MM_PER_M,
                             cr, n, tuple(float(t) for t in tdc))
        offset = (None if "tdc_offset_deg" not in eng else
                  _number(w, "tdc_offset_deg", eng["tdc_offset_deg"], lo=-360.0, hi=360.0))
        corr = None
        if "cylinder_tdc_offset_deg" in eng:
            corr = tuple(_number_list(w, "cylinder_tdc_offset_deg", eng["cylinder_tdc_offset_deg"], n))
            m = MAX_CYLINDER_TDC_OFFSET_DEG
            for i, v in enumerate(corr):
                _number(w, f"cylinder_tdc_offset_deg[{i}]", v, lo=-m, hi=m, lo_open=False, hi_open=False)
        crankcase = _number(w, "crankcase_pressure_bar", eng.get("crankcase_pressure_bar", 1.0), lo=0.0)
        name = eng.get("name", "default")
        if not isinstance(name, str):
            raise EngineFileError(f"{w}: name = {name!r} must be a string")
        encoder = _encoder(f"{origin}: [encoder]", data.get("encoder", {"ppr": 360}))
        pegging = _pegging(f"{origin}: [pegging]", data.get("pegging", {"method": "auto"}))
        sensors = _sensors(f"{origin}: [sensors]", data.get("sensors", {}))
        op = _operating_point(f"{origin}: [operating_point]", data.get("operating_point", {}))
        return cls(geo, offset, corr, crankcase, encoder, pegging, sensors, op, name, origin, source,
                   encoder_stated="encoder" in data)

    def to_toml(self) -> str:
        """The description as a commented TOML file (what ``crankpress engine-config`` writes)."""
        g = self.geometry
        tdc = ", ".join(repr(float(t)) for t in g.firing_tdc_deg)
        corr = ", ".join(repr(float(t)) for t in self.cylinder_tdc_offset_deg or ())
        lines = [
            "# crankpress engine description (docs/engine.md). Lengths in mm, angles in crank deg.",
            "[engine]",
            f"name = {_toml_str(self.name)}",
            f"bore_mm = {_mm(g.bore_m)}",
            f"stroke_mm = {_mm(g.stroke_m)}",
            f"conrod_mm = {_mm(g.conrod_m)}           # between pin centres",
            f"compression_ratio = {g.compression_ratio!r}      # geometric, (V_s + V_c) / V_c",
            f"cylinders = {g.n_cylinders}",
            f"firing_tdc_deg = [{tdc}]   # {_firing_order_comment(g.firing_tdc_deg)}",
            (f"tdc_offset_deg = {float(self.tdc_offset_deg)!r}" if self.tdc_offset_deg is not None else
             "# tdc_offset_deg = 0.0") + "               # the 1 ppr index edge (encoder) or the "
            "reference tooth (wheel)",
            "                                   # lies this many crank deg AFTER the firing TDC of cylinder 1",
            "                                   # (crankpress tdc MOTORED.mcap measures it)",
            f"cylinder_tdc_offset_deg = [{corr}]   # per cylinder: its firing TDC lies this much later",
            f"crankcase_pressure_bar = {float(self.crankcase_pressure_bar)!r}       # absolute",
            "",
            "[encoder]                          # ppr = N (1 ppr index + N ppr track), or teeth = 60 and missing = 2",
            *(f"{k} = {v}" for k, v in self.encoder.items()),
            "",
            "[pegging]                          # auto: manifold if recorded, else polytropic",
            *(f"{k} = {_toml_value(v)}" for k, v in self.pegging.items()),
            "# intake_bdc_bar = 1.0             # the pressure at intake BDC for method = \"fixed\", bar absolute",
            "",
            "# [sensors.p_cyl1]                 # optional, per channel:",
            "# sensor = \"Kistler 6125C\"",
            "# unit_per_volt = 20.0             # bar per volt of the charge amplifier",
        ]
        for ch, t in self.sensors.items():
            lines += ["", f"[sensors.{ch}]", *(f"{k} = {_toml_value(v)}" for k, v in t.items())]
        lines += ["", "[operating_point]                  # when the recording does not know it"]
        if self.operating_point:
            lines += [f"{k} = {_toml_value(v)}" for k, v in self.operating_point.items()]
        else:
            lines += ["# speed_rpm = 1200.0", "# load_nm = 15.0"]
        return "\n".join(lines) + "\n"


def _mm(length_m: float) -> str:
    """A length in m as mm for the file, exact enough to read back the same float."""
    mm = length_m * _MM_PER_M
    for digits in range(6, 18):
        text = f"{mm:.{digits}g}"
        if float(text) / _MM_PER_M == length_m:
            return text if any(ch in text for ch in ".e") else text + ".0"
    return repr(mm)


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_value(v: object) -> str:
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _encoder(where: str, t: Any) -> dict:
    t = _table(where, t, _ENCODER_KEYS)
    if "ppr" in t and ("teeth" in t or "missing" in t):
        raise EngineFileError(f"{where}: give ppr (an encoder) or teeth and missing (a tooth wheel), not both")
    if "ppr" in t:
        return {"ppr": _number(where, "ppr", t["ppr"], lo=2, hi=100000, lo_open=False, integer=True)}
    if "teeth" not in t:
        raise EngineFileError(f"{where}: needs ppr = N (an encoder) or teeth = N and missing = M (a tooth wheel)")
    teeth = _number(where, "teeth", t["teeth"], lo=3, hi=1000, lo_open=False, integer=True)
    missing = _number(where, "missing", t.get("missing", 0), lo=0, hi=teeth - 2, lo_open=False,
                      hi_open=False, integer=True)
    return {"teeth": teeth, "missing": missing}


def _pegging(where: str, t: Any) -> dict:
    t = dict(_table(where, t, _PEGGING_KEYS))
    method = t.get("method", "auto")
    if method not in PEGGING_METHODS:
        raise EngineFileError(f"{where}: method = {method!r}; valid: {', '.join(PEGGING_METHODS)}")
    t["method"] = method
    if "intake_bdc_bar" in t:
        t["intake_bdc_bar"] = _number(where, "intake_bdc_bar", t["intake_bdc_bar"], lo=0.0)
    elif method == "fixed":
        raise EngineFileError(f"{where}: method = \"fixed\" needs intake_bdc_bar (bar absolute)")
    if "exhaust_bar" in t:
        t["exhaust_bar"] = _number(where, "exhaust_bar", t["exhaust_bar"], lo=0.0)
    if "polytropic_n" in t:
        t["polytropic_n"] = _number(where, "polytropic_n", t["polytropic_n"], lo=1.0, hi=2.0)
    return t


def _sensors(where: str, t: Any) -> dict:
    t = _table(where, t, tuple(t) if isinstance(t, dict) else ())
    out = {}
    for ch, st in t.items():
        w = f"{where[:-1]}.{ch}]"
        st = dict(_table(w, st, _SENSOR_KEYS))
        for k in ("sensor", "unit"):
            if k in st and not isinstance(st[k], str):
                raise EngineFileError(f"{w}: {k} = {st[k]!r} must be a string")
        for k in ("unit_per_volt", "unit_offset"):
            if k in st:
                st[k] = _number(w, k, st[k])
        out[ch] = st
    return out


def _operating_point(where: str, t: Any) -> dict:
    t = dict(_table(where, t, _OPERATING_KEYS))
    if "speed_rpm" in t:
        t["speed_rpm"] = _number(where, "speed_rpm", t["speed_rpm"], lo=0.0)
    if "load_nm" in t:
        t["load_nm"] = _number(where, "load_nm", t["load_nm"])
    if "mode" in t and not isinstance(t["mode"], str):
        raise EngineFileError(f"{where}: mode = {t['mode']!r} must be a string, e.g. \"test_point\"")
    return t


def load_engine(path: str | Path) -> EngineDescription:
    """Read and validate an engine description (TOML, docs/engine.md).

    Raises
    ------
    EngineFileError
        Unreadable or not TOML, an unknown table or key, or a value out of range; the
        message names the file, table and key and says what is valid.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise EngineFileError(f"engine description {path}: {exc}") from None
    try:
        data = loads_toml(text)
    except tomllib.TOMLDecodeError as exc:
        raise EngineFileError(f"engine description {path}: not valid TOML: {exc}; fix the TOML, or start from "
                              "`crankpress engine-config -o FILE`") from None
    return EngineDescription.from_tables(data, str(path))


_OFFSET_LINE = re.compile(r"^(\s*tdc_offset_deg\s*=\s*)([^#\n]*?)(\s*(#.*)?)$")
_TABLE_LINE = re.compile(r"^\s*\[")


def set_tdc_offset_text(text: str, offset_deg: float) -> str:
    """``text`` of an engine description with ``[engine] tdc_offset_deg`` set to ``offset_deg``
    (3 decimals); every other line unchanged (a user's keys and comments survive).

    The value of an existing ``tdc_offset_deg`` line of the ``[engine]`` table is replaced
    (its comment kept); otherwise the line is added right after the ``[engine]`` header, or
    an ``[engine]`` table is appended. The result is read back and checked.

    Raises
    ------
    EngineFileError
        The result does not hold the offset (e.g. ``text`` is not TOML).
    """
    value = f"{offset_deg:.3f}"
    lines = text.splitlines(keepends=True)
    in_engine, header, out = False, None, None
    for i, line in enumerate(lines):
        stripped = line.strip()
        if _TABLE_LINE.match(line):
            in_engine = stripped.split("#")[0].strip() == "[engine]"
            if in_engine:
                header = i
            continue
        m = _OFFSET_LINE.match(line.rstrip("\r\n")) if in_engine else None
        if m:
            end = line[len(line.rstrip("\r\n")):]
            lines[i] = f"{m.group(1)}{value}{m.group(3) or ''}{end}"
            out = "".join(lines)
            break
    if out is None:
        new = (f"tdc_offset_deg = {value}    # the index edge (tooth 0 of a wheel) lies this many crank deg after "
               "the firing TDC of cylinder 1 (crankpress tdc)\n")
        if header is not None:
            lines.insert(header + 1, new)
            out = "".join(lines)
        else:
            sep = "" if not text or text.endswith("\n") else "\n"
            out = text + sep + ("\n" if text else "") + "[engine]\n" + new
    try:
        written = tomllib.loads(out)["engine"]["tdc_offset_deg"]
    except (tomllib.TOMLDecodeError, KeyError, TypeError) as exc:
        raise EngineFileError(f"the offset could not be written into the engine description: {exc}") from None
    if written != float(value):
        raise EngineFileError("the offset could not be written into the engine description")
    return out


def default_engine_warning(desc: EngineDescription) -> str:
    """The warning when no engine description is known: the defaults used and how to give one."""
    return (f"warning: no engine description: using the built-in {desc.summary()}; "
            "pass --engine ENGINE.toml (crankpress engine-config writes one)")
