"""Import ASAM MDF recordings (``.mf4``, ``.mdf``) through a mapping file (asammdf, optional extra).

``crankpress import RUN.mf4 --map MAP.toml -o RUN.mcap``. The mapping
(:mod:`crankpress.acquire.import_map`, docs/importing.md) names each role's channel:
``channel = "name"``, with ``group = "..."`` (the channel group's acquisition name, its
source's name, or its 0-based index) or ``channel = "name\\group"`` when the name repeats
across groups. Every channel is read on its own group's master:

* a **time master** (s): counter ticks are read raw (the timebase from a mapping's
  ``timebase_hz``, the channel's properties, or a linear conversion of the ticks to s; the
  width from its bit count); analogue and sampled channels take their sample rate from the
  master, whose steps must be uniform (within 1 % of their mean; the rate is read to 12
  significant digits, what float64 time stamps resolve of it);
* an **angle master** (sync type angle): an angle-domain recording, imported by the
  ``angle`` source through an ``[angle]`` mapping (:mod:`~crankpress.acquire.angle_import`,
  which reads the channels through :class:`MdfTable`).

Analogue values: raw int16 codes under no conversion take their scaling from the mapping,
else from the channel's properties; under a linear conversion they are recorded as codes with
the conversion folded into ``volts_per_code``/``volts_offset`` (lossless, like a TDMS DAQmx
linear chain); any other conversion, or other raw types, gives the physical (converted)
values as float64. ``values = "raw"`` or ``"physical"`` in a channel's table chooses.
Channel properties are the ``<common_properties>`` of the channel's comment (MDF4 XML).
"""

from __future__ import annotations

import contextlib
import fnmatch
import logging
import math
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .import_map import (
    START_S,
    TIME_UNITS,
    UNIFORM_STEP_TOL,
    ImportMap,
    MappedFileSource,
    build_blocks,
    load_map,
    mapped_sensors_metadata,
)
from .sources import SourceError

__all__ = ["MdfSource", "MdfFile", "MdfTable", "MDF_SUFFIXES", "open_mdf", "master_rate_hz"]

#: File suffixes of MDF files (MDF4 ``.mf4``; ``.mdf`` of any version).
MDF_SUFFIXES = (".mf4", ".mdf")
#: Significant digits a rate taken from float64 time stamps is read to.
RATE_DIGITS = 12
_SYNC_TIME, _SYNC_ANGLE = 1, 2
_SYNC_NAMES = {0: "none", 1: "time", 2: "angle", 3: "distance", 4: "index"}
_VALUES = ("raw", "physical")
_MAPPING_SCALE_KEYS = ("volts_per_code", "volts_offset")


@contextlib.contextmanager
def _quiet_asammdf() -> Iterator[None]:
    """asammdf logs its own errors and leaves half-built objects whose ``__del__`` fails (collect
    them inside, :func:`_collect`); the import reports one clear error instead."""
    log = logging.getLogger("asammdf")
    level, hook = log.level, sys.unraisablehook
    log.setLevel(logging.CRITICAL)
    sys.unraisablehook = lambda _u: None
    try:
        yield
    finally:
        log.setLevel(level)
        sys.unraisablehook = hook


def _collect() -> None:
    """Collect what a failed asammdf call left (inside :func:`_quiet_asammdf`, after the exception is gone)."""
    import gc

    gc.collect()


def open_mdf(path: str | Path) -> Any:
    """The ``asammdf.MDF`` of ``path``; a :class:`SourceError` naming the file when it is
    missing, not an MDF file, truncated or corrupt, or when asammdf is not installed."""
    path = Path(path)
    if not path.exists():
        raise SourceError(f"{path}: no such file")
    with open(path, "rb") as f:
        head = f.read(8)
    if head[:3] != b"MDF":
        raise SourceError(f"{path}: not an MDF file (it starts with {head!r}, an MDF file with b'MDF     '); "
                          "give an ASAM MDF recording (.mf4)")
    try:
        from asammdf import MDF
    except ImportError as exc:
        raise SourceError("MDF import needs asammdf; install it: pip install 'crankpress[mdf]'") from exc
    with _quiet_asammdf():  # raised outside, once the half-read file (held by the exception) is collected
        try:
            return MDF(str(path))
        except Exception as exc:  # asammdf raises MdfException, ValueError, struct.error ... on a bad file
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        _collect()
    raise SourceError(f"{path}: cannot be read as MDF ({why}): the file is truncated or corrupt; "
                      "save it again from the acquisition software")


def master_rate_hz(t: np.ndarray, where: str) -> float:
    """The sample rate of a uniform master ``t`` (s): the mean step's inverse to
    :data:`RATE_DIGITS` significant digits; a :class:`SourceError` naming ``where`` and the
    first sample whose step departs from the mean by more than
    :data:`~crankpress.acquire.import_map.UNIFORM_STEP_TOL`."""
    t = np.asarray(t, dtype=np.float64)
    if t.size < 2:
        raise SourceError(f"{where}: {t.size} sample(s), too few for a sample rate; map a channel of at least 2")
    step = float(t[-1] - t[0]) / (t.size - 1)
    if not (step > 0 and math.isfinite(step)):
        raise SourceError(f"{where}: its master does not increase (from {t[0]:.9g} to {t[-1]:.9g}); export the "
                          "channel on a time master that counts up")
    dt = np.diff(t)
    off = np.flatnonzero(np.abs(dt - step) > UNIFORM_STEP_TOL * step)
    if off.size:
        i = int(off[0]) + 1
        raise SourceError(f"{where}: the master steps by {dt[i - 1]:.9g} s into sample {i} (t = {t[i]:.9g} s), its "
                          f"mean step is {step:.9g} s: the samples are not uniform (a gap, a restart?); export the "
                          "channel at a fixed rate, or map its uniform part")
    return float(f"{1.0 / step:.{RATE_DIGITS}g}")


def _property_value(text: str | None, kind: str | None) -> object:
    s = (text or "").strip()
    if kind in (None, "integer", "unsignedInteger", "float", "decimal", "double"):
        for conv in (int, float):
            try:
                return conv(s)
            except ValueError:
                pass
    if kind == "boolean":
        return s.lower() in ("true", "1")
    return s


def comment_properties(comment: str) -> dict:
    """``name -> value`` of the ``<common_properties>`` ``<e>`` elements of an MDF4 XML comment
    (numbers as int or float); empty for a plain-text comment."""
    if "<" not in (comment or ""):
        return {}
    try:
        root = ET.fromstring(comment)
    except ET.ParseError:
        return {}
    return {e.get("name"): _property_value(e.text, e.get("type"))
            for e in root.iter("e") if e.get("name")}


@dataclass(frozen=True)
class _Where:
    """One channel of the file: group and channel index, its name and its group's label."""

    group: int
    index: int
    name: str
    label: str

    def __str__(self) -> str:
        return f"{self.name!r} (group {self.group}{', ' + repr(self.label) if self.label else ''})"


class MdfFile:
    """An open MDF file: its channels by name, their masters, properties and values.

    Parameters
    ----------
    path : str or Path
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.mdf = open_mdf(self.path)
        self.version = str(self.mdf.version)
        self.v4 = self.version >= "4"
        self._masters: dict[int, tuple] = {}
        self._signals: dict[tuple, Any] = {}
        self.channels: list[_Where] = []
        for gi, g in enumerate(self.mdf.groups):
            label = self._label(gi)
            master = self.mdf.masters_db.get(gi)
            for ci, ch in enumerate(g.channels):
                if ci != master:
                    self.channels.append(_Where(gi, ci, ch.name, label))
        if not any(int(g.channel_group.cycles_nr) for g in self.mdf.groups):
            self.mdf.close()
            raise SourceError(f"{self.path}: the MDF file holds no data (no channel group with samples); export the "
                              "recording again with its data")

    def _label(self, gi: int) -> str:
        cg = self.mdf.groups[gi].channel_group
        return str(getattr(cg, "acq_name", "") or getattr(cg, "comment", "") or "")

    def _group_names(self, gi: int) -> set[str]:
        cg = self.mdf.groups[gi].channel_group
        src = getattr(cg, "acq_source", None)
        names = {str(getattr(cg, "acq_name", "") or ""), str(getattr(src, "name", "") or ""),
                 str(getattr(src, "path", "") or ""), str(getattr(cg, "comment", "") or ""), str(gi)}
        return names - {""}

    def present(self) -> str:
        """Every channel of the file by group, for error messages."""
        by_group: dict[int, list[str]] = {}
        for w in self.channels:
            by_group.setdefault(w.group, []).append(w.name)
        return "; ".join(f"group {g}{' ' + repr(self._label(g)) if self._label(g) else ''}: {', '.join(n)}"
                         for g, n in by_group.items())

    def find(self, where: str, name: str, group: str | None = None) -> _Where:
        """The channel ``name`` (in ``group``, or ``"name\\group"``) that ``[where]`` maps; a
        :class:`SourceError` listing the channels present when it is missing or ambiguous."""
        hits = [w for w in self.channels if w.name == name]
        if not hits and group is None and "\\" in name:
            name, group = name.rsplit("\\", 1)
            hits = [w for w in self.channels if w.name == name]
        if group is not None:
            hits = [w for w in hits if group in self._group_names(w.group)]
        if len(hits) == 1:
            return hits[0]
        asked = f"{name!r}" + (f" in group {group!r}" if group is not None else "")
        if not hits:
            raise SourceError(f"{self.path}: mapped channel {asked} ({where}) is not in the file; map one of "
                              f"its channels: {self.present()}")
        raise SourceError(f"{self.path}: mapped channel {asked} ({where}) is in {len(hits)} groups: "
                          f"{', '.join(str(h) for h in hits)}; choose one with group = \"<acquisition name or "
                          f"index>\" or channel = \"{name}\\\\<group>\"")

    def master(self, gi: int) -> tuple[np.ndarray | None, str, int, str]:
        """``(values or None, name, sync type, unit)`` of group ``gi``'s master (None: no master)."""
        if gi not in self._masters:
            ci = self.mdf.masters_db.get(gi)
            if ci is None:
                self._masters[gi] = (None, "", _SYNC_TIME, "")
            else:
                ch = self.mdf.groups[gi].channels[ci]
                sig = self.signal(_Where(gi, ci, ch.name, self._label(gi)), raw=False)
                sync = int(getattr(ch, "sync_type", _SYNC_TIME)) if self.v4 else _SYNC_TIME
                self._masters[gi] = (np.asarray(sig.samples, dtype=np.float64), ch.name, sync, str(ch.unit or ""))
        return self._masters[gi]

    def signal(self, w: _Where, *, raw: bool) -> Any:
        """The asammdf ``Signal`` of channel ``w`` (raw values or converted), read once."""
        key = (w.group, w.index, raw)
        if key in self._signals:
            return self._signals[key]
        why = ""
        with _quiet_asammdf():
            try:
                # every sample with its invalidation flags (asammdf would drop the invalid ones): refused below
                sig = self.mdf.get(group=w.group, index=w.index, raw=raw, ignore_invalidation_bits=True)
            except Exception as exc:  # a damaged data block: zlib, struct, MdfException ...
                why = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            if why:
                _collect()
        if why:
            raise SourceError(f"{self.path}: channel {w} cannot be read ({why}): the file is truncated or corrupt; "
                              "save it again from the acquisition software")
        flags = sig.invalidation_bits
        bad = np.flatnonzero(np.asarray(flags if flags is not None else np.zeros(0, bool)))
        if bad.size:
            raise SourceError(f"{self.path}: channel {w}: {bad.size} samples are flagged invalid (the first is sample "
                              f"{int(bad[0])}); export the channel without invalid samples, or map another")
        self._signals[key] = sig
        return sig

    def properties(self, w: _Where) -> dict:
        """The channel's comment properties (``<common_properties>``) and its ``unit_string``."""
        ch = self.mdf.groups[w.group].channels[w.index]
        props = comment_properties(str(getattr(ch, "comment", "") or ""))
        conv = getattr(ch, "conversion", None)
        unit = str(ch.unit or "") or str(getattr(conv, "unit", "") or "")
        if unit:
            props.setdefault("unit_string", unit)
        return props

    def linear(self, sig: Any) -> tuple[str, tuple[float, float] | None]:
        """The conversion of a raw ``Signal``: ``("none", None)``, ``("linear", (a, b))``
        (physical = a * raw + b) or ``(name of another type, None)``."""
        conv = sig.conversion
        if conv is None:
            return "none", None
        from asammdf.blocks import v2_v3_constants as v3c
        from asammdf.blocks import v4_constants as v4c

        kind = int(conv.conversion_type)
        if self.v4:
            if kind == v4c.CONVERSION_TYPE_NON:
                return "none", None
            if kind == v4c.CONVERSION_TYPE_LIN:
                return "linear", (float(conv.a), float(conv.b))
            return str(v4c.CONVERSION_TYPE_TO_STRING.get(kind, kind)).lower(), None
        if kind == v3c.CONVERSION_TYPE_NONE:
            return "none", None
        if kind == v3c.CONVERSION_TYPE_LINEAR:
            return "linear", (float(conv.a), float(conv.b))
        return str(v3c.CONVERSION_TYPE_TO_STRING.get(kind, kind)).lower(), None


def _jsonable(value: object) -> object:
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


class MdfSource(MappedFileSource):
    """An MDF file (``.mf4``, ``.mdf``) as a source of raw blocks (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The MDF file.
    mapping : str, Path or ImportMap
        The mapping file (or an already loaded one).
    block_s : float
        Data per block, s.
    """

    name = "mdf"
    suffixes = MDF_SUFFIXES
    description = "ASAM MDF4 file (.mf4, .mdf), channels mapped to roles by --map (needs the mdf extra)"
    metadata_sections = ("mdf", "sensors")

    def __init__(self, path: str | Path, mapping: str | Path | ImportMap, *, block_s: float = 0.1) -> None:
        self.path = Path(path)
        self.map = mapping if isinstance(mapping, ImportMap) else load_map(mapping)
        if self.map.edges:
            raise SourceError(f"mapping: [edges.{next(iter(self.map.edges))}] is for edge lists in text exports; "
                              "an MDF file maps tick channels in [counters.*] or sampled signals in [sampled.*]")
        for where, t in self.map.entries():
            if "column" in t:
                raise SourceError(f"mapping: [{where}] column = {t['column']!r} names a text column; name the MDF "
                                  "channel with channel = \"...\" (and group = \"...\" if it repeats)")
            if "channel" not in t:
                raise SourceError(f"mapping: [{where}] needs the MDF channel's name; add channel = "
                                  "\"...\" (and group = \"...\" if the name repeats)")
            values = t.get("values")
            if values is not None and (not where.startswith("analog.") or values not in _VALUES):
                raise SourceError(f"mapping: [{where}] values = {values!r}; values applies to "
                                  "analogue channels ([analog.channels.*]); set \"raw\" or \"physical\" there, or "
                                  "remove it")
        self.block_s = block_s
        self.file = MdfFile(self.path)
        self._starts: dict[str, tuple[float, float]] = {}  # where -> (t0 s, rate Hz) of each sampled channel read
        self.duration_s = None

    def _channel(self, where: str, t: dict) -> _Where:
        return self.file.find(where, t["channel"], t.get("group"))

    def _plan(self, where: str, t: dict, w: _Where) -> dict:
        """How an analogue channel's values are read and scaled (for ``_read`` and the metadata)."""
        sig = self.file.signal(w, raw=True)
        kind, lin = self.file.linear(sig)
        raw_int16 = np.asarray(sig.samples).dtype == np.int16
        desc = "" if kind == "none" else (f"MDF conversion linear (a {lin[0]:.9g}, b {lin[1]:.9g})" if lin
                                          else f"MDF conversion {kind}")
        values = t.get("values")
        if any(k in t for k in _MAPPING_SCALE_KEYS):
            if values == "physical":
                raise SourceError(f"mapping: [{where}] gives volts_per_code/volts_offset and values = \"physical\"; "
                                  "a scaling applies to raw codes: remove one")
            note = f" (ignored: the mapping gives the scaling; {desc})" if desc else ""
            return {"source": "mapping", "raw": True, "stored": "raw", "scaling": note, "sig": sig}
        if values == "physical" or (values is None and kind != "none" and not (lin and raw_int16)):
            return {"source": "chain", "raw": False, "stored": "scaled float64", "scaling": desc, "sig": None}
        if kind == "none":
            return {"source": "none", "raw": True, "stored": "raw", "scaling": "", "sig": sig}
        if lin is None:
            raise SourceError(f"{self.path}: channel {w} ({where}) has a {kind} conversion, which is no scaling of "
                              "raw codes: record its physical values (values = \"physical\") or give "
                              "volts_per_code/volts_offset in the mapping")
        return {"source": "linear", "raw": True, "stored": "int16 codes" if raw_int16 else "raw", "scaling": desc,
                "volts_per_code": lin[0], "volts_offset": lin[1], "sig": sig}

    def _rate(self, where: str, w: _Where, n: int) -> float | None:
        """The channel's sample rate from its time master (None: no master); also checks that
        the analogue channels start at the same time and rate (a sampled signal may start apart:
        its edges are placed at its own start, :data:`~crankpress.acquire.import_map.START_S`)."""
        t, name, sync, unit = self.file.master(w.group)
        if sync == _SYNC_ANGLE:
            raise SourceError(f"{self.path}: channel {w} ({where}) lies on the angle master {name!r} (sync type "
                              "angle): an angle-domain recording; map it with an [angle] table (docs/importing.md, "
                              "\"Angle-domain exports\")")
        if t is None:
            return None
        if sync != _SYNC_TIME:
            raise SourceError(f"{self.path}: channel {w} ({where}) lies on a {_SYNC_NAMES.get(sync, sync)} master "
                              f"{name!r}; map channels on a time master (s) or an angle master")
        # a time master counts in s; DAQ software also writes ms, us or ns (the unit says so)
        scale = TIME_UNITS.get(unit.strip() or "s")
        if scale is None:
            raise SourceError(f"{self.path}: channel {w} ({where}) lies on the time master {name!r} in "
                              f"{unit!r}, not a time unit ({', '.join(TIME_UNITS)}); export the group on a time "
                              "master in s")
        t = t * scale
        fs = master_rate_hz(t[:n], f"{self.path}: channel {w} ({where}), master {name!r}")
        t0 = float(t[0])
        self._starts[where] = (t0, fs)
        for w0, (t00, fs0) in self._starts.items():
            if not (where.startswith("analog.") and w0.startswith("analog.")):
                continue
            if abs(t0 - t00) > 0.5 / max(fs, fs0):
                raise SourceError(f"{self.path}: channel {w} ({where}) starts at {t0:.9g} s, {w0} at {t00:.9g} s: "
                                  "the analogue channels must start together; export them over the same time")
            if fs != fs0:
                raise SourceError(f"{self.path}: channel {w} ({where}) is sampled at {fs:.9g} Hz, {w0} at {fs0:.9g} "
                                  "Hz: the analogue channels share one rate; export them at the same rate")
        return fs

    def _read(self, where: str, t: dict) -> tuple[np.ndarray, dict, float | None]:
        w = self._channel(where, t)
        props = {k: _jsonable(v) for k, v in self.file.properties(w).items()}
        if where.startswith("counters."):
            sig = self.file.signal(w, raw=True)
            values = np.asarray(sig.samples)
            props.setdefault("bits", int(getattr(sig, "bit_count", None) or 8 * values.dtype.itemsize))
            kind, lin = self.file.linear(sig)
            if "timebase_hz" not in props and lin is not None and lin[1] == 0 and lin[0] > 0:
                props["timebase_hz"] = float(f"{1.0 / lin[0]:.{RATE_DIGITS}g}")  # ticks -> s
            fs = None
        elif where.startswith("analog."):
            plan = self._plan(where, t, w)
            sig = plan["sig"] if plan["raw"] else self.file.signal(w, raw=False)
            values = np.asarray(sig.samples)
            if not plan["raw"]:
                values = values.astype(np.float64, copy=False) if values.dtype.kind in "uif" else values
                props.update(volts_per_code=1.0, volts_offset=0.0)
            elif plan["source"] == "linear":
                props.update(volts_per_code=plan["volts_per_code"], volts_offset=plan["volts_offset"])
            if plan["source"] in ("linear", "chain"):
                props["scaling"] = plan["scaling"]
            fs = self._rate(where, w, values.shape[0])
        else:
            values = np.asarray(self.file.signal(w, raw=False).samples)
            fs = self._rate(where, w, values.shape[0])
        if values.size == 0:
            raise SourceError(f"{self.path}: mapped channel {w} ({where}) is empty; map a channel that holds samples")
        if where in self._starts:
            props[START_S] = self._starts[where][0]
        return values, props, fs

    def _scaling_metadata(self) -> dict:
        from .import_map import scaling_source

        out = {}
        for role, t in self.map.analog_channels.items():
            where = f"analog.channels.{role}"
            try:
                w = self._channel(where, t)
                plan = self._plan(where, t, w)
            except SourceError:
                continue  # reported by blocks()
            props = self.file.properties(w)
            if plan["source"] in ("linear", "chain"):
                props["scaling"] = plan["scaling"]
            source = scaling_source(t, props) + (plan.get("scaling", "") if plan["source"] == "mapping" else "")
            stored = plan["stored"]
            if stored == "raw":
                dtype = np.asarray(plan["sig"].samples).dtype
                stored = "int16 codes" if dtype == np.int16 else f"{dtype.name} samples"
            if "quantise_step" in t:
                stored = f"int16 codes (quantised, step {t['quantise_step']})"
            out[role] = {"scaling": source, "stored": stored}
        return out

    def metadata(self) -> dict:
        hd = self.file.mdf.header
        header = {k: _jsonable(getattr(hd, k, None)) for k in ("author", "department", "project", "subject")
                  if getattr(hd, k, None)}
        comment = str(getattr(hd, "description", "") or getattr(hd, "comment", "") or "")  # the text of an XML one
        if comment:
            header["comment"] = comment
        props = comment_properties(str(getattr(hd, "comment", "") or ""))
        if props:
            header["properties"] = {str(k): _jsonable(v) for k, v in props.items()}
        start = getattr(hd, "start_time", None)
        if start is not None:
            header["start_time"] = str(start)
        sensors = mapped_sensors_metadata(self.map, self._read, self._scaling_metadata(), origin=str(self.path))
        return {"mdf": {"file": self.path.name, "version": self.file.version, "header": header,
                        "mapping": self.map.text}, "sensors": sensors}

    def blocks(self) -> Iterator:
        self._sampled_notes: list[str] = []
        yield from build_blocks(self.map, self._read, block_s=self.block_s, origin=str(self.path),
                                notes=self._sampled_notes, clock=self._clock)

    def _clock(self) -> str:
        """Where the analogue samples' time comes from: the first channel's time master and its unit."""
        role, t = next(iter(self.map.analog_channels.items()))
        w = self._channel(f"analog.channels.{role}", t)
        _, name, _, unit = self.file.master(w.group)
        said = f"it says {unit.strip()!r}" if unit.strip() else "it has no unit, read as s"
        return f"the unit of the time master {name!r} of channel {w} ({said})"

    def close(self) -> None:
        f = getattr(self, "file", None)
        if f is not None:
            f.mdf.close()


class MdfTable:
    """The channels of an angle-domain MDF file as the named columns
    :class:`~crankpress.acquire.angle_import.AngleSource` reads (its ``_Table`` interface).

    The angle column is the master (sync type angle) of the mapped channels, or a channel of
    angles. A master that counts up over several cycles (0 .. 720 N deg) is read as repeating
    cycles (each 720 deg span from its first angle on), like a long table whose angle restarts.
    """

    def __init__(self, path: Path, unit: str, cycle: float) -> None:
        self.path = Path(path)
        self.file = MdfFile(self.path)
        self.unit = unit  # the mapping's angle unit ([angle] unit)
        self.cycle = cycle  # one engine cycle in that unit
        self.text = None
        masters = {self.file.master(g)[1]: g for g in range(len(self.file.mdf.groups)) if self.file.master(g)[1]}
        self._masters = masters
        self.names = list(dict.fromkeys([*masters, *(w.name for w in self.file.channels)]))
        self._where: dict[str, _Where | int] = {}
        self._length: tuple[str, int] | None = None

    def where(self, row: int) -> str:
        """``sample N`` of a channel."""
        return f"sample {row}"

    def index(self, name: str, where: str) -> None:
        if name in self._masters and not any(w.name == name for w in self.file.channels):
            unit = self.file.master(self._masters[name])[3]
            if unit in ("deg", "rad") and unit != self.unit:
                raise SourceError(f"{self.path}: the angle master {name!r} counts in {unit}, the mapping reads "
                                  f"{self.unit}; set [angle] unit = \"{unit}\"")
            self._where[name] = self._masters[name]
            return
        w = self.file.find(where, name)
        _, master, sync, _ = self.file.master(w.group)
        if sync != _SYNC_ANGLE:
            raise SourceError(f"{self.path}: channel {w} ([{where}]) lies on the "
                              f"{_SYNC_NAMES.get(sync, sync)} master {master!r}, not an angle master: a time-domain "
                              "recording; map it with [counters]/[analog] tables (docs/importing.md, \"MDF4\")")
        self._where[name] = w

    def glob(self, pattern: str, where: str) -> list[str]:
        got = [w.name for w in self.file.channels if fnmatch.fnmatchcase(w.name, pattern)]
        if not got:
            raise SourceError(f"{self.path}: [{where}] columns = {pattern!r} matches no channel; name one of its "
                              f"channels: {self.file.present()}")
        return got

    def _column(self, name: str) -> np.ndarray:
        w = self._where[name]
        if isinstance(w, int):  # an angle master, read as repeating cycles
            theta = self.file.master(w)[0]
            assert theta is not None
            if theta.size > 1 and np.all(np.diff(theta) > 0) and theta[-1] - theta[0] >= self.cycle:
                k = np.floor((theta - theta[0]) / self.cycle + 1e-9)
                theta = theta - k * self.cycle
            return theta
        return np.asarray(self.file.signal(w, raw=False).samples, dtype=np.float64)

    def read(self, names: list[str]) -> dict:
        out = {}
        for n in dict.fromkeys(names):
            v = self._column(n)
            if self._length is None:
                self._length = (n, v.shape[0])
            elif v.shape[0] != self._length[1]:
                raise SourceError(f"{self.path}: channel {n!r} has {v.shape[0]} samples, {self._length[0]!r} "
                                  f"{self._length[1]}: map channels of one angle master")
            out[n] = v
        return {n: out[n] for n in names}
