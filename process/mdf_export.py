"""ASAM MDF4 export of a recording (``crankpress export --format mdf4``), with asammdf.

:func:`export_mdf4` writes what the given MCAP file holds into one MDF 4.10 file
(docs/mdf4.md has the layout): the raw channels of a raw recording on time masters
(counter and tooth timestamps as the counter's ticks, ADC samples as their codes with the
channel's linear scaling attached as the MDF conversion), the derived traces of a processed
one on crank-angle masters (sync type angle, the angle continuous over the recording:
``720 cycle + theta``), its per-cycle figures as one channel group per cylinder on the cycle
number, and the recording's metadata as JSON in the header comment. A processed file holds
no raw data (its raw recording does): it exports its derived data only.

The file is written block by block (each topic's blocks are gathered to about
:data:`FLUSH_BYTES` and appended to their channel group), so memory stays bounded by a few
such buffers whatever the length of the recording.
"""

from __future__ import annotations

import dataclasses
import json
import time
import xml.etree.ElementTree as ET
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..recording import blocks as B
from ..recording.info import ADC_TOPIC, TOOTH_PREFIX, RecordingInfo
from ..recording.output import OutputKind, atomic_output, check_output
from ..recording.reader import open_recording
from .can_results import ResultsCanError, figure_encoding
from .derived import sha256_of
from .edges import counter_origin_from_metadata, edges_init, edges_step
from .state import evolve
from .tooth_map import origin_ticks

__all__ = ["export_mdf4", "unit_of", "CYCLE_FIELDS", "CAN_PAYLOAD_BYTES", "FLUSH_BYTES", "MDF_VERSION", "WHAT"]

#: The MDF version written (4.10: deflate-compressed data blocks; read by every current MDF4 tool).
MDF_VERSION = "4.10"
#: Bytes of samples a channel group gathers before they are appended to the file.
FLUSH_BYTES = 8 << 20
#: What the output is, in the output-safety messages ("crankpress never overwrites an MDF4 file").
WHAT = OutputKind.MDF4
#: Bytes of the ``data`` channel of a CAN frame group (CAN FD's largest payload; classic frames zero-padded).
CAN_PAYLOAD_BYTES = 64
#: The :class:`~crankpress.recording.blocks.CycleMetrics` fields of a per-cycle group, in the
#: block's order: every numeric field (``cycle`` is the group's master; ``source``, the text
#: "measured" or the model's name, is the group's comment).
CYCLE_FIELDS = tuple(f.name for f in dataclasses.fields(B.CycleMetrics) if f.name not in ("cycle", "source"))

#: Units of the kinematics' and set points' names, which are no per-cycle figure (longest ending first).
_TRACE_UNITS = (("_rad_s2", "rad/s^2"), ("_rad_s", "rad/s"), ("_rpm", "rpm"), ("_nm", "N*m"))
#: The unit of a name without one: a count, an index, a ratio, a class, a bit set.
_DIMENSIONLESS = "1"


def unit_of(name: str) -> str:
    """The unit of a crankpress field name: a per-cycle figure's is the one the results bus gives
    it (:func:`crankpress.process.can_results.figure_encoding`, by the unit its name ends in),
    a trace's by its ending (``omega_rad_s`` -> ``rad/s``); ``"1"`` for a count, class or ratio.

    Examples
    --------
    >>> unit_of("pmax_bar"), unit_of("dpdtheta_max_bar_deg"), unit_of("alpha_rad_s2"), unit_of("flags")
    ('bar', 'bar/deg', 'rad/s^2', '1')
    """
    for ending, unit in _TRACE_UNITS:
        if name.endswith(ending):
            return unit
    try:
        return figure_encoding(name).unit or _DIMENSIONLESS
    except ResultsCanError:
        return _DIMENSIONLESS


@dataclasses.dataclass
class _Column:
    name: str
    unit: str
    comment: str = ""
    conversion: dict | None = None


class _Group:
    """One MDF channel group filled block by block: gathers samples to :data:`FLUSH_BYTES`,
    then appends them (the first time with :meth:`MDF.append`, after that :meth:`MDF.extend`)."""

    def __init__(self, mdf: Any, acq_name: str, comment: str, master: tuple[str, int], columns: list[_Column]) -> None:
        self.mdf, self.acq_name, self.comment, self.master, self.columns = mdf, acq_name, comment, master, columns
        self.index: int | None = None
        self.parts: list[list[np.ndarray]] = []
        self.size = 0
        self.samples = 0

    def add(self, master: np.ndarray, values: list[np.ndarray]) -> None:
        if len(values) != len(self.columns):
            raise ValueError(f"channel group {self.acq_name!r}: {len(values)} columns, expected {len(self.columns)}")
        if not master.shape[0]:
            return
        self.parts.append([master, *values])
        self.size += sum(a.nbytes for a in self.parts[-1])
        self.samples += int(master.shape[0])
        if self.size >= FLUSH_BYTES:
            self.flush()

    def flush(self) -> None:
        if not self.parts:
            return
        arrays = [np.ascontiguousarray(np.concatenate(col)) for col in zip(*self.parts, strict=True)]
        self.parts, self.size = [], 0
        if self.index is None:
            from asammdf import Signal

            signals = [Signal(samples=a, timestamps=arrays[0], name=c.name, unit=c.unit, comment=c.comment,
                              conversion=c.conversion, master_metadata=self.master)
                       for c, a in zip(self.columns, arrays[1:], strict=True)]
            self.mdf.append(signals, acq_name=self.acq_name, comment=self.comment, common_timebase=True)
            self.index = len(self.mdf.groups) - 1
        else:
            self.mdf.extend(self.index, [(a, None) for a in arrays])


def _group_name(topic: str) -> str:
    """A topic's channel group name: ``/derived/merged`` -> ``merged``, ``/model/merged`` -> ``model merged``."""
    parts = topic.strip("/").split("/")
    return " ".join(parts[1:] if parts[0] == "derived" else parts)


def _linear(ch: B.AnalogChannel) -> dict:
    """The MDF linear conversion (``phys = a raw + b``) of an ADC channel's scaling."""
    return {"a": ch.volts_per_code * ch.unit_per_volt, "b": ch.volts_offset * ch.unit_per_volt + ch.unit_offset}


class _Exporter:
    """The channel groups of one export, one per topic (per cylinder for the per-cycle figures)."""

    def __init__(self, mdf: Any, info: RecordingInfo) -> None:
        from asammdf.blocks import v4_constants as v4c

        self.mdf, self.info = mdf, info
        self.time = ("time", v4c.SYNC_TYPE_TIME)
        self.angle = ("crank_angle", v4c.SYNC_TYPE_ANGLE)
        self.cycle = ("cycle", v4c.SYNC_TYPE_INDEX)
        self.groups: dict[tuple, _Group] = {}
        self.edges = edges_init(counter_origin_from_metadata(info.metadata))
        self.teeth: dict[str, tuple[int, int]] = {}  # wheel -> (last raw tick, its absolute tick)
        self.axis = info.angle_axis
        self.adc_rows = 0
        self.skipped: dict[str, int] = {}
        self.lost_edges: dict[str, int] = {}
        self.cylinders = list(info.provenance.get("indicated_cylinders") or [])

    def group(self, key: tuple, acq_name: str, comment: str, master: tuple[str, int], columns: list[_Column]) -> _Group:
        g = self.groups.get(key)
        if g is None:
            g = self.groups[key] = _Group(self.mdf, acq_name, comment, master, columns)
        return g

    def add(self, topic: str, block: object) -> None:
        if isinstance(block, B.AnalogBlock) and topic == ADC_TOPIC:
            self._adc(block)
        elif isinstance(block, B.CounterBlock):
            self._counter(topic, block)
        elif isinstance(block, B.ToothBlock):
            self._tooth(topic, block)
        elif isinstance(block, B.CanFrameBlock):
            self._can(topic, block)
        elif isinstance(block, B.Setpoint):
            g = self.group((topic,), "setpoint", f"{topic}: the test bed's set points (mode in the header's metadata)",
                           self.time, [_Column("speed_rpm", "rpm"), _Column("load_nm", "N*m")])
            g.add(np.array([block.time_s]), [np.array([block.speed_rpm]), np.array([block.load_nm])])
        elif isinstance(block, B.Kinematics):
            self._kinematics(topic, block)
        elif isinstance(block, B.CylinderPressure):
            self._pressure(topic, block)
        elif isinstance(block, B.MergedPressure):
            n = block.pressure_bar.shape[0]
            g = self.group((topic,), _group_name(topic), f"{topic}: the merged trace",
                           self.angle, [_Column("cycle", "1"), _Column("pressure_merged_bar", "bar")])
            g.add(block.theta0_deg + block.step_deg * np.arange(n), [np.full(n, block.cycle, np.int64),
                                                                      np.asarray(block.pressure_bar, np.float64)])
        elif isinstance(block, B.CycleMetrics):
            self._cycle(topic, block)
        elif isinstance(block, B.MisfireCheck):
            names = ("cycle", "cylinder", "roughness", "threshold", "misfire", "time_s")
            g = self.group((topic,), "misfire", f"{topic}: misfire check of every firing (MisfireClass: 0 fired, "
                           "1 misfire, 2 unrated), on the angle of its firing TDC", self.angle,
                           [_Column(n, unit_of(n)) for n in names])
            g.add(np.array([block.firing_tdc_deg]), [np.array([getattr(block, n)]) for n in names])
        else:
            self.skipped[topic] = self.skipped.get(topic, 0) + 1

    def _adc(self, b: B.AnalogBlock) -> None:
        n = len(b)
        if self.axis is not None:  # an angle-domain import: its rows lie on the file's crank-angle axis
            ax = self.axis
            k, i = np.divmod(np.arange(b.first_sample, b.first_sample + n), ax.rows_per_cycle)
            master, axis_name = 720.0 * (ax.first_cycle + k) + ax.first_deg + i * ax.step_deg, self.angle
            where = "on the export's crank-angle axis (720 cycle + theta, deg)"
        else:
            master = np.arange(b.first_sample, b.first_sample + n) / b.sample_rate_hz
            axis_name, where = self.time, f"sampled at {b.sample_rate_hz:g} Hz"
        cols = [_Column(ch.name, ch.unit, f"{ch.sensor}; raw = ADC code ({b.codes.dtype}), physical = "
                        "(code volts_per_code + volts_offset) unit_per_volt + unit_offset", _linear(ch))
                for ch in b.channels]
        g = self.group((ADC_TOPIC,), "adc", f"{ADC_TOPIC}: ADC samples as recorded, {where}", axis_name, cols)
        g.add(master, [b.codes[:, j] for j in range(b.codes.shape[1])])
        self.adc_rows += n

    def _counter(self, topic: str, b: B.CounterBlock) -> None:
        expected = (self.edges.next_edge or {}).get(b.channel, 0)
        if b.first_edge > expected:  # lost blocks: the edges that arrived keep their times (unwrapped across the gap)
            self.lost_edges[topic] = self.lost_edges.get(topic, 0) + b.first_edge - expected
            self.edges = evolve(self.edges, next_edge={**(self.edges.next_edge or {}), b.channel: b.first_edge})
        self.edges, e = edges_step(self.edges, b)
        g = self.group((topic,), f"encoder {b.channel}", f"{topic}: {b.kind.name.lower()} counter, {b.bits} bit at "
                       f"{b.timebase_hz:g} Hz; time = unwrapped ticks since the start trigger / timebase",
                       self.time, [_Column(f"{b.channel}_ticks", "ticks", _with_properties(
                                       "the counter value as latched", timebase_hz=b.timebase_hz, bits=b.bits)),
                                   _Column(f"{b.channel}_edge", "1", "edge number (0 = the first)")])
        g.add(e.seconds(), [np.asarray(b.ticks), np.arange(b.first_edge, b.first_edge + len(b), dtype=np.int64)])

    def _tooth(self, topic: str, b: B.ToothBlock) -> None:
        wheel = topic[len(TOOTH_PREFIX):] if topic.startswith(TOOTH_PREFIX) else b.channel
        if not len(b):
            return
        raw = np.asarray(b.ticks).astype(np.int64)
        if wheel not in self.teeth:  # the first tooth lies time_s after ADC sample 0, as the tooth path places it
            self.teeth[wheel] = (int(raw[0]), origin_ticks(b.time_s, b.timer_hz))
        last_raw, last_abs = self.teeth[wheel]
        ticks = last_abs + np.cumsum(np.diff(np.concatenate([[last_raw], raw])) % (1 << b.bits))
        self.teeth[wheel] = (int(raw[-1]), int(ticks[-1]))
        g = self.group((topic,), f"teeth {wheel}", f"{topic}: {b.wheel.name} wheel, {b.bits} bit timer at "
                       f"{b.timer_hz:g} Hz; time = unwrapped ticks / timer_hz on the ADC's time axis", self.time,
                       [_Column(f"{wheel}_ticks", "ticks", "the timer value as latched"),
                        _Column(f"{wheel}_gap", "1", "1: the first tooth after a gap"),
                        _Column(f"{wheel}_tooth", "1", "tooth number (0 = the first recorded)")])
        g.add(ticks / b.timer_hz, [np.asarray(b.ticks), np.asarray(b.gap),
                                   np.arange(b.first_tooth, b.first_tooth + len(b), dtype=np.int64)])

    def _can(self, topic: str, b: B.CanFrameBlock) -> None:
        n = len(b)
        dlc = np.asarray(b.dlc, np.int64)
        if not n:
            return
        if dlc.max() > CAN_PAYLOAD_BYTES:
            raise ValueError(f"{topic}: a CAN frame longer than {CAN_PAYLOAD_BYTES} bytes (dlc {dlc.max()})")
        data = np.zeros((n, CAN_PAYLOAD_BYTES), np.uint8)
        start = np.cumsum(dlc) - dlc
        row = np.repeat(np.arange(n), dlc)
        data[row, np.arange(row.size) - np.repeat(start, dlc)] = b.data
        g = self.group((topic,), f"can {topic.rsplit('/', 1)[-1]}", f"{topic}: the CAN frames as received; time = "
                       "receive time on the receiver's clock since the stream's first frame", self.time,
                       [_Column("arbitration_id", "1", "11 or 29 bit identifier"), _Column("dlc", "byte"),
                        _Column("is_fd", "1"), _Column("is_extended", "1", "1: a 29-bit identifier"),
                        _Column("data", "1", f"the payload, zero-padded to {CAN_PAYLOAD_BYTES} bytes")])
        g.add(np.asarray(b.timestamp_s, np.float64), [np.asarray(b.arbitration_id), np.asarray(b.dlc),
                                                       np.asarray(b.is_fd), np.asarray(b.is_extended), data])

    def _kinematics(self, topic: str, b: B.Kinematics) -> None:
        names = ("t_s", "omega_rad_s", "alpha_rad_s2", "omega_raw_rad_s", "alpha_raw_rad_s2")
        g = self.group((topic,), "kinematics", f"{topic}: crank kinematics on the angle grid (omega, alpha "
                       "order-filtered; *_raw before the filter), angle continuous over the recording", self.angle,
                       [_Column("segment", "1", "run of consecutive valid revolutions"),
                        *(_Column(n, unit_of(n)) for n in names)])
        theta = (b.first_index + np.arange(len(b))) * b.step_deg + b.frame_offset_deg
        g.add(theta, [np.full(len(b), b.segment, np.int64), *(np.asarray(getattr(b, n), np.float64) for n in names)])

    def _pressure(self, topic: str, b: B.CylinderPressure) -> None:
        p = np.asarray(b.pressure_bar, np.float64)
        cyl = self.cylinders if len(self.cylinders) == p.shape[1] else list(range(1, p.shape[1] + 1))
        g = self.group((topic,), _group_name(topic), f"{topic}: pegged absolute cylinder pressure "
                       f"of cylinders {cyl}", self.angle,
                       [_Column("cycle", "1"), *(_Column(f"pressure_cyl{c}_bar", "bar") for c in cyl)])
        n = p.shape[0]
        g.add(b.theta0_deg + b.step_deg * np.arange(n), [np.full(n, b.cycle, np.int64),
                                                          *(p[:, j] for j in range(p.shape[1]))])

    def _cycle(self, topic: str, b: B.CycleMetrics) -> None:
        g = self.group((topic, b.cylinder), f"{_group_name(topic)} cylinder {b.cylinder}",
                       f"{topic}: per-cycle figures of cylinder {b.cylinder} (CycleMetrics, source {b.source}); "
                       "flags = CycleFlag bits, combustion = CombustionClass", self.cycle,
                       [_Column(n, unit_of(n)) for n in CYCLE_FIELDS])
        g.add(np.array([b.cycle], np.int64), [np.array([getattr(b, n)]) for n in CYCLE_FIELDS])

    def close(self) -> None:
        for g in self.groups.values():
            g.flush()


def _with_properties(text: str, **properties: float) -> str:
    """An MDF4 channel comment (``CNcomment``): ``text`` and ``properties`` as its ``common_properties``,
    which crankpress's MDF4 import reads like a TDMS channel's properties (a counter's ``timebase_hz``)."""
    root = ET.Element("CNcomment")
    ET.SubElement(root, "TX").text = text
    props = ET.SubElement(root, "common_properties")
    for name, value in properties.items():
        ET.SubElement(props, "e", name=name, type="integer" if isinstance(value, int) else "float").text = repr(value)
    return ET.tostring(root, encoding="unicode")


def _kind_of(info: RecordingInfo) -> str:
    """The header's ``kind`` of a recording: ``prediction`` (a ``crankpress predict`` output, which holds
    the measured ``/derived/merged`` too), its source's kind (``encoder``, ``tooth_wheel`` ...), else
    ``processed``."""
    if info.is_prediction:
        return "prediction"
    return info.kind.value if info.kind is not None else "processed"


def _header_comment(info: RecordingInfo, metadata: dict, src: Path, sha256: str) -> str:
    """The MDF4 HD comment: TX = the metadata as one line of JSON; common_properties the key facts."""
    doc = {"exported_by": f"crankpress {__version__}", "source_file": src.name, "source_sha256": sha256,
           "kind": _kind_of(info), "metadata": metadata}
    root = ET.Element("HDcomment")
    ET.SubElement(root, "TX").text = json.dumps(doc, sort_keys=True, allow_nan=True)
    common = ET.SubElement(root, "common_properties")
    props = {"source_file": src.name, "source_sha256": sha256, "exported_by": doc["exported_by"]}
    props.update({k: json.dumps(metadata[k], sort_keys=True) for k in ("engine", "test_point", "provenance", "warnings")
                  if k in metadata})
    for name, value in props.items():
        ET.SubElement(common, "e", name=name).text = str(value)
    return ET.tostring(root, encoding="unicode")


def export_mdf4(src: str | Path, dst: str | Path, *, overwrite: bool = False) -> str:
    """Write the recording ``src`` (raw or processed MCAP) as the MDF4 file ``dst``.

    The layout (channel groups, names, units, masters) is in docs/mdf4.md; the file appears
    only when complete (:mod:`crankpress.recording.output`).

    Parameters
    ----------
    src : path
        A crankpress recording: raw (its raw channels are written), processed (its derived
        traces and per-cycle figures) or a prediction (its ``/model/`` figures).
    dst : path
        The MDF4 file to create (``.mf4``).
    overwrite : bool
        Replace an existing ``dst``.

    Returns
    -------
    str
        A one-paragraph summary: the channel groups and their samples, what was not exported.

    Raises
    ------
    OutputExistsError, OutputIsInputError
        ``dst`` exists (without ``overwrite``) or is ``src``.
    RecordingError
        ``src`` is not a readable crankpress recording.
    """
    src, dst = Path(src), Path(dst)
    check_output(dst, inputs=(src,), overwrite=overwrite, what=WHAT)
    start = time.perf_counter()
    rec = open_recording(src)
    info = RecordingInfo.from_recording(rec)
    sha256 = sha256_of(src)
    from asammdf import MDF

    mdf = MDF(version=MDF_VERSION)
    try:
        mdf.header.comment = _header_comment(info, rec.metadata, src, sha256)
        # a recording's times count from its trigger and it stores no wall-clock time: the header starts at the
        # Unix epoch rather than at the moment of export (asammdf's default), which a reader would take for the
        # measurement's start; the moment of export is in the file history block asammdf writes
        mdf.header.start_time = datetime(1970, 1, 1, tzinfo=timezone.utc)
        ex = _Exporter(mdf, info)
        wanted = [t.topic for t in rec.topics() if not t.topic.startswith("/truth/")]
        truth = [t.topic for t in rec.topics() if t.topic.startswith("/truth/")]
        for topic, _, block in rec.iter_messages(wanted):
            ex.add(topic, block)
        ex.close()
        with atomic_output(dst, inputs=(src,), overwrite=overwrite, what=WHAT) as tmp, open(tmp, "wb+") as f:
            mdf.save(f, compression=1)
    finally:
        mdf.close()
    groups = "; ".join(f"{g.acq_name} ({len(g.columns)} channels x {g.samples} sample{'s' * (g.samples != 1)} on "
                       f"{g.master[0]})" for g in ex.groups.values())
    notes = []
    if info.is_processed or info.is_prediction:
        raw = info.provenance.get("source_recording")
        notes.append(f"{'a prediction' if info.is_prediction else 'a processed file'} holds no raw data: the raw "
                     f"channels are in its raw recording {raw or '(not named)'}; export that file for them")
    if truth:
        notes.append(f"the simulator's truth ({', '.join(truth)}) is not exported")
    if ex.lost_edges:
        notes.append("edges lost in the recording (the edge numbers jump there): "
                     + ", ".join(f"{t} {n}" for t, n in sorted(ex.lost_edges.items())))
    if ex.skipped:
        notes.append("not exported: " + ", ".join(f"{t} ({n} messages)" for t, n in sorted(ex.skipped.items())))
    size_mb = dst.stat().st_size / 1e6
    if info.is_prediction:
        words = "a prediction"
    elif info.is_processed or info.kind is None:
        words = "a processed recording" if info.is_processed else "a recording"
    else:
        words = f"a raw {info.kind.value.replace('_', '-')} recording"
    return (f"wrote {dst} (MDF {MDF_VERSION}, {size_mb:.1f} MB, in {time.perf_counter() - start:.1f} s) from "
            f"{src.name} ({words}): {len(ex.groups)} channel groups: {groups or 'none (no data)'}"
            + "".join(f"; {n}" for n in notes) + ".")

