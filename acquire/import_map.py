"""Mapping files (TOML) for importing foreign recordings, and the shared block builder.

A mapping names, for each crankpress role, where the data sits in the foreign file and
how to read it. Example (TDMS; a CSV mapping uses ``column = "..."`` instead of
``group``/``channel``; full reference in docs/importing.md)::

    [counters.rev]                 # 1 ppr train; counters.deg = the 360 ppr train
    group = "Encoder"
    channel = "rev ticks"
    kind = "edge_timestamp"        # or "period"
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
    low = -0.5
    high = 0.5
    teeth = 60
    missing = 2
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..engine import EngineDescription, EngineFileError
from ..recording.blocks import AnalogBlock, AnalogChannel, CounterBlock, CounterKind
from .sampled_edges import counter_block, extract_edges, find_gaps, tooth_block
from .sources import Option, Source, SourceError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["ImportMap", "MappedFileSource", "load_map", "build_blocks", "ANALOG_ROLES"]

#: Tables of an engine description a mapping may hold (docs/engine.md).
ENGINE_SECTIONS = ("engine", "operating_point")
#: Allowed analogue roles (p_cyl<N> for any N >= 1).
ANALOG_ROLES = re.compile(r"^(p_cyl[1-9][0-9]*|p_man|cam)$")
_SCALE_KEYS = {"volts_per_code": 1.0, "volts_offset": 0.0, "unit_per_volt": 1.0, "unit_offset": 0.0}
_WHERE_KEYS = {"group", "channel", "column"}
_COUNTER_KEYS = _WHERE_KEYS | {"kind", "timebase_hz", "bits"}
_ANALOG_KEYS = _WHERE_KEYS | set(_SCALE_KEYS) | {"unit", "sensor"}
_SAMPLED_KEYS = _WHERE_KEYS | {"kind", "low", "high", "level", "falling", "teeth", "missing",
                               "sample_rate_hz", "timer_hz"}


@dataclass
class ImportMap:
    """A parsed mapping file: role -> table of settings."""

    counters: dict = field(default_factory=dict)
    analog: dict = field(default_factory=dict)
    analog_channels: dict = field(default_factory=dict)
    sampled: dict = field(default_factory=dict)
    csv: dict = field(default_factory=dict)
    text: str = ""
    #: The ``[engine]`` (+ ``[operating_point]``) tables as an engine description, None if absent.
    engine: EngineDescription | None = None

    def entries(self):
        """``(where-in-mapping, table)`` of every mapped source channel."""
        for role, t in self.counters.items():
            yield f"counters.{role}", t
        for role, t in self.analog_channels.items():
            yield f"analog.channels.{role}", t
        for name, t in self.sampled.items():
            yield f"sampled.{name}", t


class MappedFileSource(Source):
    """Base of the file sources read through a mapping file (TDMS, CSV): their shared options."""

    options = (
        Option("--map", Path, "mapping file (TOML) from the file's channels to roles (docs/importing.md)",
               dest="mapping"),
        Option("--block-s", float, "data per block, s (default 0.1)", 0.1),
    )

    @classmethod
    def from_options(cls, path, *, mapping=None, block_s=0.1) -> MappedFileSource:
        """The source of ``path``; ``mapping`` (``--map``) is required."""
        if mapping is None:
            raise SourceError(f"{path}: importing {Path(path).suffix.lower()} needs --map MAP.toml "
                              "(docs/importing.md)")
        if not (isinstance(block_s, (int, float)) and math.isfinite(block_s) and block_s > 0):
            raise SourceError(f"--block-s must be > 0 s (got {block_s}); e.g. 0.1 for 100 ms blocks")
        return cls(path, mapping, block_s=block_s)


def _check_keys(where, table, allowed):
    if not isinstance(table, dict):
        raise SourceError(f"mapping: [{where}] must be a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise SourceError(f"mapping: unknown key(s) {', '.join(unknown)} in [{where}]; "
                          f"allowed: {', '.join(sorted(allowed))}")


def load_map(path) -> ImportMap:
    """Read and validate a mapping TOML file (errors name the offending table/key)."""
    try:
        text = open(path, encoding="utf-8").read()
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"mapping {path}: {exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SourceError(f"mapping {path}: not valid TOML: {exc}") from exc
    for section in ("counters", "analog", "sampled", "csv"):
        if section in data and not isinstance(data[section], dict):
            raise SourceError(f"mapping {path}: {section} = {data[section]!r} is a {type(data[section]).__name__}; "
                              f"[{section}] must be a table (docs/importing.md)")
    unknown = sorted(set(data) - {"counters", "analog", "sampled", "csv", *ENGINE_SECTIONS})
    if unknown:
        raise SourceError(f"mapping {path}: unknown section(s) {', '.join(unknown)}; "
                          f"known: counters, analog, sampled, csv, {', '.join(ENGINE_SECTIONS)}")
    m = ImportMap(text=text, csv=data.get("csv", {}))
    if any(k in data for k in ENGINE_SECTIONS):
        try:
            m.engine = EngineDescription.from_tables({k: data[k] for k in ENGINE_SECTIONS if k in data},
                                                     f"mapping {path}")
        except EngineFileError as exc:
            raise SourceError(str(exc)) from None
    for role, t in data.get("counters", {}).items():
        if role not in ("rev", "deg"):
            raise SourceError(f"mapping: counter role must be rev or deg, got {role!r}")
        _check_keys(f"counters.{role}", t, _COUNTER_KEYS)
        if t.get("kind", "edge_timestamp") not in ("edge_timestamp", "period"):
            raise SourceError(f"mapping: counters.{role}.kind must be edge_timestamp or period")
        m.counters[role] = t
    analog = dict(data.get("analog", {}))
    chans = analog.pop("channels", {})
    _check_keys("analog", analog, {"sample_rate_hz"})
    m.analog = analog
    for role, t in chans.items():
        if not ANALOG_ROLES.match(role):
            raise SourceError(f"mapping: analogue role {role!r} is not p_cyl<N>, p_man or cam")
        _check_keys(f"analog.channels.{role}", t, _ANALOG_KEYS)
        m.analog_channels[role] = t
    for name, t in data.get("sampled", {}).items():
        _check_keys(f"sampled.{name}", t, _SAMPLED_KEYS)
        kind = t.get("kind", "teeth")
        if kind not in ("teeth", "encoder") or (kind == "encoder" and name not in ("rev", "deg")):
            raise SourceError(f"mapping: sampled.{name}: kind must be 'teeth', or 'encoder' "
                              "with the name rev or deg")
        if "low" not in t or "high" not in t:
            raise SourceError(f"mapping: sampled.{name} needs the hysteresis thresholds low and high")
        m.sampled[name] = t
    if not (m.counters or m.analog_channels or m.sampled):
        raise SourceError(f"mapping {path}: maps nothing (no counters, analog.channels or sampled)")
    return m


def _prop(table, props, key, default):
    if key in table:
        return table[key]
    if key in props:
        return props[key]
    return default


def build_blocks(m: ImportMap, read, *, block_s: float = 0.1, origin: str = "file") -> list:
    """Raw blocks of every mapped channel, sorted by time.

    Parameters
    ----------
    m : ImportMap
    read : callable
        ``read(where, table) -> (values ndarray, properties dict, sample_rate_hz or None)``;
        raises :class:`SourceError` when the channel is absent.
    block_s : float
        Data per block, s.
    """
    out = []
    trigger = None
    # counters: unwrap with the first counter's first value as the time origin
    for role in ("rev", "deg"):
        if role not in m.counters:
            continue
        t = m.counters[role]
        v, props, _ = read(f"counters.{role}", t)
        if v.dtype.kind not in "ui" or v.dtype.itemsize > 4 or (v.size and v.min() < 0):
            raise SourceError(f"{origin}: counters.{role}: channel has dtype {v.dtype}, expected "
                              "unsigned integer counter ticks (uint32)")
        ticks = v.astype(np.uint32)
        kind = CounterKind.PERIOD if t.get("kind") == "period" else CounterKind.EDGE_TIMESTAMP
        tb = float(_prop(t, props, "timebase_hz", 0.0))
        if not tb > 0 or not math.isfinite(tb):
            raise SourceError(f"{origin}: counters.{role}: no timebase_hz in the mapping or the "
                              "channel properties")
        bits = int(_prop(t, props, "bits", 32))
        if kind == CounterKind.PERIOD:
            cum = np.concatenate([[0], np.cumsum(ticks.astype(np.int64))[:-1]])
        else:
            if trigger is None:
                trigger = int(ticks[0])
            d = np.mod(ticks.astype(np.int64) - trigger, 1 << bits)
            cum = np.concatenate([[d[0]], d[0] + np.cumsum(np.mod(np.diff(ticks.astype(np.int64)), 1 << bits))])
        t_s = cum / tb
        for a, b in _splits(t_s, block_s):
            out.append(CounterBlock(role, kind, tb, bits, a, ticks[a:b].copy(), float(t_s[a])))
    if m.analog_channels:
        chans, cols, fs_found = [], [], []
        for role, t in m.analog_channels.items():
            v, props, fs = read(f"analog.channels.{role}", t)
            if v.dtype != np.int16:
                raise SourceError(f"{origin}: analog.channels.{role}: channel has dtype {v.dtype}, "
                                  "expected raw int16 ADC codes (log the DAQmx raw data, not scaled "
                                  "values)")
            sc = {k: float(_prop(t, props, k, dflt)) for k, dflt in _SCALE_KEYS.items()}
            chans.append(AnalogChannel(role, str(_prop(t, props, "unit", props.get("unit_string", ""))),
                                       sc["volts_per_code"], sc["volts_offset"], sc["unit_per_volt"],
                                       sc["unit_offset"], str(_prop(t, props, "sensor", ""))))
            cols.append(v)
            fs_found.append(fs)
        fs = m.analog.get("sample_rate_hz") or next((f for f in fs_found if f), None)
        if fs and not (math.isfinite(float(fs)) and float(fs) > 0):
            raise SourceError(f"{origin}: analog: sample_rate_hz is {fs}; it must be > 0 Hz")
        if not fs:
            raise SourceError(f"{origin}: analog: no sample_rate_hz in the mapping and no "
                              "wf_increment property on the channels")
        if len({c.shape[0] for c in cols}) != 1:
            raise SourceError(f"{origin}: analog channels differ in length "
                              f"({', '.join(str(c.shape[0]) for c in cols)} samples)")
        codes = np.ascontiguousarray(np.stack(cols, axis=1))
        per = max(1, int(round(block_s * fs)))
        for a in range(0, codes.shape[0], per):
            out.append(AnalogBlock(tuple(chans), float(fs), a, codes[a:a + per].copy(), a / fs))
    for name, t in m.sampled.items():
        v, props, fs = read(f"sampled.{name}", t)
        if v.dtype.kind not in "uif":
            raise SourceError(f"{origin}: sampled.{name}: dtype {v.dtype} is not numeric")
        fs = float(t.get("sample_rate_hz") or fs or 0.0)
        if not (fs > 0 and math.isfinite(fs)):
            raise SourceError(f"{origin}: sampled.{name}: no sample rate (sample_rate_hz, "
                              "wf_increment or a time column)")
        edges = extract_edges(v, fs, float(t["low"]), float(t["high"]), level=t.get("level"),
                              falling=bool(t.get("falling", False)))
        timer = float(t.get("timer_hz", 80e6))
        if not (timer > 0 and math.isfinite(timer)):
            raise SourceError(f"{origin}: sampled.{name}: timer_hz is {timer}; it must be > 0 Hz")
        gap = find_gaps(edges, int(t.get("missing", 2)))
        for a, b in _splits(edges, block_s):
            if t.get("kind", "teeth") == "teeth":
                out.append(tooth_block(edges[a:b], gap[a:b], channel=name,
                                       teeth=int(t.get("teeth", 60)), missing=int(t.get("missing", 2)),
                                       timer_hz=timer, first_tooth=a))
            else:
                out.append(counter_block(edges[a:b], channel=name, timebase_hz=timer, first_edge=a))
    out.sort(key=lambda blk: blk.time_s)
    return out


def _splits(t_s, block_s):
    """``(start, stop)`` index ranges of about ``block_s`` each."""
    if t_s.size == 0:
        return []
    k = np.floor((t_s - t_s[0]) / block_s).astype(np.int64)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(k)) + 1])
    stops = np.concatenate([starts[1:], [t_s.size]])
    return list(zip(starts.tolist(), stops.tolist()))
