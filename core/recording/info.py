"""What a recording is, parsed once: :class:`RecordingInfo`.

Every command that reads a recording (``process``, ``view``, ``tdc``, ``record --process``)
takes these facts from one :class:`RecordingInfo`, built from a file
(:meth:`RecordingInfo.from_recording`, :func:`read_info`) or handed over by a live source
(:meth:`RecordingInfo.from_metadata`): its :class:`RecordingKind` (declared by the source
that wrote it in ``metadata["source"]["kind"]``), its channels, its engine
(:class:`~crankpress.engine_description.EngineDescription`, with its
:class:`~crankpress.engine_description.EngineSource`), its test point and provenance.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..engine_description import DEFAULT_ORIGIN, EngineDescription, EngineSource
from ..wording import shell_word

if TYPE_CHECKING:
    from .reader import Recording

__all__ = ["RecordingKind", "RecordingInfo", "AngleAxis", "ANGLE_SECTION", "read_info", "analog_channel_names",
           "CYLINDER_CHANNEL", "MANIFOLD_CHANNEL", "EXHAUST_CHANNEL", "ADC_TOPIC", "ENCODER_TOPICS", "TOOTH_PREFIX",
           "RAW_PREFIX", "MODEL_PREFIX", "PREDICTED_MERGED_TOPIC", "PREDICTED_CYCLES_TOPIC",
           "EVENTS_TOPIC", "OUTSIDE_VALIDITY_KIND", "IMPLAUSIBLE_KIND",
           "SOURCE_DURATION_KEY", "WARNINGS_SECTION", "block_span_s", "missing_data"]

#: Cylinder pressure channel names: ``p_cyl<N>``, N the 1-based cylinder number.
CYLINDER_CHANNEL = re.compile(r"^p_cyl([1-9][0-9]*)$")
#: The manifold pressure channel (absolute bar), needed by two-BDC pegging only.
MANIFOLD_CHANNEL = "p_man"
#: The exhaust back pressure channel (absolute), read by exhaust pegging.
EXHAUST_CHANNEL = "p_exh"
#: The raw analogue topic.
ADC_TOPIC = "/raw/adc"
#: The raw encoder topics (1 ppr index, N ppr track).
ENCODER_TOPICS = ("/raw/encoder/rev", "/raw/encoder/deg")
#: Prefix of the raw tooth-wheel topics (``/raw/teeth/<wheel>``).
TOOTH_PREFIX = "/raw/teeth/"
#: Prefix of every raw topic (what a source acquired: the span of their data is a recording's duration).
RAW_PREFIX = "/raw/"
#: Prefix of the topics of a prediction (``crankpress predict``: ``/model/merged``, ``/model/cycles``).
MODEL_PREFIX = "/model/"
#: Where a prediction keeps its reconstructed merged traces and CycleMetrics.
PREDICTED_MERGED_TOPIC = "/model/merged"
PREDICTED_CYCLES_TOPIC = "/model/cycles"
#: The topic of the Markers (an import's glitches, a live source's lost frames, a prediction's cycles
#: outside the model's validity range ...).
EVENTS_TOPIC = "/events"
#: The kind of a prediction's Marker (on :data:`EVENTS_TOPIC`, ``topic`` :data:`PREDICTED_CYCLES_TOPIC`,
#: ``extra["cycle"]`` the engine cycle) of a cycle outside the model's validity range (docs/model.md,
#: "Where a model is valid").
OUTSIDE_VALIDITY_KIND = "outside_validity"
#: ``test_point.mode`` of a motored (fuel-cut) recording: the engine turned without combustion.
MOTORED_MODE = "motored"


def is_motored(test_point: object) -> bool:
    """Whether a recording's ``test_point`` metadata section says it is motored (no cylinder fires)."""
    return isinstance(test_point, dict) and test_point.get("mode") == MOTORED_MODE


#: The kind of a prediction's Marker (as :data:`OUTSIDE_VALIDITY_KIND`'s) of a cycle whose reconstruction
#: is no possible pressure (written as NaN; docs/model.md).
IMPLAUSIBLE_KIND = "implausible_reconstruction"

#: Key of a processed file's ``provenance`` (or, processed live, a section written at its end) that
#: holds the duration of the raw recording it was derived from, s.
SOURCE_DURATION_KEY = "source_duration_s"
#: The metadata section of a processed file (written after its data, when the run is over) that holds
#: the warnings of the whole run as ``process`` printed them (without ``warning: ``): a list of strings,
#: ``[]`` when there were none; a file processed before crankpress stored them has no such section.
WARNINGS_SECTION = "warnings"
_ENCODER_PREFIX = "/raw/encoder/"


class RecordingKind(enum.Enum):
    """What a raw recording's crank signal is (``metadata["source"]["kind"]``)."""

    ENCODER = "encoder"  #: a test-bed encoder's counters (1 ppr index + N ppr track)
    TOOTH_WHEEL = "tooth_wheel"  #: a production tooth wheel's edge times
    SAMPLED_WHEEL = "sampled_wheel"  #: a tooth-wheel pickup signal sampled by an ADC (its edges found on import)
    CAN_FRAMES = "can_frames"  #: a tooth wheel's times sent by an ECU over CAN
    ANGLE_DOMAIN = "angle_domain"  #: pressure exported on a crank-angle axis (no crank signal: :class:`AngleAxis`)

    @property
    def chain(self) -> str:
        """The configuration of the processing chain for this kind (``"encoder"``, ``"teeth"`` or ``"angle"``)."""
        if self is RecordingKind.ANGLE_DOMAIN:
            return "angle"
        return "encoder" if self is RecordingKind.ENCODER else "teeth"

    @property
    def angle_reference(self) -> str:
        """What ``tdc_offset_deg`` places after the firing TDC of cylinder 1 on this kind, as a
        summary names it: the encoder's index edge, tooth 0 of a tooth wheel (the first tooth after
        its longest gap, crankpress.wheel), or an angle-domain export's angle 0."""
        return {"encoder": "the index edge", "teeth": "tooth 0 of the crank wheel",
                "angle": "angle 0 of the file's angle column"}[self.chain]

    @property
    def has_kinematics(self) -> bool:
        """Whether its crank signal gives crank speed and acceleration (an angle-domain export has none)."""
        return self is not RecordingKind.ANGLE_DOMAIN


#: Metadata section of an angle-domain recording's axis (:class:`AngleAxis`).
ANGLE_SECTION = "angle_domain"


@dataclass(frozen=True)
class AngleAxis:
    """The crank-angle axis of an angle-domain recording (its ``angle_domain`` metadata).

    Its ``/raw/adc`` samples are the file's rows, cycle after cycle: sample ``k * rows_per_cycle
    + i`` is row ``i`` of cycle ``k``, at convention angle ``first_deg + i * step_deg`` of that
    cycle (0 = firing TDC of cylinder 1), i.e. ``720 (first_cycle + k) + first_deg + i * step_deg``:
    the cycles are consecutive. ``rows_per_cycle`` is ``720 / step_deg``, or one more when each
    cycle gives both ends (the last row is then the next cycle's first angle).

    Attributes
    ----------
    first_deg : float
        Convention angle of each cycle's first row, deg.
    step_deg : float
        Angle step, deg.
    rows_per_cycle : int
    cycles : int
    speed_rpm : float
        The declared speed (the samples' time axis: ``sample_rate_hz = 6 speed_rpm / step_deg``).
    first_cycle : int
        Engine cycle number of the first cycle (the file's cycle column, else 0).
    """

    first_deg: float
    step_deg: float
    rows_per_cycle: int
    cycles: int
    speed_rpm: float
    first_cycle: int = 0

    @property
    def open_rows(self) -> int:
        """Rows of one cycle without the closing end: 720 / step."""
        return int(round(720.0 / self.step_deg))

    def to_metadata(self) -> dict:
        return {"first_deg": self.first_deg, "step_deg": self.step_deg, "rows_per_cycle": self.rows_per_cycle,
                "cycles": self.cycles, "speed_rpm": self.speed_rpm, "first_cycle": self.first_cycle}

    @classmethod
    def from_metadata(cls, section: dict, where: str) -> AngleAxis:
        """From the ``angle_domain`` section (ValueError naming ``where`` when it is incomplete)."""
        try:
            axis = cls(float(section["first_deg"]), float(section["step_deg"]), int(section["rows_per_cycle"]),
                       int(section["cycles"]), float(section["speed_rpm"]), int(section.get("first_cycle", 0)))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: metadata angle_domain is incomplete or malformed ({exc!r}); "
                             "expected first_deg, step_deg, rows_per_cycle, cycles, speed_rpm") from None
        if not (axis.step_deg > 0 and axis.speed_rpm > 0 and axis.cycles >= 1
                and axis.rows_per_cycle in (axis.open_rows, axis.open_rows + 1)):
            raise ValueError(f"{where}: metadata angle_domain {section!r} does not describe 720 deg cycles")
        return axis


#: Sources whose recordings did not declare their kind and wheel yet: the TDMS / CSV importers.
_LEGACY_MAPPED_FILE_SOURCES = ("tdms", "csv")


def _legacy_declarations(topics: Iterable[str], source_name: str | None) -> tuple[RecordingKind | None, bool]:
    """What a recording written before its source declared it implies (the old rule, here only):
    its kind (raw encoder topics -> encoder; else a tooth topic -> a sampled wheel from the
    TDMS / CSV importers, a tooth wheel otherwise; None without raw crank topics) and whether
    the tooth beside the gap is left out (every tooth wheel of the TDMS / CSV importers)."""
    mapped = source_name in _LEGACY_MAPPED_FILE_SOURCES
    if any(t.startswith(_ENCODER_PREFIX) for t in topics):
        return RecordingKind.ENCODER, mapped
    if any(t.startswith(TOOTH_PREFIX) for t in topics):
        return (RecordingKind.SAMPLED_WHEEL if mapped else RecordingKind.TOOTH_WHEEL), mapped
    return None, mapped


def block_span_s(block: object) -> tuple[float, float] | None:
    """Time of the first and of the last sample, edge or frame of a raw block, s (None for a
    block of another type or an empty one): the ADC's sample times, the counter's or timer's
    edges (unwrapped modulo ``2**bits``), the frames' receive times."""
    from . import blocks as B

    n = len(block) if isinstance(block, (B.AnalogBlock, B.CanFrameBlock, B.CounterBlock, B.ToothBlock)) else 0
    if n == 0:
        return None
    if isinstance(block, B.AnalogBlock):
        return block.time_s, block.time_s + (n - 1) / block.sample_rate_hz
    if isinstance(block, B.CanFrameBlock):
        return float(block.timestamp_s[0]), float(block.timestamp_s[-1])
    if isinstance(block, (B.CounterBlock, B.ToothBlock)):
        ticks = block.ticks.astype(np.int64)
        hz = block.timebase_hz if isinstance(block, B.CounterBlock) else block.timer_hz
        if isinstance(block, B.CounterBlock) and block.kind == B.CounterKind.PERIOD:
            span = int(ticks[1:].sum())  # each value: the ticks since the edge before
        else:
            span = int((np.diff(ticks) % (1 << block.bits)).sum())
        return block.time_s, block.time_s + span / hz
    return None


def analog_channel_names(metadata: dict) -> list[str] | None:
    """Analogue channel names (roles) of a recording's ``sensors.adc`` metadata, or None.

    Takes the simulator's / recorder's form (``{"channels": [{"name": ...}, ...]}``) and
    the importers' (``{role: {...}, ...}``).
    """
    sensors = metadata.get("sensors", {})
    adc = sensors.get("adc") if isinstance(sensors, dict) else None
    if not isinstance(adc, dict):
        return None
    chans = adc.get("channels")
    if isinstance(chans, list):
        return [c["name"] for c in chans if isinstance(c, dict) and "name" in c]
    names = [k for k in adc if CYLINDER_CHANNEL.match(k) or k in (MANIFOLD_CHANNEL, EXHAUST_CHANNEL)]
    return names or None


def _recorded_engine(metadata: dict) -> tuple[EngineDescription, str]:
    """The engine a recording's metadata describes and the provenance note saying where it
    came from; the built-in defaults when it has none (or a derived file was processed
    with them)."""
    prov = metadata.get("provenance", {}) if isinstance(metadata.get("provenance"), dict) else {}
    prior = prov.get("engine")
    section = metadata.get("engine")
    if not isinstance(section, dict):
        return EngineDescription(), DEFAULT_ORIGIN
    note = prior if isinstance(prior, str) else "the recording's metadata"
    legacy_default = "source" not in section and isinstance(prior, str) and prior.startswith(DEFAULT_ORIGIN)
    if legacy_default or section.get("source") == EngineSource.DEFAULT.value:
        return EngineDescription.from_metadata(section, origin=DEFAULT_ORIGIN, source=EngineSource.DEFAULT), \
            DEFAULT_ORIGIN
    desc = EngineDescription.from_metadata(section, origin=note)
    encoder = metadata.get("sensors", {}).get("encoder", {}) if isinstance(metadata.get("sensors"), dict) else {}
    encoder = encoder if isinstance(encoder, dict) else {}
    declared = encoder.get("index_angle_deg")
    ppr = encoder.get("ppr")
    if isinstance(ppr, int) and not isinstance(ppr, bool) and ppr >= 2:  # its encoder, e.g. for `tdc -o` to write
        desc = dataclasses.replace(desc, encoder={"ppr": ppr})
    if desc.tdc_offset_deg is None and isinstance(declared, (int, float)) and not isinstance(declared, bool):
        # a test bed that knows where it mounted its encoder's index (the simulator) states it there
        desc = dataclasses.replace(desc, tdc_offset_deg=float(declared))
    return desc, note


@dataclass(frozen=True)
class RecordingInfo:
    """The facts of one recording that configure its processing, parsed once.

    Attributes
    ----------
    kind : RecordingKind or None
        Its crank signal (declared by its source; older files: from its topics); None for a
        recording without raw crank topics (e.g. a derived one).
    topics : tuple of str
        Its topics (empty for a live source).
    analog_channels : tuple of str or None
        Analogue channel names (the first raw ADC block's, else ``sensors.adc``'s).
    tooth_topics : tuple of str
        Its ``/raw/teeth/<wheel>`` topics.
    skip_tooth_beside_gap : bool
        Whether its source declares the edge of the tooth before the gap unreliable
        (``metadata["source"]["skip_tooth_beside_gap"]``; older files: every tooth wheel
        imported from TDMS / CSV), so the tooth path leaves that tooth out of the angle map.
    has_adc : bool
        Whether it has analogue data (a live source: whether it declares channels).
    engine : EngineDescription
        The engine it describes (:attr:`EngineDescription.source` says whether that is the
        built-in default).
    engine_note : str
        Where the engine came from, for the provenance of what is derived from it.
    test_point : dict
    provenance : dict
    metadata : dict
        Every metadata section as stored (for the derived file's copy and the counters' origin).
    path : Path or None
        The file (None for a live source).
    """

    kind: RecordingKind | None
    engine: EngineDescription
    engine_note: str
    topics: tuple = ()
    analog_channels: tuple | None = None
    tooth_topics: tuple = ()
    has_adc: bool = False
    skip_tooth_beside_gap: bool = False
    test_point: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def name(self) -> str:
        """The file name, or ``"the live recording"``."""
        return str(self.path) if self.path is not None else "the live recording"

    @property
    def chain(self) -> str:
        """The chain's configuration (``"encoder"``, ``"teeth"`` or ``"angle"``, :attr:`RecordingKind.chain`).

        Raises
        ------
        ValueError
            The recording has no raw crank topics (message names the file).
        """
        if self.kind is None:
            head = f"{self.name}: no raw encoder topics (/raw/encoder/...) nor tooth topics (/raw/teeth/...)"
            output = self.output_of
            if output is not None:
                raise ValueError(f"{head}: {output}, not a raw recording; give the raw recording it was made from")
            raise ValueError(f"{head}; give a raw recording (from `crankpress record` or `crankpress import`)")
        return self.kind.chain

    @property
    def output_of(self) -> str | None:
        """What made this recording when it is an output of crankpress, not a raw recording (it has
        ``/derived/`` or ``/model/`` topics and no raw crank topics): ``"it is a `crankpress process`
        output (made from run.mcap)"``, or ``"... `crankpress predict` output ..."``; None for a raw
        recording (or one with raw crank topics beside derived ones, as ``record --process`` writes)."""
        if self.kind is not None:
            return None
        names = [str(t) for t in self.topics]
        if any(t.startswith("/model/") for t in names):
            command = "predict"
        elif any(t.startswith("/derived/") for t in names):
            command = "process"
        else:
            return None
        made_from = self.provenance.get("source_recording")
        return f"it is a `crankpress {command}` output" + (f" (made from {made_from})" if made_from else "")

    @property
    def angle_axis(self) -> AngleAxis | None:
        """The crank-angle axis of an angle-domain recording (None for other kinds)."""
        if self.kind is not RecordingKind.ANGLE_DOMAIN:
            return None
        section = self.metadata.get(ANGLE_SECTION)
        if not isinstance(section, dict):
            raise ValueError(f"{self.name}: an angle-domain recording without its {ANGLE_SECTION} metadata")
        return AngleAxis.from_metadata(section, self.name)

    @functools.cached_property
    def duration_s(self) -> float | None:
        """The duration of the recording, s: the one definition every command shows.

        A raw recording's is the span of what its source acquired, from the first to the last
        sample, edge or frame of its raw topics (``/raw/...``, :func:`block_span_s`). A processed
        file holds no raw topics: its duration is that of the raw recording it was derived from
        (stored in it when it was written, :data:`SOURCE_DURATION_KEY`). None for a live source,
        a file without raw data, and a processed file that does not store it.
        """
        if self.path is None:
            return None
        raw = [t for t in self.topics if t.startswith(RAW_PREFIX)]
        if not raw:
            stored = self.provenance.get(SOURCE_DURATION_KEY, self.metadata.get(SOURCE_DURATION_KEY))
            if isinstance(stored, (int, float)) and not isinstance(stored, bool) and stored >= 0:
                return float(stored)
            return None
        from .reader import open_recording

        rec = open_recording(self.path)
        spans = [s for ends in rec.end_blocks_of(raw).values() for b in (ends or ())
                 if (s := block_span_s(b)) is not None]
        if not spans:
            return None
        return max(last for _, last in spans) - min(first for first, _ in spans)

    @property
    def stored_warnings(self) -> list[str]:
        """The warnings of the run that wrote the file (its :data:`WARNINGS_SECTION`), in the words
        ``process`` printed them; empty when there were none or the file does not store them
        (processed before crankpress stored them).

        Raises
        ------
        ValueError
            The section is not a list of strings (names the file).
        """
        stored = self.metadata.get(WARNINGS_SECTION)
        if stored is None:
            return []
        if not isinstance(stored, list) or not all(isinstance(w, str) for w in stored):
            raise ValueError(f"{self.name}: metadata section {WARNINGS_SECTION!r} is not a list of strings "
                             f"({type(stored).__name__}); crankpress writes one line per warning there: process "
                             "the raw recording again to rewrite it")
        return list(stored)

    @property
    def is_processed(self) -> bool:
        """Whether it is a processed (derived) file: no raw topics, derived ones."""
        return not any(t.startswith(RAW_PREFIX) for t in self.topics) and any(
            t.startswith("/derived/") for t in self.topics)

    @property
    def is_prediction(self) -> bool:
        """Whether it is a ``crankpress predict`` output: ``/model/`` topics (beside the measured
        ``/derived/merged`` it carries, so it is :attr:`is_processed` too)."""
        return any(t.startswith(MODEL_PREFIX) for t in self.topics)

    @property
    def sampled_wheel(self) -> bool:
        """Whether the crank signal is a sampled tooth-wheel pickup."""
        return self.kind is RecordingKind.SAMPLED_WHEEL

    @property
    def source_name(self) -> str | None:
        """The registry name of the source that wrote it (``metadata["source"]["name"]``)."""
        src = self.metadata.get("source")
        return src.get("name") if isinstance(src, dict) else None

    @classmethod
    def from_metadata(cls, metadata: dict, topics: Iterable[str] = (), *, analog_channels: Iterable[str] | None = None,
                      path: str | Path | None = None) -> RecordingInfo:
        """From metadata sections (a live source's, or a file's) and the topics (a file's).

        Raises
        ------
        ValueError
            An undeclared kind name in ``metadata["source"]["kind"]``.
        """
        metadata = dict(metadata or {})
        topics = tuple(topics)
        declared_source = metadata.get("source")
        src: dict = declared_source if isinstance(declared_source, dict) else {}
        declared = src.get("kind")
        legacy_kind, legacy_skip = _legacy_declarations(topics, src.get("name"))
        skip = src.get("skip_tooth_beside_gap", legacy_skip)
        where = str(path) if path is not None else "the live recording"
        kind: RecordingKind | None
        if declared is not None:
            try:
                kind = RecordingKind(declared)
            except ValueError:
                raise ValueError(f"{where}: metadata source.kind = {declared!r}; valid: "
                                 f"{', '.join(k.value for k in RecordingKind)}") from None
        else:
            kind = legacy_kind
        if topics and _legacy_declarations(topics, None)[0] is None and not (
                kind is RecordingKind.ANGLE_DOMAIN and ADC_TOPIC in topics):  # no raw crank topics (e.g. derived)
            kind = None
        channels = analog_channels if analog_channels is not None else analog_channel_names(metadata)
        engine, note = _recorded_engine(metadata)
        if kind is RecordingKind.ANGLE_DOMAIN and engine.tdc_offset_deg is None:
            engine = dataclasses.replace(engine, tdc_offset_deg=0.0)  # its axis counts from firing TDC (zero_deg)
        tp = metadata.get("test_point")
        prov = metadata.get("provenance")
        return cls(kind=kind, engine=engine, engine_note=note, topics=topics, skip_tooth_beside_gap=bool(skip),
                   analog_channels=None if channels is None else tuple(channels),
                   tooth_topics=tuple(t for t in topics if t.startswith(TOOTH_PREFIX)),
                   has_adc=ADC_TOPIC in topics if topics else bool(channels),
                   test_point=dict(tp) if isinstance(tp, dict) else {},
                   provenance=dict(prov) if isinstance(prov, dict) else {}, metadata=metadata,
                   path=None if path is None else Path(path))

    @classmethod
    def from_recording(cls, rec: Recording) -> RecordingInfo:
        """From an open recording (:func:`~crankpress.recording.reader.open_recording`)."""
        topics = [t.topic for t in rec.topics()]
        channels = None
        if ADC_TOPIC in topics:
            for _, _, b in rec.iter_messages([ADC_TOPIC]):
                channels = [ch.name for ch in getattr(b, "channels", ())]
                break
        return cls.from_metadata(rec.metadata, topics, analog_channels=channels, path=getattr(rec, "path", None))


def read_info(path: str | Path) -> RecordingInfo:
    """:class:`RecordingInfo` of the recording file ``path``."""
    from .reader import open_recording

    info = RecordingInfo.from_recording(open_recording(path))
    return info if info.path is not None else _with_path(info, path)


def _with_path(info: RecordingInfo, path: str | Path) -> RecordingInfo:
    from dataclasses import replace

    return replace(info, path=Path(path))


def missing_data(path: str | Path, topics: set[str], what: str, topic: str, *,
                 prediction: str = "give the processed recording it was made from") -> str:
    """The error of a recording ``path`` (with ``topics``) that has no ``topic`` (``what`` it holds):
    a raw recording (process it first), a prediction (``prediction``: what to give instead; it holds
    ``/model/`` topics only), or one processed without cylinder pressure."""
    head = f"{path}: no {what} (no {topic} messages)"
    if PREDICTED_CYCLES_TOPIC in topics:
        return f"{head}; it is a `crankpress predict` output: {prediction}"
    if any(t.startswith("/derived/") for t in topics):
        return (f"{head}; it was processed without cylinder pressure (no pressure channel, or a motored "
                "recording); process a recording with pressure channels (`crankpress process`)")
    return f"{head}; it is a raw recording: process it first (`crankpress process {shell_word(path)}`)"
