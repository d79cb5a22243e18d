"""Mapping files (TOML) for importing foreign recordings, and the shared block builder.

A mapping names, for each crankpress role, where the data sits in the foreign file and
how to read it. Example (TDMS; a CSV mapping uses ``column = "..."`` instead of
``group``/``channel``; full reference in docs/importing.md)::

    [counters]
    trigger_ticks = 123456         # counter value at the start trigger (t = 0 of the ADC);
                                   # default: channel property, else the first 1 ppr edge
    [counters.rev]                 # 1 ppr train; counters.deg = the 360 ppr train; counters.crank =
                                   # a tooth wheel's edges (+ the wheel keys of [edges.crank])
    group = "Encoder"
    channel = "rev ticks"
    kind = "edge_timestamp"        # or "period" (then first_edge_ticks = ticks from the
                                   # trigger to the edge that opens the first period)
    timebase_hz = 80e6             # default: channel property "timebase_hz"

    [analog]
    sample_rate_hz = 100e3         # default: 1 / wf_increment of the first channel

    [analog.channels.p_cyl1]       # roles: p_cyl<N>, p_man, cam
    group = "ADC"
    channel = "Cylinder 1"
    unit = "bar"
    volts_per_code = 0.001220703125
    unit_per_volt = 15.0           # every scaling defaults to the channel property of
                                   # the same name, then to 1 (gains) / 0 (offsets)

    [sampled.crank]                # a sampled tooth-wheel pickup -> /raw/teeth/crank
    group = "ADC"
    channel = "Hall"
    kind = "teeth"                 # or "encoder" with name rev/deg -> /raw/encoder/<name>
    low = -0.5                     # omit low/high: thresholds from the running amplitude
    high = 0.5
    teeth = 60                     # omit teeth/missing: detected from the edge periods
    missing = 2                    # or wheel = "36-2-1" (a pattern), or tooth_angles_deg = [...]
    glitch_us = 10.0               # narrower pulses and double edges are dropped, counted

    [sampled.cam]                  # a cam signal (half-moon or one tooth) -> /raw/encoder/cam
    group = "ADC"                  # (edge lists: [edges.cam], the same keys)
    channel = "Cam"
    edge_deg = 100.0               # its edge lies 100 deg after the firing TDC of cylinder 1
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..documents import loads_toml
from ..engine_description import EngineDescription, EngineFileError, EngineSource
from ..number_format import number
from ..plausibility import (
    EXACT_RATE_TOLERANCE,
    RATE_TOLERANCE,
    PlausibilityError,
    PressureSpan,
    median_speed_rpm,
    named_unit_problem,
    pressure_unit_bar,
    rate_problem,
    span_problem,
    speed_problem,
)
from ..recording.blocks import AnalogBlock, AnalogChannel, CounterBlock, CounterKind, Marker, ToothBlock
from ..recording.info import RecordingKind
from ..wheel import Wheel, WheelError
from .sources import Option, Source, SourceError

#: ``read(where, table) -> (values, properties, sample_rate_hz or None)`` of one mapped channel
#: (``where`` is its place in the mapping, e.g. ``"counters.deg"``); see :func:`build_blocks`.
ChannelReader = Callable[[str, dict], tuple[np.ndarray, dict, "float | None"]]

#: The property a :data:`ChannelReader` sets to the time of a sampled channel's first sample, s,
#: when the file says it (a TDMS channel's ``wf_start_offset``): :func:`build_blocks` puts the
#: analogue channels' common start at t = 0 and a sampled signal's edges at their own start from it.
START_S = "crankpress_start_s"

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["ImportMap", "MappedFileSource", "load_map", "check_keys", "mapping_engine", "build_blocks",
           "place_counters", "counters_metadata", "check_pressure_samples", "add_pressure_samples",
           "check_speed", "check_rate", "check_spans",
           "sampled_encoder_metadata", "analog_column", "scaling_source", "ANALOG_ROLES", "CSV_KEYS",
           "glitch_us_of", "cam_metadata", "sampled_cam_metadata", "EDGE_LIST_ADVICE", "SAMPLED_ADVICE",
           "COUNTER_ADVICE", "mapped_sensors_metadata", "UNIFORM_STEP_TOL", "TIME_UNITS", "WheelTeeth", "wheel_teeth",
           "edge_windows", "COUNTER_ROLES"]

#: Tables of an engine description a mapping may hold (docs/engine.md).
ENGINE_SECTIONS = ("engine", "pegging", "operating_point")
#: Allowed analogue roles (p_cyl<N> for any N >= 1).
ANALOG_ROLES = re.compile(r"^(p_cyl[1-9][0-9]*|p_man|cam)$")
_SCALE_KEYS = {"volts_per_code": 1.0, "volts_offset": 0.0, "unit_per_volt": 1.0, "unit_offset": 0.0}
_WHERE_KEYS = {"group", "channel", "column"}
_COUNTER_KEYS = _WHERE_KEYS | {"kind", "timebase_hz", "bits", "first_edge_ticks", "glitch_us"}
#: Keys of ``[counters.crank]``: a crank tooth wheel latched by a counter, with the wheel keys of an edge list.
_CRANK_COUNTER_KEYS = _COUNTER_KEYS | {"teeth", "missing", "wheel", "tooth_angles_deg"}
#: The counter roles: the encoder's 1 ppr and 360 ppr trains, and a crank tooth wheel.
COUNTER_ROLES = ("rev", "deg", "crank")
_ANALOG_KEYS = _WHERE_KEYS | set(_SCALE_KEYS) | {"unit", "sensor", "quantise_step", "values"}
#: Keys of the mapping's file-level ``[csv]`` table (text and CSV exports, docs/importing.md).
CSV_KEYS = {"delimiter", "columns", "time_column", "time_unit", "decimal", "skip_rows", "sample_rate_hz",
            "chunk_bytes"}
#: The layout keys an edge list in a file of its own (``[edges.<name>] file``) may give for that file,
#: in place of ``[csv]``'s: a logic analyser's export beside a scope's of another locale or header.
EDGE_FILE_KEYS = ("delimiter", "decimal", "skip_rows", "columns", "time_column")
_EDGE_KEYS = {"column", "file", "kind", "teeth", "missing", "wheel", "tooth_angles_deg", "timer_hz", "falling",
              "glitch_us", "edge_deg", *EDGE_FILE_KEYS}
_SAMPLED_KEYS = _WHERE_KEYS | {"kind", "low", "high", "level", "falling", "teeth", "missing", "wheel",
                               "tooth_angles_deg",
                               "sample_rate_hz", "timer_hz", "auto_level", "auto_hysteresis", "auto_window_s",
                               "merge_split_teeth", "glitch_us", "edge_deg"}
#: What to check when a wheel of a sampled signal or of an edge list does not fit its data.
SAMPLED_ADVICE = "check the thresholds (low/high, or auto_level/auto_hysteresis), falling and glitch_us"
EDGE_LIST_ADVICE = "check falling (the other edge may give the clean gap) and glitch_us"
COUNTER_ADVICE = "check that the channel is this wheel's counter, its kind, timebase_hz and glitch_us"
_AUTO_KEYS = ("auto_level", "auto_hysteresis", "auto_window_s")
#: Largest departure of a step of a file's time axis (a CSV time column, an MDF time master)
#: from its usual step, as a fraction of it: within it the samples are uniform.
UNIFORM_STEP_TOL = 0.01
#: Units of a time axis (``[csv] time_unit``, the unit of an MDF time master) -> seconds.
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


@dataclass
class ImportMap:
    """A parsed mapping file: role -> table of settings."""

    counters: dict = field(default_factory=dict)
    analog: dict = field(default_factory=dict)
    analog_channels: dict = field(default_factory=dict)
    sampled: dict = field(default_factory=dict)
    edges: dict = field(default_factory=dict)
    csv: dict = field(default_factory=dict)
    text: str = ""
    counter_trigger_ticks: int | None = None  # [counters] trigger_ticks
    #: The ``[engine]`` (+ ``[operating_point]``) tables as an engine description, None if absent.
    engine: EngineDescription | None = None
    #: The mapping file it was read from (None: built in code).
    path: Path | None = None

    def named_file(self, where: str, value: str, base: Path, *, allow_outside: bool = False) -> Path:
        """The file ``[where] file = value`` names: a relative name beside the data file (in
        ``base``, its folder). It must lie inside ``base`` or the mapping's own folder (links
        resolved), so that a mapping cannot make an import read ``/etc/passwd`` or ``../../x``;
        ``allow_outside`` (the user's ``--allow-outside-paths``) lifts that. The file is declared
        read (:func:`~crankpress.recording.output.declare_input`): no output may replace it."""
        from ..recording.output import declare_input

        p = Path(value)
        p = p if p.is_absolute() else base / p
        if not allow_outside:
            real = p.resolve()
            folders = [base.resolve()] + ([self.path.resolve().parent] if self.path is not None else [])
            if not any(real.is_relative_to(f) for f in folders):
                inside = " or ".join(str(f) for f in dict.fromkeys(folders))
                raise SourceError(f"mapping {self.path or ''}: [{where}] file = {value!r} is {real}, outside "
                                  f"{inside} (the data file's and the mapping's folders); move the file there, "
                                  "or pass --allow-outside-paths to read it where it is")
        declare_input(p)
        return p

    def entries(self) -> Iterator[tuple[str, dict]]:
        """``(where-in-mapping, table)`` of every mapped source channel."""
        for role, t in self.counters.items():
            yield f"counters.{role}", t
        for role, t in self.analog_channels.items():
            yield f"analog.channels.{role}", t
        for name, t in self.sampled.items():
            yield f"sampled.{name}", t
        for name, t in self.edges.items():
            yield f"edges.{name}", t


class MappedFileSource(Source):
    """Base of the file sources read through a mapping file (TDMS, CSV): their shared options."""

    options: tuple[Option, ...] = (
        Option("--map", Path, "mapping file (TOML) from the file's channels to roles (docs/importing.md)",
               dest="mapping"),
        Option("--block-s", number(float, at_least=1e-3, at_most=10.0, unit="s"), "data per block, s (default 0.1)",
               0.1),
    )
    #: The tooth wheels of the test beds these files come from (sampled pickups and their edge
    #: lists alike) have an unreliable edge at the tooth before the gap.
    skip_tooth_beside_gap = True
    #: The mapping, loaded by the subclass.
    map: ImportMap

    def recording_kind(self) -> RecordingKind | None:
        """A sampled tooth-wheel pickup (``[sampled.*]`` of kind teeth), an edge list of a tooth
        wheel (``[edges.*]`` of kind teeth) or its counter (``[counters.crank]``), else an encoder
        (its counters or sampled / edge tracks); None without a crank signal."""
        tables = [t for t in (*self.map.sampled.values(), *self.map.edges.values()) if t.get("kind") != "cam"]
        if any(t.get("kind", "teeth") == "teeth" for t in self.map.sampled.values()):
            return RecordingKind.SAMPLED_WHEEL
        if any(t.get("kind", "teeth") == "teeth" for t in self.map.edges.values()) or "crank" in self.map.counters:
            return RecordingKind.TOOTH_WHEEL
        return RecordingKind.ENCODER if self.map.counters or tables else None

    def notes(self) -> list[str]:
        """What the import decided or found on the way (glitches dropped from sampled signals,
        known once the blocks are made), one line each; printed by ``import``."""
        return list(getattr(self, "_sampled_notes", []))

    @classmethod
    def from_options(cls, path: str | Path, *, mapping: str | Path | None = None,
                     block_s: float = 0.1, **options: Any) -> MappedFileSource:
        """The source of ``path``; ``mapping`` (``--map``) is required; ``options`` are a
        subclass's own (declared in its ``options``), handed to its ``__init__``."""
        if mapping is None:
            from .can_import import PYTHON_CAN_CSV_HEADER

            suffix = Path(path).suffix.lower()
            can_log = (f" (a CAN log written by python-can, its first line {PYTHON_CAN_CSV_HEADER!r}, is read "
                       "without one)") if suffix == ".csv" else ""
            raise SourceError(f"{path}: importing {suffix} needs a mapping of its columns and channels{can_log}; "
                              "pass --map MAP.toml (docs/importing.md)")
        if not (isinstance(block_s, (int, float)) and math.isfinite(block_s) and block_s > 0):
            raise SourceError(f"--block-s must be > 0 s (got {block_s}); e.g. 0.1 for 100 ms blocks")
        return cls(path, mapping, block_s=block_s, **options)  # type: ignore[call-arg]  # the subclasses' __init__


def check_keys(where: str, table: object, allowed: set) -> dict:
    """``table`` (a mapping's ``[where]``) when it is a table of only ``allowed`` keys whose names
    and places are strings; else a :class:`SourceError` naming the table and the key."""
    if not isinstance(table, dict):
        raise SourceError(f"mapping: [{where}] must be a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise SourceError(f"mapping: unknown key(s) {', '.join(unknown)} in [{where}]; "
                          f"use one of: {', '.join(sorted(allowed))}")
    for key in ("group", "channel", "column", "file", "unit", "sensor", "kind"):
        if key in table and not isinstance(table[key], str):
            raise SourceError(f"mapping: [{where}] {key} = {table[key]!r} must be a string "
                              f"; put it in quotes ({key} = \"...\")")
    return table


def mapping_engine(data: dict, path: str | Path) -> EngineDescription | None:
    """The engine description a mapping holds in its :data:`ENGINE_SECTIONS` tables (None when
    it has none); an error in them is a :class:`SourceError` naming the mapping."""
    if not any(k in data for k in ENGINE_SECTIONS):
        return None
    try:
        return EngineDescription.from_tables({k: data[k] for k in ENGINE_SECTIONS if k in data},
                                             f"mapping {path}", EngineSource.MAPPING)
    except EngineFileError as exc:
        raise SourceError(str(exc)) from None


def load_map(path: str | Path) -> ImportMap:
    """Read and validate a mapping TOML file (errors name the offending table/key)."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"mapping {path}: {exc}") from exc
    try:
        data = loads_toml(text)
    except tomllib.TOMLDecodeError as exc:
        raise SourceError(f"mapping {path}: not valid TOML: {exc}; fix the TOML (see docs/importing.md)") from exc
    for section in ("counters", "analog", "sampled", "edges", "csv"):
        if section in data and not isinstance(data[section], dict):
            raise SourceError(f"mapping {path}: {section} = {data[section]!r} is a {type(data[section]).__name__}; "
                              f"[{section}] must be a table; see docs/importing.md")
    unknown = sorted(set(data) - {"counters", "analog", "sampled", "edges", "csv", *ENGINE_SECTIONS})
    if unknown:
        raise SourceError(f"mapping {path}: unknown section(s) {', '.join(unknown)}; "
                          f"use one of: counters, analog, sampled, edges, csv, {', '.join(ENGINE_SECTIONS)}")
    m = ImportMap(text=text, csv=data.get("csv", {}), path=Path(path))
    check_keys("csv", m.csv, CSV_KEYS)
    m.engine = mapping_engine(data, path)
    for role, t in data.get("counters", {}).items():
        if role == "trigger_ticks":
            if not isinstance(t, int) or isinstance(t, bool) or t < 0:
                raise SourceError(f"mapping: counters.trigger_ticks = {t!r}; it must be the counter value "
                                  "(an integer >= 0) at the start trigger")
            m.counter_trigger_ticks = t
            continue
        if role not in COUNTER_ROLES:
            raise SourceError(f"mapping: counter role must be rev or deg (an encoder's trains), crank (a tooth "
                              f"wheel's edges), or the key trigger_ticks, got {role!r}; rename [counters.{role}] "
                              "to one of them (a cam signal: [edges.cam] or [sampled.cam])")
        check_keys(f"counters.{role}", t, _CRANK_COUNTER_KEYS if role == "crank" else _COUNTER_KEYS)
        if role == "crank":
            _check_wheel("counters.crank", t)
        if t.get("kind", "edge_timestamp") not in ("edge_timestamp", "period"):
            raise SourceError(f"mapping: counters.{role}.kind must be edge_timestamp or period")
        if "glitch_us" in t:
            _number(f"counters.{role}", t, "glitch_us", -1e-300, math.inf, "a width >= 0 us (0: no glitch filter)")
        m.counters[role] = t
    analog = dict(data.get("analog", {}))
    chans = analog.pop("channels", {})
    check_keys("analog", analog, {"sample_rate_hz"})
    m.analog = analog
    for role, t in chans.items():
        if not ANALOG_ROLES.match(role):
            raise SourceError(f"mapping: analogue role {role!r} is not p_cyl<N>, p_man or cam")
        check_keys(f"analog.channels.{role}", t, _ANALOG_KEYS)
        step = t.get("quantise_step")
        if step is not None and not (isinstance(step, (int, float)) and not isinstance(step, bool)
                                     and math.isfinite(step) and step > 0):
            raise SourceError(f"mapping: analog.channels.{role}.quantise_step = {step!r}; it must be a "
                              "number > 0 (the code step, in the units of the samples, e.g. volts)")
        if t.get("values", "raw") not in ("raw", "physical"):
            raise SourceError(f"mapping: analog.channels.{role}.values = {t['values']!r}; use \"raw\" (the codes, "
                              "the file's conversion as their scaling) or \"physical\" (converted values; MDF files)")
        m.analog_channels[role] = t
    for name, t in data.get("sampled", {}).items():
        check_keys(f"sampled.{name}", t, _SAMPLED_KEYS)
        if name == "cam":
            t.setdefault("kind", "cam")
        _check_kind(f"sampled.{name}", name, t)
        _check_sampled(name, t)
        m.sampled[name] = t
    for name, t in data.get("edges", {}).items():
        check_keys(f"edges.{name}", t, _EDGE_KEYS)
        if name == "cam":
            t.setdefault("kind", "cam")
        _check_kind(f"edges.{name}", name, t)
        _check_wheel(f"edges.{name}", t)
        if "falling" in t and not isinstance(t["falling"], bool):
            raise SourceError(f"mapping: edges.{name}.falling = {t['falling']!r}; set it to true or false")
        if "column" not in t:
            raise SourceError(f"mapping: edges.{name} needs column (the 0/1 level column of the edge list)")
        m.edges[name] = t
    _check_crank_counters(m, path)
    if not (m.counters or m.analog_channels or m.sampled or m.edges):
        raise SourceError(f"mapping {path}: maps nothing (no counters, analog.channels, sampled or edges); add "
                          "the sections of the file's channels (docs/importing.md)")
    return m


def _check_crank_counters(m: ImportMap, path: str | Path) -> None:
    """A tooth wheel of counter ticks (``[counters.crank]``) is the recording's one crank signal:
    not mapped a second time as an edge list or a sampled signal, nor beside an encoder's trains."""
    if "crank" not in m.counters:
        return
    for section, tables in (("edges", m.edges), ("sampled", m.sampled)):
        if "crank" in tables:
            raise SourceError(f"mapping {path}: the crank wheel is mapped twice, as [counters.crank] and "
                              f"[{section}.crank]; keep one table: [counters.crank] for a channel of counter "
                              "ticks (one value per tooth edge), "
                              + ("[edges.crank] for a 0/1 level column of an edge list" if section == "edges"
                                 else "[sampled.crank] for a sampled pickup signal"))
    encoder = [r for r in ("rev", "deg") if r in m.counters]
    if encoder:
        raise SourceError(f"mapping {path}: [counters.crank] (a tooth wheel) and [counters.{encoder[0]}] (an "
                          "encoder) in one mapping; a recording has one crank signal: map the tooth wheel or the "
                          "encoder (import the other with a mapping of its own)")


def _check_kind(where, name, t):
    """``kind``: teeth, encoder (named rev or deg) or cam (named cam); ``glitch_us`` >= 0 and
    ``edge_deg`` (cam only) in 0 .. 720."""
    kind = t.get("kind", "teeth")
    if kind not in ("teeth", "encoder", "cam") or (kind == "encoder" and name not in ("rev", "deg")) or (
            kind == "cam" and name != "cam"):
        raise SourceError(f"mapping: {where}: kind must be 'teeth', 'encoder' with the name rev or deg, "
                          "or 'cam' with the name cam")
    if "glitch_us" in t:
        _number(where, t, "glitch_us", -1e-300, math.inf, "a width >= 0 us (0: no glitch filter)")
    if "edge_deg" in t:
        if kind != "cam":
            raise SourceError(f"mapping: {where}.edge_deg applies to a cam signal ([{where.split('.')[0]}.cam])")
        _number(where, t, "edge_deg", -1e-300, 720.0, "a crank angle from 0 to 720 deg (the cam edge after the "
                "firing TDC of cylinder 1)")


def _check_wheel(where, t):
    """The wheel keys of a tooth table: integer ``teeth``/``missing`` of a missing-tooth wheel,
    and a valid wheel (:func:`stated_wheel`)."""
    for key in ("teeth", "missing"):
        if key in t and (isinstance(t[key], bool) or not isinstance(t[key], int)):
            raise SourceError(f"mapping: {where}.{key} = {t[key]!r}; it must be an integer")
    if "teeth" in t and "missing" in t and not (t["teeth"] >= 8 and 1 <= t["missing"] <= t["teeth"] // 4):
        raise SourceError(f"mapping: {where}: teeth = {t['teeth']}, missing = {t['missing']} is not a wheel "
                          "with a missing-tooth gap (need teeth >= 8 and 1 <= missing <= teeth / 4)")
    stated_wheel(where, t)


def glitch_us_of(table: dict, kind: str) -> float:
    """The glitch width of a mapped tooth, cam or encoder signal, us: ``glitch_us``, else
    :data:`~crankpress.acquire.sampled_edges.GLITCH_US` for teeth and cams and 0 (off) for
    encoder trains, whose pitch (up to thousands of marks a revolution) the mapping does not say."""
    from .sampled_edges import GLITCH_US

    if "glitch_us" in table:
        return float(table["glitch_us"])
    return 0.0 if kind == "encoder" else float(GLITCH_US)


def sampled_cam_metadata(m: ImportMap) -> dict:
    """``{"cam": ...}`` (:func:`cam_metadata`) of a sampled cam signal (``[sampled.cam]``), else empty."""
    t = m.sampled.get("cam")
    return {"cam": cam_metadata("cam", t, bool(t.get("falling", False)))} if t and t.get("kind") == "cam" else {}


def cam_metadata(name: str, table: dict, falling: bool) -> dict:
    """``sensors.cam`` of a recording with a cam signal: its channel (``/raw/encoder/<name>``),
    the edge used and ``edge_deg``, the crank angle of that edge after the firing TDC of
    cylinder 1 (None when the mapping does not say it), which processing reads to fix the phase."""
    return {"channel": name, "edge": "falling" if falling else "rising", "edge_deg": table.get("edge_deg")}


def _number(where, t, key, lo=-math.inf, hi=math.inf, what="a number"):
    v = t[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo < v < hi):
        raise SourceError(f"mapping: {where}.{key} = {v!r}; it must be {what}; correct it in the mapping")
    return float(v)


def _check_sampled(name, t):
    """Thresholds: both low and high (fixed), or neither (auto, optional auto_* keys)."""
    where = f"sampled.{name}"
    fixed = [k for k in ("low", "high") if k in t]
    if len(fixed) == 1:
        raise SourceError(f"mapping: {where} gives {fixed[0]} alone; give both low and high, or neither "
                          "(thresholds derived from the signal's running amplitude)")
    if fixed:
        low, high = _number(where, t, "low"), _number(where, t, "high")
        if not low < high:
            raise SourceError(f"mapping: {where}: low = {low:g} must be below high = {high:g}")
        auto = [k for k in _AUTO_KEYS if k in t]
        if auto:
            raise SourceError(f"mapping: {where}: {', '.join(auto)} apply only without low/high; "
                              "remove low and high to use automatic thresholds")
    else:
        if "level" in t:
            raise SourceError(f"mapping: {where}: level needs low and high; with automatic thresholds "
                              "use auto_level (fraction of the running range, 0..1)")
        lvl = _number(where, t, "auto_level", 0.0, 1.0, "between 0 and 1 (exclusive)") if "auto_level" in t else 0.5
        if "auto_hysteresis" in t:
            _number(where, t, "auto_hysteresis", 0.0, min(lvl, 1.0 - lvl),
                    f"> 0 and < {min(lvl, 1.0 - lvl):g} (the distance of auto_level from 0 and 1)")
        if "auto_window_s" in t:
            _number(where, t, "auto_window_s", 0.0, math.inf, "> 0 s (a few tooth pitches at the lowest speed)")
    if "merge_split_teeth" in t and not isinstance(t["merge_split_teeth"], bool):
        raise SourceError(f"mapping: {where}.merge_split_teeth = {t['merge_split_teeth']!r}; it must be "
                          "true or false")
    _check_wheel(where, t)


def stated_wheel(where: str, t: dict) -> Wheel | None:
    """The wheel a mapping table (``[sampled.<name>]``, ``[edges.<name>]``) states: ``wheel``
    (a pattern such as ``"36-2-1"``), ``tooth_angles_deg`` (a list of angles), or ``teeth`` and
    ``missing`` (one gap); None when it states none. The one reader of these keys."""
    given = [k for k in ("wheel", "tooth_angles_deg") if k in t]
    if len(given) > 1 or (given and ("teeth" in t or "missing" in t)):
        found = ", ".join(k for k in ("wheel", "tooth_angles_deg", "teeth", "missing") if k in t)
        raise SourceError(f"mapping: {where}: give the wheel once: wheel, tooth_angles_deg, or teeth and "
                          f"missing (found {found})")
    try:
        if "wheel" in t:
            return Wheel.from_pattern(t["wheel"])
        if "tooth_angles_deg" in t:
            return Wheel.from_tooth_angles(t["tooth_angles_deg"])
        if "teeth" in t and "missing" in t:
            return Wheel.missing_tooth(t["teeth"], t["missing"])
    except WheelError as exc:
        raise SourceError(f"mapping: {where}: {exc}") from None
    return None


def _sampled_edges(origin, name, t, v, fs):
    """Edge times of a sampled channel (fixed thresholds, or automatic ones) of its polarity,
    with its glitches dropped (:func:`~crankpress.acquire.sampled_edges.drop_glitches` on the
    rising and falling edges together): ``(edges, glitch times, glitch width in us)``."""
    from .sampled_edges import drop_glitches, extract_edges, extract_edges_auto, transitions

    def extract(falling):
        if "low" in t:
            return extract_edges(v, fs, float(t["low"]), float(t["high"]), level=t.get("level"), falling=falling)
        return extract_edges_auto(v, fs, level_fraction=float(t.get("auto_level", 0.5)),
                                  hysteresis=float(t.get("auto_hysteresis", 0.1)),
                                  window_s=float(t.get("auto_window_s", 0.05)), falling=falling, look_ahead=True)

    falling = bool(t.get("falling", False))
    width_us = glitch_us_of(t, t.get("kind", "teeth"))
    if width_us <= 0:
        return extract(falling), np.zeros(0), width_us
    kept, level, glitches = drop_glitches(*transitions(extract(False), extract(True)), width_us * 1e-6)
    return (kept[~level] if falling else kept[level]), glitches, width_us


def _wheel_of(origin, name, t, edges, where=None):
    """The :class:`~crankpress.wheel.Wheel` of a tooth channel: from the mapping
    (:func:`stated_wheel`), checked against the data, or detected from the edge periods
    when the mapping states none. ``where`` names the table (default ``sampled.<name>``)."""
    from .sampled_edges import detect_wheel

    where = where or f"sampled.{name}"
    advice = (EDGE_LIST_ADVICE if where.startswith("edges.") else COUNTER_ADVICE if where.startswith("counters.")
              else SAMPLED_ADVICE)
    why = []  # a WheelDoubt when no wheel was detected
    guess = detect_wheel(edges, why=why)
    stated = stated_wheel(where, t)
    if stated is None:
        if guess is None and why and why[0].too_short:
            names = why[0].fits or ("36-2-1",)
            raise SourceError(f"{origin}: {where}: the wheel cannot be detected: {why[0].reason}. Set the wheel in "
                              f"[{where}]: " + " or ".join(f"wheel = \"{n}\"" for n in names)
                              + (" (the one the engine has)" if len(names) > 1 else "")
                              + ", or record more revolutions")
        if guess is None:
            detail = f" ({why[0].reason})" if why else ""
            raise SourceError(f"{origin}: {where}: found {edges.size} edges but no regular pattern of gaps{detail}, "
                              "so the wheel cannot be detected; give the wheel in the mapping (wheel = \"36-2-1\", "
                              f"or teeth and missing), or {advice}")
        partial = "teeth" in t or "missing" in t
        if not partial and guess.wheel is not None and not guess.wheel.single_gap:
            return guess.wheel
        teeth = int(t.get("teeth", guess.teeth))
        missing = int(t.get("missing", teeth - guess.edges_per_rev))
        if not (teeth >= 8 and 1 <= missing <= teeth // 4):
            raise SourceError(f"{origin}: {where}: {teeth}-{missing} is not a missing-tooth wheel; give teeth "
                              "and missing in the mapping")
        stated = Wheel.missing_tooth(teeth, missing)
    if guess is not None and guess.share >= 0.5 and guess.wheel != stated and not (
            stated.single_gap and guess.wheel.single_gap and guess.teeth == stated.positions
            and abs(guess.missing - stated.missing) <= 1):
        fix = (f"teeth = {guess.teeth} and missing = {guess.missing}" if guess.wheel.single_gap
               else f"wheel = \"{guess.name}\"")
        raise SourceError(f"{origin}: {where}: the mapping says {stated.name}, the data show {guess.name}: "
                          f"{guess.describe()}. Set {fix} (or omit the wheel to use the detected one), or "
                          f"{advice}")
    return stated


@dataclass(frozen=True)
class WheelTeeth:
    """The tooth edges of a crank wheel with its wheel decided (:func:`wheel_teeth`): what an edge
    list (``[edges.crank]``) and a tooth counter (``[counters.crank]``) both end in."""

    where: str  # the mapping table, e.g. "edges.crank"
    name: str  # the wheel's channel: /raw/teeth/<name>
    edges_s: np.ndarray  # the tooth edges, s on the recording's time axis
    wheel: Wheel
    wheel_from: str  # "mapping" (stated) or "detected"
    gap: np.ndarray  # uint8: 1 at each tooth after a gap (find_gaps)

    @property
    def note(self) -> str:
        """What the import says about the wheel."""
        return f"{self.where}: {self.wheel.name} wheel ({self.wheel_from})"

    def blocks(self, timer_hz: float, block_s: float) -> list[ToothBlock]:
        """:class:`ToothBlock` s of windows ``[k block_s, (k + 1) block_s)`` of edge time, their ticks
        those of a 32-bit ``timer_hz`` timer started at t = 0 (``tooth_block``: the floor of
        ``t * timer_hz``, a time of a whole tick, a counter's edge, that tick)."""
        from .sampled_edges import tooth_block

        return [tooth_block(self.edges_s[a:b], self.gap[a:b], channel=self.name, wheel=self.wheel, timer_hz=timer_hz,
                            first_tooth=a) for a, b in edge_windows(self.edges_s, block_s)]


def edge_windows(edges_s: np.ndarray, block_s: float) -> list[tuple[int, int]]:
    """``(start, stop)`` index ranges of the edges in each window ``[k block_s, (k + 1) block_s)``
    of edge time (the blocks of an edge list and of a tooth counter)."""
    if not edges_s.size:
        return []
    k = np.floor(edges_s / block_s).astype(np.int64)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(k)) + 1])
    stops = np.concatenate([starts[1:], [edges_s.size]])
    return list(zip(starts.tolist(), stops.tolist()))


def wheel_teeth(origin: str, name: str, table: dict, edges_s: np.ndarray, where: str) -> WheelTeeth:
    """The wheel of tooth edges ``edges_s`` (s) mapped by ``table`` at ``where`` (``edges.<name>``,
    ``counters.crank``): stated and checked against the edges, or detected (:func:`_wheel_of`),
    and the tooth after each gap flagged (:func:`~crankpress.acquire.sampled_edges.find_gaps`)."""
    from .sampled_edges import find_gaps

    wheel = _wheel_of(origin, name, table, edges_s, where=where)
    return WheelTeeth(where, name, edges_s, wheel, "detected" if stated_wheel(where, table) is None else "mapping",
                      find_gaps(edges_s, wheel=wheel))


def _prop(table, props, key, default):
    if key in table:
        return table[key]
    if key in props:
        return props[key]
    return default


def _common_start(starts: list, fs: float, origin: str) -> float:
    """The start (s) the analogue channels ``starts`` (``[(role, start s)]``) share, within half a
    sample; channels that start apart are refused: one row of the blocks is one instant."""
    (r0, s0), far = starts[0], [(r, s) for r, s in starts[1:] if abs(s - starts[0][1]) > 0.5 / fs]
    if far:
        r1, s1 = far[0]
        raise SourceError(f"{origin}: analog.channels.{r0} starts at {s0:.9g} s, analog.channels.{r1} at {s1:.9g} s "
                          f"(the file's start times of the channels), {abs(s1 - s0) * fs:.4g} samples apart: the "
                          "analogue channels must start together; export them over the same time (one task, or "
                          "the same start trigger)")
    return float(s0)


def build_blocks(m: ImportMap, read: ChannelReader, *, block_s: float = 0.1, origin: str = "file",
                 notes: list | None = None, rates_exact: bool = True,
                 analog_span_s: tuple[float, float] | None = None,
                 clock: Callable[[], str] | None = None) -> list:
    """Raw blocks of every mapped channel, sorted by time (with a ``glitch`` Marker for each
    glitch dropped from a sampled signal).

    Parameters
    ----------
    m : ImportMap
    read : callable
        ``read(where, table) -> (values ndarray, properties dict, sample_rate_hz or None)``;
        raises :class:`SourceError` when the channel is absent.
    block_s : float
        Data per block, s.
    notes : list, optional
        Gets a line per sampled signal: the glitches dropped.
    rates_exact : bool
        ``read``'s rates are stored as numbers (TDMS ``wf_increment``, an MDF master), so a stated
        ``sample_rate_hz`` must equal them within
        :data:`~crankpress.plausibility.EXACT_RATE_TOLERANCE`; False: measured from a printed
        time column (:data:`~crankpress.plausibility.RATE_TOLERANCE`).
    analog_span_s : (float, float), optional
        The span of the analogue samples, s, for a source that streams them itself (``m`` then
        maps no analogue channel); with counters it is checked against theirs (:func:`check_spans`),
        as the samples read here are.
    clock : callable, optional
        ``clock()`` says where the analogue samples' time comes from (the unit of a time master),
        for the advice of :func:`check_spans`.
    """
    from .sampled_edges import (
        close_edges,
        counter_block,
        double_edge_markers,
        find_gaps,
        merge_split_teeth,
        tooth_block,
    )

    out: list[CounterBlock | AnalogBlock | ToothBlock | Marker] = []
    trains = []
    for tr in place_counters(m, read, origin=origin).trains:
        g = counter_glitches(tr, m.counters[tr.role])
        trains.append(g.train)
        where = f"counters.{tr.role}"
        topic = "/raw/teeth/crank" if tr.role == "crank" else f"/raw/encoder/{tr.role}"
        out.extend(Marker(float(x), "glitch", f"{where}: edges within {g.glitch_us:g} us of the one before dropped",
                          topic, {"glitch_us": f"{g.glitch_us:g}"}) for x in g.glitch_s)
        out.extend(double_edge_markers(g.close_s, where, topic))
        if notes is not None and g.note:
            notes.append(g.note)
    for tr in trains:
        if tr.role == "crank":  # a tooth wheel: its blocks as an edge list's of the same edge times
            teeth = wheel_teeth(origin, "crank", m.counters["crank"], tr.t_s, "counters.crank")
            check_speed(tr.t_s, teeth.wheel.n_teeth, f"{origin}: counters.crank")
            if notes is not None:
                notes.append(teeth.note)
            out.extend(teeth.blocks(tr.timebase_hz, block_s))
            continue
        if tr.role == "rev":
            check_speed(tr.t_s, 1, f"{origin}: counters.rev")
        for a, b in _splits(tr.t_s, block_s):
            out.append(CounterBlock(tr.role, tr.kind, tr.timebase_hz, tr.bits, a, tr.ticks[a:b].copy(),
                                    float(tr.t_s[a])))
    t_zero = None  # the file's time of t = 0: the analogue channels' common start, else the first sampled one's
    if m.analog_channels:
        chans, cols, fs_found, starts = [], [], [], []
        for role, t in m.analog_channels.items():
            v, props, fs = read(f"analog.channels.{role}", t)
            starts.append((role, float(props.get(START_S, 0.0))))
            chan, v = analog_column(role, t, props, v, origin)
            span = PressureSpan()
            add_pressure_samples(span, chan, v)
            check_pressure_samples(chan, span, f"{origin}: analog.channels.{role}")
            chans.append(chan)
            cols.append(v)
            fs_found.append(fs)
        fs = m.analog.get("sample_rate_hz") or next((f for f in fs_found if f), None)
        if fs and not (math.isfinite(float(fs)) and float(fs) > 0):
            raise SourceError(f"{origin}: analog: sample_rate_hz is {fs}; it must be > 0 Hz")
        if m.analog.get("sample_rate_hz"):
            for (role, _t), own in zip(m.analog_channels.items(), fs_found):
                check_rate(float(m.analog["sample_rate_hz"]), own, f"{origin}: analog.sample_rate_hz",
                           f"the file's own rate of analog.channels.{role}", exact=rates_exact)
        if not fs:
            raise SourceError(f"{origin}: analog: no sample_rate_hz in the mapping and no "
                              "wf_increment property on the channels")
        if len({c.shape[0] for c in cols}) != 1:
            raise SourceError(f"{origin}: analog channels differ in length "
                              f"({', '.join(str(c.shape[0]) for c in cols)} samples); export the channels over the "
                              "same time")
        analog_fs = float(fs)
        analog_span_s = (0.0, cols[0].shape[0] / analog_fs)
        t_zero = _common_start(starts, analog_fs, origin)
    check_spans({f"counters.{tr.role}": tr.t_s for tr in trains}, analog_span_s, origin,
                lambda: f"{clock() if clock is not None else 'the analogue sample rate'} and the counters' "
                        "timebase_hz")
    if m.analog_channels:
        codes = np.ascontiguousarray(np.stack(cols, axis=1).astype(np.result_type(*cols), copy=False))
        per = max(1, int(round(block_s * analog_fs)))
        for a in range(0, codes.shape[0], per):
            out.append(AnalogBlock(tuple(chans), analog_fs, a, codes[a:a + per].copy(), a / analog_fs))
    for name, t in m.sampled.items():
        v, props, fs = read(f"sampled.{name}", t)
        if v.dtype.kind not in "uif":
            raise SourceError(f"{origin}: sampled.{name}: dtype {v.dtype} is not numeric")
        if t.get("sample_rate_hz"):
            check_rate(float(t["sample_rate_hz"]), fs, f"{origin}: sampled.{name}.sample_rate_hz",
                       "the file's own rate of that channel", exact=rates_exact)
        fs = float(t.get("sample_rate_hz") or fs or 0.0)
        if not (fs > 0 and math.isfinite(fs)):
            raise SourceError(f"{origin}: sampled.{name}: no sample rate (sample_rate_hz, "
                              "wf_increment or a time column)")
        edges, glitches, width_us = _sampled_edges(origin, name, t, v, fs)
        start = float(props.get(START_S, 0.0))
        if t_zero is None:
            t_zero = start
        if start != t_zero:  # started apart from the analogue channels: its edges at its own start
            edges, glitches = edges + (start - t_zero), glitches + (start - t_zero)
        kind = t.get("kind", "teeth")
        topic = f"/raw/{'teeth' if kind == 'teeth' else 'encoder'}/{name}"
        out.extend(Marker(float(g), "glitch", f"sampled.{name}: transitions narrower than {width_us:g} us dropped",
                          topic, {"glitch_us": f"{width_us:g}"}) for g in glitches)
        if width_us > 0 and notes is not None:
            notes.append(f"sampled.{name}: {glitches.size} glitches dropped (pulses or double edges narrower "
                         f"than glitch_us = {width_us:g} us)")
        if kind == "encoder" and width_us == 0:  # unfiltered: its double edges flagged, kept
            close, note = close_edges(edges, f"sampled.{name}")
            out.extend(double_edge_markers(close, f"sampled.{name}", topic))
            if note and notes is not None:
                notes.append(note)
        if kind == "teeth" and t.get("merge_split_teeth", True):
            edges, _ = merge_split_teeth(edges)
        wheel = _wheel_of(origin, name, t, edges) if kind == "teeth" else None
        if wheel is not None or name == "rev":
            check_speed(edges, wheel.n_teeth if wheel is not None else 1, f"{origin}: sampled.{name}")
        timer = float(t.get("timer_hz", 80e6))
        if not (timer > 0 and math.isfinite(timer)):
            raise SourceError(f"{origin}: sampled.{name}: timer_hz is {timer}; it must be > 0 Hz")
        gap = find_gaps(edges, wheel=wheel) if wheel is not None else None
        for a, b in _splits(edges, block_s):
            if wheel is not None:
                assert gap is not None
                out.append(tooth_block(edges[a:b], gap[a:b], channel=name, wheel=wheel,
                                       timer_hz=timer, first_tooth=a))
            else:
                out.append(counter_block(edges[a:b], channel=name, timebase_hz=timer, first_edge=a))
    out.sort(key=lambda blk: blk.time_s)
    return out


@dataclass(frozen=True)
class CounterGlitches:
    """A counter train with its glitches dropped (:func:`counter_glitches`)."""

    train: PlacedTrain
    glitch_us: float
    glitch_s: np.ndarray  # the kept edge that opens each burst of edges dropped, s
    close_s: np.ndarray  # without glitch_us: the edges close after the one before, kept (double edges?), s
    note: str  # what the import says (empty: nothing to say)

    @property
    def metadata(self) -> dict:
        """``glitches_dropped`` (with ``glitch_us``) or ``close_edges`` for ``sensors.counters.<role>``."""
        if self.glitch_us > 0:
            return {"glitches_dropped": int(self.glitch_s.size)}
        return {"close_edges": int(self.close_s.size)}


def counter_glitches(tr: PlacedTrain, table: dict) -> CounterGlitches:
    """The edges of counter train ``tr`` without its glitches, as for an encoder edge list: with
    ``glitch_us`` in its mapping ``table`` an edge latched less than that after the one before (a
    bounce, a double edge a few ticks after the real one) is dropped, and a burst of them keeps its
    first edge, counted (a period train's periods are added up across the edges dropped). Without
    it the edges that follow the one before within ``GLITCH_FRACTION`` of the median period are kept
    and counted (:func:`~crankpress.acquire.sampled_edges.close_edges`), each excluding its
    revolution in processing. A tooth wheel's train (``counters.crank``) is filtered as an edge
    list's teeth are: ``glitch_us`` defaults to :data:`~crankpress.acquire.sampled_edges.GLITCH_US`
    (:func:`glitch_us_of`)."""
    from .sampled_edges import close_edges

    where = f"counters.{tr.role}"
    width_us = glitch_us_of(table, "teeth" if tr.role == "crank" else "encoder")
    if width_us <= 0:
        close, note = close_edges(tr.t_s, where)
        return CounterGlitches(tr, width_us, np.zeros(0), close, note)
    t = tr.t_s
    start = np.concatenate([[True], np.diff(t) >= width_us * 1e-6]) if t.size else np.zeros(0, bool)
    starts = np.flatnonzero(start)
    size = np.diff(np.concatenate([starts, [t.size]]))
    ticks = tr.ticks
    if tr.kind == CounterKind.PERIOD:  # the period into each kept edge: the sum of those since the last kept
        cum = np.cumsum(ticks.astype(np.int64))[starts]
        ticks = np.diff(np.concatenate([[0], cum]))
        if ticks.size and int(ticks.max()) >= 1 << tr.bits:
            raise SourceError(f"{where}: glitch_us = {width_us:g} joins periods into one of {int(ticks.max())} "
                              f"ticks, more than a {tr.bits}-bit counter holds; check glitch_us")
        ticks = ticks.astype(np.uint32)
    else:
        ticks = ticks[starts]
    kept = replace(tr, ticks=ticks, t_s=t[starts])
    dropped = int(t.size - starts.size)
    note = (f"{where}: {dropped} edges dropped in {int((size > 1).sum())} glitches (edges latched within glitch_us "
            f"= {width_us:g} us of the one before)")
    return CounterGlitches(kept, width_us, t[starts[size > 1]], np.zeros(0), note)


@dataclass(frozen=True)
class PlacedTrain:
    """One counter train on the recording's time axis (``t_s`` < 0: latched before the trigger)."""

    role: str
    kind: CounterKind
    timebase_hz: float
    bits: int
    ticks: np.ndarray  # uint32 as read
    t_s: np.ndarray  # float64, s since the trigger


@dataclass(frozen=True)
class CounterPlacement:
    """The mapped counter trains and where they lie: ``metadata`` goes into ``sensors.counters``
    (``trigger_ticks``, ``<role>.first_edge_ticks``) for processing to read."""

    trains: tuple = ()
    metadata: dict = field(default_factory=dict)


def _int_setting(value, what):
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, np.integer):
        value = int(value)
    if not isinstance(value, int) or isinstance(value, bool):
        raise SourceError(f"{what} = {value!r}; it must be an integer number of counter ticks")
    return value


def _channel_label(t: dict) -> str:
    """The channel a mapping table names, for an error: ``channel 'Group'/'Name'`` (TDMS), ``channel
    'Name'`` (MDF) or ``column 'Name'`` (CSV)."""
    if "column" in t:
        return f"column {t['column']!r}"
    if "group" in t and "channel" in t:
        return f"channel {t['group']!r}/{t['channel']!r}"
    return f"channel {t.get('channel', '')!r}"


def _read_counter(m, role, read, origin):
    """Checked values of one mapped counter train: (table, kind, timebase_hz, bits, ticks, props)."""
    t = m.counters[role]
    where = f"{origin}: counters.{role}"
    v, props, _ = read(f"counters.{role}", t)
    v = np.asarray(v)
    if v.dtype.kind not in "ui":
        raise SourceError(f"{where}: channel has dtype {v.dtype}, expected unsigned integer counter ticks (uint32) "
                          f"({_channel_label(t)}); map the counter's raw latched values (or periods), not times or "
                          "a scaled channel")
    if "bits" in t:
        bits = t["bits"]
    elif v.dtype == np.uint32:
        bits = props.get("bits", 32)
    else:
        raise SourceError(f"{where}: channel has dtype {v.dtype}, not uint32: say the counter width with "
                          f"bits = N in [counters.{role}] (e.g. bits = {8 * min(v.dtype.itemsize, 4)} for a "
                          f"{8 * v.dtype.itemsize}-bit counter)")
    if isinstance(bits, float) and bits.is_integer():
        bits = int(bits)
    if not isinstance(bits, (int, np.integer)) or isinstance(bits, bool) or not 2 <= int(bits) <= 32:
        raise SourceError(f"{where}: bits = {bits!r}; the counter width must be an integer from 2 to 32")
    bits = int(bits)
    if v.size and (int(v.min()) < 0 or int(v.max()) >= 1 << bits):
        i = int(np.argmax((v.astype(np.int64) < 0) | (v.astype(np.int64) >= 1 << bits)))
        raise SourceError(f"{where}: value {int(v[i])} at index {i} is outside 0 .. 2**{bits} - 1 of a "
                          f"{bits}-bit counter ({_channel_label(t)}); check bits, and map the counter's raw values "
                          "(not signed or offset ones)")
    kind_name = t.get("kind", "edge_timestamp")
    kind = CounterKind.PERIOD if kind_name == "period" else CounterKind.EDGE_TIMESTAMP
    tb = float(_prop(t, props, "timebase_hz", 0.0))
    if not tb > 0 or not math.isfinite(tb):
        raise SourceError(f"{where}: no timebase_hz in the mapping or the channel properties")
    ticks = v.astype(np.int64)
    if kind == CounterKind.PERIOD:
        bad = np.flatnonzero(ticks <= 0)
        if bad.size:
            raise SourceError(f"{where}: period {int(ticks[bad[0]])} ticks at index {int(bad[0])}; a period "
                              "counter reports ticks > 0 between consecutive edges")
    else:
        step = np.mod(np.diff(ticks), 1 << bits)
        bad = np.flatnonzero((step == 0) | (step >= 1 << (bits - 1)))
        if bad.size:
            i = int(bad[0]) + 1
            raise SourceError(f"{where}: value {int(ticks[i])} at index {i} is not after the previous value "
                              f"{int(ticks[i - 1])} (a step of {int(step[i - 1]) - (1 << bits) if step[i - 1] else 0} "
                              f"ticks, modulo 2**{bits}): edge timestamps must increase; set kind = \"period\" "
                              "for a period counter, else check the channel (reordered or damaged?)")
    if "first_edge_ticks" in t and kind != CounterKind.PERIOD:
        raise SourceError(f"{where}: first_edge_ticks applies to kind = \"period\" trains only; an "
                          "edge-timestamp train is placed by [counters] trigger_ticks")
    return t, kind, tb, bits, ticks, props


def place_counters(m: ImportMap, read: ChannelReader, *, origin: str = "file") -> CounterPlacement:
    """Put every mapped counter train on one time axis, t = 0 at the start trigger.

    Edge-timestamp trains share one free-running timebase: the trigger's counter value is
    ``[counters] trigger_ticks``, else a ``trigger_ticks`` channel property, else the first
    value of the 1 ppr train (of the 360 ppr train without one, of a tooth wheel's ``crank``
    train without either); each train's first value
    is placed by its signed difference to it modulo ``2**bits`` (so a train may start
    before the trigger or after it, across a wrap), the rest by unwrapped steps. A period
    train's edges follow ``first_edge_ticks`` (mapping or channel property: ticks from the
    trigger to the edge that opens its first period); without it, it opens at the other
    train's first edge if that train is placed, at the trigger if it is the only train,
    and two period trains without it are refused.
    """
    if not m.counters:
        return CounterPlacement()
    got = {role: _read_counter(m, role, read, origin) for role in COUNTER_ROLES if role in m.counters}
    trigger = m.counter_trigger_ticks
    if trigger is None:
        trigger = next((_int_setting(g[5]["trigger_ticks"], f"{origin}: counters.{r}: channel property trigger_ticks")
                        for r, g in got.items() if "trigger_ticks" in g[5]), None)
    if trigger is None:
        trigger = next((int(g[4][0]) for g in got.values() if g[1] == CounterKind.EDGE_TIMESTAMP and g[4].size), None)
    placed: dict[str, np.ndarray] = {}
    meta: dict[str, object] = {}
    if trigger is not None:
        meta["trigger_ticks"] = int(trigger)
    for role, (_t, kind, tb, bits, ticks, _props) in got.items():
        if kind != CounterKind.EDGE_TIMESTAMP or not ticks.size:
            continue
        mod = 1 << bits
        assert trigger is not None  # this train's first tick, if nothing else set it
        if not 0 <= trigger < 1 << 32:
            raise SourceError(f"{origin}: counters.trigger_ticks = {trigger} is not a 32-bit counter value "
                              "(0 .. 2**32 - 1)")
        d0 = (int(ticks[0]) - trigger) % mod  # a narrower counter holds the low bits of the same count
        d0 = d0 - mod if d0 >= mod // 2 else d0
        cum = d0 + np.concatenate([[0], np.cumsum(np.mod(np.diff(ticks), mod))])
        placed[role] = cum / tb
    periods = [r for r, g in got.items() if g[1] == CounterKind.PERIOD]
    for role in periods:
        t, _kind, tb, bits, ticks, props = got[role]
        where = f"{origin}: counters.{role}"
        if "first_edge_ticks" in t:
            first = _int_setting(t["first_edge_ticks"], f"mapping: counters.{role}.first_edge_ticks")
        elif "first_edge_ticks" in props:
            first = _int_setting(props["first_edge_ticks"], f"{where}: channel property first_edge_ticks")
        else:
            others = [r for r in got if r != role]
            other = others[0] if others else None
            if other is None:
                first = 0
            elif other in placed or "first_edge_ticks" in got[other][0] or "first_edge_ticks" in got[other][5]:
                if other not in placed:  # a period train with its own first edge: place it first
                    periods.append(role)
                    continue
                first = int(round(float(placed[other][0]) * tb))
            else:
                raise SourceError(f"{where}: and counters.{other} are both period trains without "
                                  "first_edge_ticks, so their relative phase is unknown; add first_edge_ticks = "
                                  f"<ticks from the trigger to the edge that opens the first period> to "
                                  f"[counters.{role}] and [counters.{other}] (or as a channel property)")
        meta[role] = {"first_edge_ticks": int(first)}
        placed[role] = (first + np.cumsum(ticks)) / tb
    trains = tuple(PlacedTrain(role, g[1], g[2], g[3], g[4].astype(np.uint32), placed[role])
                   for role, g in got.items())
    return CounterPlacement(trains, meta)


def sampled_encoder_metadata(m: ImportMap) -> dict:
    """``sensors.counters`` of encoder trains taken from sampled signals or edge lists: their
    ticks count from the file's first sample (t = 0, the ADC's sample 0), so the trigger is
    at tick 0 whichever train's first edge comes first. Empty when there are none (or real
    counters are mapped: :func:`counters_metadata` says where their trigger lies)."""
    tables = [*m.sampled.values(), *m.edges.values()]
    if m.counters or not any(t.get("kind", "teeth") == "encoder" for t in tables):
        return {}
    return {"trigger_ticks": 0, "note": "sampled encoder signals: ticks count from the file's first sample"}


def counters_metadata(m: ImportMap, read: ChannelReader, *, origin: str = "file") -> dict:
    """The ``sensors.counters`` metadata of an import: each train's mapping table, with the
    resolved ``trigger_ticks`` and period trains' ``first_edge_ticks`` (see :func:`place_counters`)
    and its glitches dropped or close edges kept (:func:`counter_glitches`)."""
    out = {r: dict(t) for r, t in m.counters.items()}
    placement = place_counters(m, read, origin=origin)
    for tr in placement.trains:
        g = counter_glitches(tr, m.counters[tr.role])
        out[tr.role].update(g.metadata)
        if tr.role == "crank":
            teeth = wheel_teeth(origin, "crank", m.counters["crank"], g.train.t_s, "counters.crank")
            out["crank"].update(wheel=teeth.wheel.name, wheel_from=teeth.wheel_from)
    for key, value in placement.metadata.items():
        if isinstance(value, dict):
            out.setdefault(key, {}).update(value)
        else:
            out[key] = value
    return out


def mapped_sensors_metadata(m: ImportMap, read: ChannelReader, scaling: dict, *, origin: str = "file") -> dict:
    """The ``sensors`` metadata of a mapped import: the counters (:func:`counters_metadata`, else
    :func:`sampled_encoder_metadata`), each analogue channel's table with its ``scaling``
    entry (role -> ``{"scaling": ..., "stored": ...}``), the sampled signals and a cam."""
    return {"counters": counters_metadata(m, read, origin=origin) or sampled_encoder_metadata(m),
            "adc": {r: {**t, **scaling.get(r, {})} for r, t in m.analog_channels.items()},
            "sampled": {r: dict(t) for r, t in m.sampled.items()}, **sampled_cam_metadata(m)}


def scaling_source(table: dict, props: dict) -> str:
    """Where the code -> volts scaling of an analogue channel comes from: ``"mapping"``
    (``volts_per_code``/``volts_offset`` in its table), the property chain the reader found
    (``props["scaling"]``, e.g. DAQmx ``NI_Scale``), ``"channel properties"`` or ``"none"``;
    followed by where volts -> unit comes from when not from the same place."""
    code_keys, unit_keys = ("volts_per_code", "volts_offset"), ("unit_per_volt", "unit_offset")
    if any(k in table for k in code_keys):
        code = "mapping"
    elif props.get("scaling"):
        code = str(props["scaling"])
    elif any(k in props for k in code_keys):
        code = "channel properties"
    else:
        code = "none"
    if any(k in table for k in unit_keys) and code != "mapping":
        code += "; volts -> unit from the mapping"
    elif any(k in props for k in unit_keys) and not any(k in table for k in unit_keys):
        code += "; volts -> unit from the channel properties"
    return code


def analog_column(role: str, table: dict, props: dict, values: np.ndarray, origin: str) -> tuple:
    """The channel description and the samples of one mapped analogue channel.

    int16 values are raw ADC codes, float32/float64 values are kept as they are (lossless;
    the scaling then starts from the sample: ``volts_per_code`` defaults to 1), or rounded
    to int16 codes of ``quantise_step`` (in the samples' units) when the table asks for it.
    Scalings come from the table, else from ``props``, else 1 (gains) / 0 (offsets).

    Returns
    -------
    channel : AnalogChannel
    samples : ndarray (n,) of int16, float32 or float64
    """
    where = f"{origin}: analog.channels.{role}"
    v = np.asarray(values)
    if v.dtype.kind == "f" and v.dtype.itemsize in (4, 8):
        v = v.astype(v.dtype.newbyteorder("="), copy=False)
        bad = ~np.isfinite(v)
        if bad.any():
            raise SourceError(f"{where}: sample {int(np.argmax(bad))} is {v[bad][0]}; analogue samples must be "
                              "finite numbers")
    elif v.dtype != np.int16:
        raise SourceError(f"{where}: channel has dtype {v.dtype}; expected raw int16 ADC codes or "
                          "float32/float64 samples")
    sc = _scalings(where, table, props)
    step = table.get("quantise_step")
    if step is not None:
        if v.dtype == np.int16:
            raise SourceError(f"{where}: quantise_step is for float samples; this channel already holds "
                              "int16 codes (remove quantise_step)")
        q = np.rint(v / float(step))
        if q.size and (q.min() < -32768 or q.max() > 32767):
            raise SourceError(f"{where}: quantise_step = {step} gives codes from {q.min():.0f} to {q.max():.0f}, "
                              "outside int16 (-32768 .. 32767); use a larger step")
        v = q.astype(np.int16)
        sc["volts_per_code"] *= float(step)
    unit = str(_prop(table, props, "unit", props.get("unit_string", "")))
    if role == "cam":
        chan = AnalogChannel(role, unit, sc["volts_per_code"], sc["volts_offset"], sc["unit_per_volt"],
                             sc["unit_offset"], str(_prop(table, props, "sensor", "")))
        return chan, v
    why = None if unit else named_unit_problem(str(table.get("column", table.get("channel", ""))), table, where)
    if why is not None:
        raise SourceError(why)
    try:  # a pressure: recorded in bar, the unit's factor folded into the volts -> unit scaling
        bar = pressure_unit_bar(unit, where, from_properties="unit" not in table)
    except PlausibilityError as exc:
        raise SourceError(str(exc)) from None
    chan = AnalogChannel(role, "bar", sc["volts_per_code"], sc["volts_offset"], sc["unit_per_volt"] * bar,
                         sc["unit_offset"] * bar, str(_prop(table, props, "sensor", "")))
    return chan, v


def _scalings(where: str, table: dict, props: dict) -> dict:
    """The four scalings of an analogue channel (table, else channel property, else 1 / 0),
    each a finite number and the gains not 0; else a :class:`SourceError` naming the key."""
    sc = {}
    for k, dflt in _SCALE_KEYS.items():
        v = _prop(table, props, k, dflt)
        origin = "" if k in table else " (channel property)"
        if isinstance(v, str) and k not in table:  # a property some writers store as text
            try:
                v = float(v)
            except ValueError:
                pass
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
            raise SourceError(f"{where}.{k} = {v!r}{origin}; set a finite number")
        if k in ("volts_per_code", "unit_per_volt") and v == 0:
            raise SourceError(f"{where}.{k} = 0{origin}; a gain of 0 records no signal: give the sensor's gain")
        sc[k] = float(v)
    return sc


def add_pressure_samples(span: PressureSpan, chan: AnalogChannel, samples: np.ndarray) -> None:
    """Gather ``samples`` of ``chan`` into ``span``, scaled to the channel's unit (bar), in
    pieces of a million (no float64 copy of a whole column)."""
    v = np.asarray(samples)
    for a in range(0, v.shape[0], 1 << 20):
        x = v[a:a + (1 << 20)].astype(np.float64)
        span.add((x * chan.volts_per_code + chan.volts_offset) * chan.unit_per_volt + chan.unit_offset)


def check_pressure_samples(chan: AnalogChannel, span: PressureSpan, where: str, *, final: bool = True) -> None:
    """Refuse pressure samples (gathered in ``span``) that are implausible for a pressure sensor
    (:class:`~crankpress.plausibility.PressureSpan`): the recorded samples catch a wrong gain,
    sign or offset alike. :class:`SourceError` naming ``where`` (file and mapping table) and
    the scaling; a cam channel is not a pressure and is not checked."""
    if chan.name == "cam":
        return
    why = span.problem(cylinder=chan.name.startswith("p_cyl"), final=final)
    if why is not None:
        raise SourceError(f"{where}: {why} (value = (x * {chan.volts_per_code:.6g} + {chan.volts_offset:.6g}) "
                          f"* {chan.unit_per_volt:.6g} + {chan.unit_offset:.6g} bar from volts_per_code, "
                          "volts_offset, unit_per_volt, unit_offset and unit)")


def check_speed(edges_s: np.ndarray, edges_per_rev: int, where: str) -> None:
    """Refuse a crank signal whose edges give an implausible speed
    (:func:`~crankpress.plausibility.speed_problem`): a wrong time unit, sample rate or timebase.
    :class:`SourceError` naming ``where``."""
    why = speed_problem(median_speed_rpm(edges_s, edges_per_rev))
    if why is not None:
        raise SourceError(f"{where}: {why}")


def check_rate(stated_hz: float, own_hz: float | None, stated: str, own: str, *, exact: bool = False) -> None:
    """Refuse a stated sample rate that disagrees with the file's own (``own_hz``: a time column,
    a ``wf_increment``; None: the file says none) by more than
    :data:`~crankpress.plausibility.RATE_TOLERANCE`, or
    :data:`~crankpress.plausibility.EXACT_RATE_TOLERANCE` when ``exact`` (a rate the file stores
    as a number, not a printed time column); :class:`SourceError` naming both."""
    tol = EXACT_RATE_TOLERANCE if exact else RATE_TOLERANCE
    why = rate_problem(stated_hz, float(own_hz), stated, own, tol) if own_hz else None
    if why is not None:
        raise SourceError(why)


def check_spans(edges: dict[str, np.ndarray], analog_span_s: tuple[float, float] | None, origin: str,
                clock: Callable[[], str] | None = None) -> None:
    """Refuse edges (``edges``: name -> times, s since the trigger: counter trains, edge lists)
    and ADC samples (spanning ``analog_span_s``, s) of one import whose time spans disagree
    (:func:`~crankpress.plausibility.span_problem`): the samples' time axis in the wrong unit or
    at the wrong rate. Nothing to check without either. :class:`SourceError` naming ``origin``,
    both spans and ``clock()`` (default: the analogue sample rate)."""
    edges = {name: t for name, t in edges.items() if t.size}
    if not edges or analog_span_s is None:
        return
    edges_s = (min(float(t[0]) for t in edges.values()), max(float(t[-1]) for t in edges.values()))
    hint = clock() if clock is not None else "the analogue sample rate"
    why = span_problem(edges_s, analog_span_s, f"the edges of {', '.join(edges)}", "the analogue samples", hint)
    if why is not None:
        raise SourceError(f"{origin}: {why}")


def _splits(t_s, block_s):
    """``(start, stop)`` index ranges of about ``block_s`` each."""
    if t_s.size == 0:
        return []
    k = np.floor((t_s - t_s[0]) / block_s).astype(np.int64)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(k)) + 1])
    stops = np.concatenate([starts[1:], [t_s.size]])
    return list(zip(starts.tolist(), stops.tolist()))
