"""Offline processing of a recording file into a derived recording (``crankpress process``).

:func:`process_recording` reads the file's :class:`~crankpress.recording.info.RecordingInfo`,
configures the chain with :meth:`~crankpress.process.pipeline.PipelineConfig.for_recording`
(test-bed encoder or tooth wheel, from the recording's declared kind), reads the raw
topics coalesced into runs of :data:`COALESCE_S` seconds (:func:`raw_runs`), runs them through
:func:`~crankpress.process.pipeline.run` and writes the result with
:func:`~crankpress.process.derived.write_derived`. With ``overlap`` (the default) the reading,
decompression and decoding run in a reader thread and the writing in a writer thread, beside
the processing in the calling thread (:mod:`crankpress.background`); the bytes written are the same.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..conventions import rad_s_to_rpm, revolutions_per_time_rpm
from ..engine_description import EngineDescription, EngineSource
from ..progress import bar as progress_bar
from ..progress import track_data
from ..recording import blocks as B
from ..recording.info import (
    ADC_TOPIC,
    ENCODER_TOPICS,
    SOURCE_DURATION_KEY,
    TOOTH_PREFIX,
    RecordingInfo,
    RecordingKind,
    is_motored,
)
from ..recording.output import OutputKind, check_output
from ..recording.reader import open_recording
from ..wording import factor, seconds, shell_word
from .adc import AdcCorrection, adc_correction

if TYPE_CHECKING:
    from ..recording.reader import Recording
    from .calibration import EncoderCalibration
    from .pipeline import PipelineConfig
    from .tooth_calibration import ToothCalibration
# the chain (scipy, numba) is imported by the functions that run it: `crankpress info` uses this
# module's descriptions and speeds only

RAW_TOPICS = [*ENCODER_TOPICS, ADC_TOPIC]
#: What to change when a tooth wheel's revolutions are excluded, by what the recording is
#: (what applies to its source: thresholds only where edges were found in samples).
EXCLUSION_ADVICE = {
    RecordingKind.SAMPLED_WHEEL: "for a sampled signal, check the thresholds (low/high, or auto_level/"
                                 "auto_hysteresis: raise them against noise, lower them for a small tooth), "
                                 "falling, glitch_us and teeth/missing in the mapping",
    RecordingKind.TOOTH_WHEEL: "for an edge list, check falling (the other edge of the teeth may give the clean "
                               "gap), glitch_us (double edges, narrow pulses) and teeth/missing in the mapping",
    RecordingKind.CAN_FRAMES: "for a CAN tooth stream, check the device's fault flags and the frames lost or "
                              "repeated (crankpress info, /events) and the wheel it reports",
}
#: The same for an encoder whose trains came from edge lists (``csv.edges.<name>.kind = "encoder"``):
#: they are filtered only with a stated ``glitch_us``, so a double edge excludes its revolution.
ENCODER_EDGE_LIST_ADVICE = ("for an encoder edge list, state glitch_us in its [edges.<name>] table (without it "
                            "double edges are kept, one mark too many: the import counts them, "
                            "csv.edges.<name>.close_edges)")
COUNTER_GLITCH_ADVICE = ("for imported counter trains, state glitch_us in [counters.<rev|deg>] (without it "
                         "double edges are kept, one mark too many: the import counts them, "
                         "sensors.counters.<role>.close_edges)")
#: Offline processing merges raw blocks into runs of about this many seconds.
COALESCE_S = 4.0
#: Coalesced runs the reader thread holds ready ahead of the processing, at most.
READ_AHEAD_RUNS = 1


@dataclass
class ProcessSummary:
    """What one processing run produced (counts of derived blocks, flags, figures)."""

    path: Path
    counts: dict = field(default_factory=dict)
    excluded_revolutions: list = field(default_factory=list)
    skipped_cycles: list = field(default_factory=list)
    data_s: float = 0.0
    wall_s: float = 0.0
    pmax_bar: list = field(default_factory=list)
    imep_net_bar: list = field(default_factory=list)
    flags: list = field(default_factory=list)  # CycleFlag bits of every CycleMetrics
    clipped: list = field(default_factory=list)  # (cylinder, saturation_fraction, pmax_sample_bar) per CycleMetrics
    combustion: list = field(default_factory=list)  # CombustionClass of every CycleMetrics
    burnt: dict = field(default_factory=dict)  # (cylinder, firing_tdc_deg) -> CombustionClass, for the misfire checks
    knock: list = field(default_factory=list)  # (knock_onset_deg, knock_mapo_bar) of every CycleMetrics
    misfire_checks: list = field(default_factory=list)  # every MisfireCheck (misfire from the crank kinematics)
    tdc_note: str = ""  # how the TDC offset was found, when it was estimated (crankpress process)
    pressure: dict = field(default_factory=dict)  # indicated cylinders and pegging (the provenance's)
    engine: str = ""  # the engine used and its one source (describe_engine)
    advice: str = ""  # what to change for this source when revolutions are excluded (exclusion_advice)
    warnings: list = field(default_factory=list)  # markers of the whole run (no_revolution, no_firing_tdc)
    phase: str = ""  # where the cycle phase came from, when not from the pressure (a cam)
    motored: bool = False  # the recording is motored (test_point.mode): nothing fires, no misfire rated

    def add(self, d: B.Block) -> None:
        """Count one derived block (a listener of :func:`~crankpress.process.pipeline.run`)."""
        name = type(d).__name__
        self.counts[name] = self.counts.get(name, 0) + 1
        if isinstance(d, B.Marker):
            if d.kind in ("no_revolution", "no_firing_tdc"):
                self.warnings.append(d.detail)
            elif d.kind == "cycle_phase":
                self.phase = d.detail
            else:
                (self.excluded_revolutions if d.kind == "excluded_revolution" else self.skipped_cycles).append(
                    d.detail)
        elif isinstance(d, B.CycleMetrics):
            self.pmax_bar.append(d.pmax_bar)
            self.imep_net_bar.append(d.imep_net_bar)
            self.flags.append(d.flags)
            self.clipped.append((d.cylinder, d.saturation_fraction, d.pmax_sample_bar))
            self.combustion.append(d.combustion)
            self.burnt[(d.cylinder, d.firing_tdc_deg)] = d.combustion
            self.knock.append((d.knock_onset_deg, d.knock_mapo_bar))
        elif isinstance(d, B.MisfireCheck):
            self.misfire_checks.append(d)


def no_usable_result(s: ProcessSummary) -> str | None:
    """Why a processing run gave nothing to use, or None: the one rule of ``process`` (and of
    ``record --process``). With pressure processed, a usable result is at least one cylinder-cycle
    without a :class:`~crankpress.recording.blocks.CycleFlag`; without pressure, derived
    kinematics."""
    from ..wording import plural

    derived = sum(n for name, n in s.counts.items() if name != "Marker")
    why = ""
    if s.excluded_revolutions:
        why = f"; {plural(len(s.excluded_revolutions), 'revolution')} excluded, e.g. {s.excluded_revolutions[0]}"
    elif s.warnings:
        why = f"; {s.warnings[0]}"
    if not derived:
        return "nothing derived" + why
    if not s.pressure:
        return None if s.counts.get("Kinematics") else "no kinematics derived" + why
    if not s.flags:
        return "no complete cycle" + why
    if all(s.flags):
        return ("the one cylinder-cycle is flagged" if len(s.flags) == 1 else
                f"every one of the {len(s.flags)} cylinder-cycles is flagged") + " (see the warnings above)"
    return None


def exclusion_advice(info: RecordingInfo) -> str:
    """What to change when revolutions of ``info``'s recording are excluded (empty for an encoder
    of sampled signals, or of counters without double edges counted at import)."""
    if info.kind is RecordingKind.ENCODER:
        edges = ((info.metadata.get("csv") or {}).get("edges") or {}).values()
        if any(e.get("kind") == "encoder" for e in edges):
            return ENCODER_EDGE_LIST_ADVICE
        counters = ((info.metadata.get("sensors") or {}).get("counters") or {}).values()
        return COUNTER_GLITCH_ADVICE if any(isinstance(c, dict) and c.get("close_edges") for c in counters) else ""
    return EXCLUSION_ADVICE.get(info.kind, "") if info.kind is not None else ""


def raw_topics(info: RecordingInfo) -> list[str]:
    """The raw topics the chain reads from a recording (its encoder, or its one tooth wheel
    and its cam, and the ADC).

    Raises
    ------
    ValueError
        Several tooth wheels (names the file).
    """
    if info.chain == "encoder":
        return RAW_TOPICS
    if info.chain == "angle":  # an angle-domain export: its samples only
        return [ADC_TOPIC]
    teeth = list(info.tooth_topics)
    if len(teeth) > 1:
        raise ValueError(f"{info.name}: several tooth wheels ({', '.join(teeth)}); one at a time is supported")
    from .cam import cam_from_metadata

    cam = cam_from_metadata(info.metadata)
    teeth += [f"/raw/encoder/{cam.channel}"] if cam is not None else []
    return teeth + [ADC_TOPIC] if info.has_adc else teeth


def read_blocks(rec: Recording, topics: Iterable[str], *, adc: AdcCorrection | None = None) -> Iterator[B.Block]:
    """The blocks of ``topics`` of ``rec`` in file order, as the chain takes them; the analogue ones
    corrected by ``adc`` (:class:`~crankpress.process.adc.AdcCorrection`: the ADC's clock, the channels'
    scalings an engine description states).

    Raises
    ------
    ValueError
        A message that is not a crankpress block (names the file and the topic).
    """
    for topic, _, block in rec.iter_messages(topics):
        if not isinstance(block, B.Block):
            raise ValueError(f"{rec.path}: topic {topic}: {type(block).__name__} is not a crankpress block")
        yield adc.correct(block) if adc is not None else block


def raw_runs(rec: Recording, topics: Iterable[str], *, overlap: bool = True,
             adc: AdcCorrection | None = None) -> Iterator[Any]:
    """The blocks of ``topics`` of ``rec`` (:func:`read_blocks`, with ``adc``) coalesced into runs of
    :data:`COALESCE_S` seconds, as offline processing feeds them to the chain.

    With ``overlap``, they are read, decompressed, decoded and coalesced in a reader thread, at
    most :data:`READ_AHEAD_RUNS` runs ahead (:func:`~crankpress.background.ahead`); the runs, and
    the errors raised, are those of the one-thread read.
    """
    from .coalesce import coalesce

    runs = coalesce(read_blocks(rec, topics, adc=adc), COALESCE_S)
    if not overlap:
        return runs
    from ..background import ahead

    return ahead(runs, READ_AHEAD_RUNS, name="crankpress-reader")


def read_counter_blocks(rec: Recording, topics: Iterable[str]) -> Iterator[B.CounterBlock]:
    """The counter blocks (encoder edges) of ``topics`` of ``rec`` in file order.

    Raises
    ------
    ValueError
        Another kind of block on them (names the file and the topic).
    """
    for topic, _, block in rec.iter_messages(topics):
        if not isinstance(block, B.CounterBlock):
            raise ValueError(f"{rec.path}: topic {topic}: {type(block).__name__}, expected counter blocks")
        yield block


def process_recording(src: str | Path, dst: str | Path, *,
                      calibration: EncoderCalibration | ToothCalibration | None = None, step_deg: float = 1.0,
                      overwrite: bool = False, progress: bool = True,
                      listeners: Sequence[Callable[[B.Block], object]] = (), pegging_method: str = "auto",
                      engine: EngineDescription | None = None, engine_note: str | None = None,
                      info: RecordingInfo | None = None, check_tdc_offset: bool = False,
                      source_sha256: str | None = None, overlap: bool = True, adc_clock_ppm: float = 0.0,
                      **pipeline_options: Any) -> ProcessSummary:
    """Process the raw topics of ``src`` into a new derived recording ``dst``.

    A recording with raw encoder topics goes through the encoder path (kinematics,
    pressure, cycles, metrics in the convention frame); one with only a tooth wheel
    (``/raw/teeth/...``: an imported pickup signal, a CAN log) through the tooth path:
    kinematics at tooth resolution and, with ADC data (``/raw/adc``), pressure, cycles
    and metrics; its frame is the convention frame when the ``engine`` metadata gives
    ``tdc_offset_deg`` (the first tooth after the gap lies that many deg after the firing
    TDC of cylinder 1), else the wheel frame. The chain is configured by
    :meth:`~crankpress.process.pipeline.PipelineConfig.for_recording`. The derived file's
    metadata and provenance are those of :func:`~crankpress.process.derived.derived_metadata`; the
    warnings of the whole run (:attr:`ProcessSummary.warnings`, the checks of :func:`pressure_checks`
    among them, as :func:`warning_lines`) are stored after its data, in the section
    :data:`~crankpress.recording.info.WARNINGS_SECTION`.

    Parameters
    ----------
    src, dst : path
        Raw recording; derived recording to create.
    calibration : EncoderCalibration or ToothCalibration, optional
        Of the path the recording takes (:attr:`~crankpress.recording.info.RecordingInfo.chain`).
    step_deg : float
        Crank-angle grid step of the encoder path, deg.
    overwrite : bool
        Replace an existing ``dst``.
    progress : bool
        Show a progress bar.
    listeners : sequence of callables
        Each gets every derived block too (e.g. a viewer).
    pegging_method : {"auto", "manifold", "polytropic", "fixed"}
        :attr:`PipelineConfig.pegging_method`; the method used is in the summary and in the
        derived file's provenance.
    **pipeline_options
        Further :class:`PipelineConfig` fields (``polytropic_n``, ``intake_bdc_bar``).
    engine : EngineDescription, optional
        Overrides the recording's engine metadata (an ``--engine`` file); the derived file
        stores the engine used and, in its provenance, where it came from (``engine_note``,
        default: ``--engine NAME``, or the recording's note).
    info : RecordingInfo, optional
        ``src``'s, when the caller has read it already.
    source_sha256 : str, optional
        ``src``'s SHA-256 (the derived file's provenance), when the caller has it already.
    check_tdc_offset : bool
        Compare the TDC offset processed with (a stated one) with the fired-cycle estimate of the
        first cycles (:func:`~crankpress.process.tdc.stated_offset_warning`, no further pass over
        the file; for an angle-domain export its ``zero_deg``,
        :func:`~crankpress.process.tdc.angle_zero_warning`): a warning in the summary (and the
        derived file) when they disagree.
    overlap : bool
        Read in a reader thread and write in a writer thread beside the processing
        (:func:`raw_runs`, :func:`~crankpress.process.derived.write_derived`); False: all in
        the calling thread. The derived file's bytes are the same.
    adc_clock_ppm : float
        The ADC's clock runs this many ppm fast against the counters': its samples are placed on the
        crank by that rate (:class:`~crankpress.process.adc.AdcCorrection`, with the channel scalings the
        engine description states); both are stored in the derived file's provenance.
    """
    from .derived import pressure_provenance, write_derived
    from .pipeline import PipelineConfig, run

    src, dst = Path(src), Path(dst)
    check_output(dst, inputs=(src,), overwrite=overwrite, what=OutputKind.RECORDING)
    rec = open_recording(src)
    info = info if info is not None else RecordingInfo.from_recording(rec)
    raw = raw_topics(info)
    config = PipelineConfig.for_recording(info, engine=engine, calibration=calibration, step_deg=step_deg,
                                          pegging_method=pegging_method, **pipeline_options)
    desc = engine if engine is not None else info.engine
    note = engine_note or engine_provenance(info, engine)
    adc = adc_correction(info, desc, adc_clock_ppm)
    source_metadata = derived_source_metadata(info, desc, config, adc)
    t0_ns, t1_ns = rec.time_range_ns()
    duration = info.duration_s  # the recording's one duration; the derived file stores it
    total = duration if duration is not None else (t1_ns - t0_ns) / 1e9
    summary = ProcessSummary(path=dst, data_s=total, engine=describe_engine(desc, note), advice=exclusion_advice(info),
                             motored=is_motored(info.test_point))
    if info.analog_channels is not None and config.with_pressure:
        summary.pressure = pressure_provenance(config) | {"n_cylinders": config.geometry.n_cylinders}
    from ..wording import plural
    from .phase import FiringTdcError

    start = time.perf_counter()
    bar = progress_bar(total, f"processing {src.name}", quiet=not progress)
    # a file need not be processed in the source's 0.1 s blocks: ~4 s runs give the
    # same output (chunk-size invariance) at a fraction of the per-call overhead
    runs = raw_runs(rec, raw, overlap=overlap, adc=adc)
    blocks = track_data(runs, bar, every_s=0.5)
    sample = pressure_sample(config)
    kept = (sample,) if config.with_pressure else ()

    def run_warnings() -> list[str]:  # once the chain is through, before the file is finished: stored in it
        summary.warnings.extend(end_of_run_warnings(config, info, sample, src, check_tdc_offset=check_tdc_offset,
                                                    adc_clock_ppm=adc_clock_ppm))
        return warning_lines(summary)

    try:
        write_derived(dst, run(blocks, config, listeners=(summary.add, *listeners, *kept)),
                      config, source=src,
                      source_metadata=source_metadata, overwrite=overwrite, source_sha256=source_sha256,
                      provenance={"engine": note, **({SOURCE_DURATION_KEY: duration} if duration is not None else {}),
                                  **adc.provenance()},
                      overlap=overlap, warnings=run_warnings)
    except FiringTdcError as exc:  # holes from excluded revolutions: say what to change for this source
        if not summary.advice or "hole-free" not in str(exc):
            raise
        seen = (f"{plural(len(summary.excluded_revolutions), 'revolution')} excluded, e.g. "
                f"{summary.excluded_revolutions[0]}" if summary.excluded_revolutions else
                "if revolutions are excluded there")
        raise FiringTdcError(f"{exc}; {seen}: {summary.advice}") from None
    finally:
        bar.close()
        close_runs = getattr(runs, "close", None)
        if close_runs is not None:  # stops the reader thread now, also when the run failed
            close_runs()
    summary.wall_s = time.perf_counter() - start
    return summary


def warning_lines(s: ProcessSummary) -> list[str]:
    """The warnings of the whole run (:attr:`ProcessSummary.warnings`) in the words :func:`format_summary`
    prints them after ``warning: `` (with the source's advice where a wheel lost its synchronisation):
    what a derived file stores (:data:`~crankpress.recording.info.WARNINGS_SECTION`), ``info`` shows
    and ``batch`` counts."""
    return [warning_text(w, s.advice) for w in s.warnings]


def derived_source_metadata(info: RecordingInfo, desc: EngineDescription, config: PipelineConfig,
                            adc: AdcCorrection) -> dict:
    """The source metadata a derived recording of ``info``'s recording stores (``process`` and
    ``record --process``): the recording's, with the engine as processed (:func:`engine_as_processed`
    of ``desc``) and the channel scalings ``adc`` replaced (:meth:`AdcCorrection.sensors_metadata`)."""
    source_metadata = {**info.metadata, "engine": engine_as_processed(desc, config)}
    if adc.scalings:
        source_metadata["sensors"] = adc.sensors_metadata(info.metadata.get("sensors"))
    return source_metadata


def pressure_sample(config: PipelineConfig) -> Any:
    """The :class:`~crankpress.process.tdc.PressureSample` a run with ``config`` keeps for
    :func:`end_of_run_warnings` (a listener of the chain; given nothing to keep without pressure)."""
    from .tdc import PressureSample

    return PressureSample(len(config.cycles_config().indicated) if config.with_pressure else 1)


def end_of_run_warnings(config: PipelineConfig, info: RecordingInfo, sample: Any, src: Path, *,
                        check_tdc_offset: bool, adc_clock_ppm: float = 0.0,
                        unknown_offset_fix: str | None = None) -> list[str]:
    """The warnings of the checks at the end of a run, offline (:func:`process_recording`) and live
    (``record --process``) alike: :func:`pressure_checks` of ``sample`` (:func:`pressure_sample`, a
    listener of the chain) when the pressure was processed, the stated TDC offset checked with
    ``check_tdc_offset`` when one was processed with (an angle-domain export's ``zero_deg``); none without
    pressure.
    ``src``: the raw recording (named in the commands the warnings advise); ``unknown_offset_fix``: what to
    run when the chain had no TDC offset (:func:`pressure_checks`)."""
    if not config.with_pressure:
        return []
    stated = check_tdc_offset and config.tdc_offset_deg is not None
    return pressure_checks(config, info, sample, src, stated_offset=stated, adc_clock_ppm=adc_clock_ppm,
                           unknown_offset_fix=unknown_offset_fix)


def pressure_checks(config: PipelineConfig, info: RecordingInfo, sample: Any, src: Path, *,
                    stated_offset: bool, adc_clock_ppm: float = 0.0,
                    unknown_offset_fix: str | None = None) -> list[str]:
    """The warnings of the checks made on the first and last engine cycles the chain kept (``sample``,
    :class:`~crankpress.process.tdc.PressureSample`): the channel order against the firing order, the
    pegged pressure at intake BDC, and where the pressure is placed on the crank by its time (not an
    angle-domain export) the stated TDC offset (with ``stated_offset``) and the ADC's clock (placed by
    ``adc_clock_ppm`` already).

    Without a TDC offset (the chain counted from the index or the wheel frame) the pegging is done at
    angles that are not the cylinders', so the intake BDC level says nothing of the sensor and is not
    checked; with ``unknown_offset_fix`` (live ``record --process``, which estimates no offset) the first
    warning says so, where the kept fired cycles put the TDC, and ``unknown_offset_fix``
    (:func:`~crankpress.process.tdc.unknown_offset_warning`)."""
    from .pegging import intake_bdc_warning
    from .tdc import (
        CLOCK_DRIFT_FIX,
        angle_zero_warning,
        channel_order_warning,
        clock_drift_warning,
        fired_check,
        recorded_adc_rate_hz,
        stated_offset_warning,
        unknown_offset_warning,
    )

    cycles = config.cycles_config()
    indicated = cycles.indicated
    unknown = tdc_unknown(config)
    order = channel_order_warning(sample.blocks, cycles.firing_tdc_deg, indicated, [f"p_cyl{c}" for c in indicated])
    bdc = None if unknown else intake_bdc_warning(sample.blocks, cycles.firing_tdc_deg, indicated,
                                                  cycles.pegging_method)
    found = [order, bdc]
    if config.kind == "angle":
        zero = (info.metadata.get("angle_domain") or {}).get("zero_deg", 0.0)
        if stated_offset and order is None and isinstance(zero, (int, float)):
            misplaced = angle_zero_warning(config.geometry, float(zero), sample.blocks, indicated)
            if misplaced is not None:  # it explains a pegging at the wrong angles
                found = [misplaced]
    else:
        first = fired_check(config.geometry, sample.blocks, indicated)
        last = None
        if unknown and unknown_offset_fix is not None:
            last = fired_check(config.geometry, list(sample.tail), indicated)
            found.insert(0, unknown_offset_warning([first, last], offset_frame(config.kind), unknown_offset_fix))
        if stated_offset and config.tdc_offset_deg is not None and order is None:
            found.append(stated_offset_warning(config.geometry, config.tdc_offset_deg, sample.blocks, indicated,
                                               f"crankpress tdc {shell_word(src)} --fired", fired=first))
        found.append(clock_drift_warning(config.geometry, sample.blocks, list(sample.tail), indicated,
                                         recorded_adc_rate_hz(info.metadata), CLOCK_DRIFT_FIX, first=first, last=last,
                                         tdc_speed_ratio=sample.tdc_speed_ratio(config.geometry, indicated),
                                         applied_ppm=adc_clock_ppm))
    return [w for w in found if w is not None]


# ---- one raw recording as `crankpress process` processes it (the command, `crankpress batch`) ----
class EngineContradiction(ValueError):
    """An ``--engine`` description contradicts the recording's own engine (the message names both)."""


def check_engine(desc: EngineDescription, recorded: EngineDescription | None, recorded_ppr: int | None,
                 stated: str, recording: str, *, recorded_wheel: tuple[int, int, str] | None = None) -> None:
    """Refuse ``desc`` (``stated``, e.g. ``--engine e.toml``) where it contradicts the engine
    ``recorded`` in ``recording`` (:func:`~crankpress.plausibility.engine_contradictions`):
    an :class:`EngineContradiction` naming both values and ``--engine-override``."""
    from ..plausibility import engine_contradictions

    found = engine_contradictions(desc, recorded, recorded_ppr, recorded_wheel=recorded_wheel,
                                  encoder_stated=desc.encoder_stated)
    if found:
        raise EngineContradiction(f"{stated} contradicts the engine of {recording}: {'; '.join(found)}; correct "
                                  "the description (or leave --engine out to use the recording's own), or pass "
                                  "--engine-override to use it anyway")


def check_engine_against(desc: EngineDescription, info: RecordingInfo, stated: str) -> None:
    """Refuse ``desc`` (``stated``: ``--engine PATH``) where it contradicts the engine of the
    recording of ``info`` (its cylinders, firing order, encoder ppr, tooth wheel): :func:`check_engine`."""
    from .calibration import encoder_ppr

    check_engine(desc, info.engine, encoder_ppr(info.metadata), stated,
                 info.name if info.path is not None else "the recording", recorded_wheel=_recorded_wheel(info))


def _recorded_wheel(info: RecordingInfo) -> tuple[int, int, str] | None:
    """``(positions, missing, name)`` of the first tooth block of a tooth-wheel recording's file."""
    if info.path is None or not info.tooth_topics:
        return None
    for _, _, block in open_recording(info.path).iter_messages([info.tooth_topics[0]]):
        if not isinstance(block, B.ToothBlock):
            return None
        return int(block.teeth), int(block.missing), str(block.pattern or f"{block.teeth}-{block.missing}")
    return None


def check_calibration_options(info: RecordingInfo, *, encoder: Path | None = None,
                              tooth_calibration: Path | None = None) -> None:
    """Refuse a calibration the recording's chain would not use (it would be silently ignored):
    ``--encoder`` is for an encoder recording, ``--tooth-calibration`` for a tooth-wheel one, and
    an angle-domain export takes neither (its angle is the file's column)."""
    chain = info.chain
    takes = {"encoder": "--encoder", "teeth": "--tooth-calibration"}.get(chain)
    source = {"encoder": "a coast-down of the encoder", "teeth": "a coast-down or an overrun of the wheel"}.get(chain)
    what = {"encoder": "an encoder recording (/raw/encoder/)", "teeth": "a tooth-wheel recording (/raw/teeth/)",
            "angle": "an angle-domain export (its angle is the file's column)"}[chain]
    for flag, path in (("--encoder", encoder), ("--tooth-calibration", tooth_calibration)):
        if path is not None and flag != takes:
            hint = f"; pass {takes} instead (a table from `crankpress calibrate` on {source})" if takes else \
                "; leave it out (this recording takes no calibration)"
            raise ValueError(f"{flag} {path}: {info.name} is {what}, whose processing would not use it{hint}")


def missing_calibration_warning(chain: str) -> str | None:
    """The warning line of a command run on a recording of ``chain`` (``RecordingInfo.chain``)
    without the calibration that chain takes (:func:`check_calibration_options`): what its crank
    angle then assumes. None for an angle-domain export, which takes none."""
    return {"encoder": "warning: no --encoder calibration: the marks are taken as exactly 1 deg apart",
            "teeth": "warning: no --tooth-calibration: the teeth are taken as exactly one pitch apart"}.get(chain)


def _silent(line: str) -> None:
    """The default ``say`` / ``warn`` of :func:`plan_processing`: the line is only kept in the plan's notes."""


@dataclass
class ProcessPlan:
    """What :func:`process_file` processes a raw recording with, loaded and checked against it."""

    src: Path
    info: RecordingInfo
    override: EngineDescription | None  # the ``engine`` description given (None: the recording's)
    engine: EngineDescription  # the one processed with
    calibration: EncoderCalibration | ToothCalibration | None
    tdc_options: dict = field(default_factory=dict)  # {"tdc_offset_deg": estimate} when it was estimated
    tdc_note: str = ""  # how the TDC offset was found (or why not)
    notes: list = field(default_factory=list)  # the warnings and notes said while planning, in order
    adc_clock_ppm: float = 0.0  # the ADC's clock against the counters' (process_recording's)


def plan_processing(src: str | Path, *, encoder: str | Path | None = None,
                    tooth_calibration: str | Path | None = None, engine: str | Path | None = None,
                    engine_override: bool = False, progress: bool = False, only_its_calibration: bool = False,
                    say: Callable[[str], object] = _silent, warn: Callable[[str], object] = _silent,
                    adc_clock_ppm: float = 0.0) -> ProcessPlan:
    """Load and check everything :func:`process_file` processes ``src`` with, as ``crankpress process`` does.

    The calibration must be the one the recording's chain takes (:func:`check_calibration_options`);
    an encoder table is checked against the recording's edges
    (:func:`~crankpress.process.calibration.check_against_recording`); the ``engine`` description
    (overrides the recording's) against the recording's own engine unless ``engine_override``
    (:func:`check_engine_against`); without a stated TDC offset it is estimated from the pressure
    (:func:`estimate_tdc_offset`, one or two more passes over the file).

    Parameters
    ----------
    src : path
        Raw recording.
    encoder, tooth_calibration : path, optional
        Encoder calibration (.json of ``crankpress calibrate``) of an encoder recording; learned
        tooth angles of a tooth-wheel one.
    engine : path, optional
        Engine description (.toml) to process with instead of the recording's.
    engine_override : bool
        Use ``engine`` even where it contradicts the recording's own engine.
    progress : bool
        Progress bars (and the note that the TDC offset is being estimated).
    only_its_calibration : bool
        Leave out the calibration of the other chain instead of refusing it (a batch of encoder and
        tooth-wheel recordings given both tables).
    say, warn : callable
        Each gets a line as soon as it is known: ``say`` the notes and warnings of ``process``'s
        stdout, ``warn`` the one of its stderr (the built-in default engine is used). Every line is
        also in :attr:`ProcessPlan.notes`.
    adc_clock_ppm : float
        :func:`process_recording`'s, also for estimating the TDC offset.

    Raises
    ------
    ValueError
        A calibration of the other chain, an implausible encoder table, an engine that contradicts
        the recording's (:class:`EngineContradiction`): the message names the file or option.
    """
    from ..engine_description import default_engine_warning, load_engine

    src = Path(src)
    notes: list[str] = []

    def note(line: str, to: Callable[[str], object]) -> None:
        notes.append(line)
        to(line)

    override = load_engine(Path(engine)) if engine is not None else None
    rec = open_recording(src)
    info = RecordingInfo.from_recording(rec)
    enc_path = Path(encoder) if encoder is not None else None
    tooth_path = Path(tooth_calibration) if tooth_calibration is not None else None
    if only_its_calibration:
        enc_path = enc_path if info.chain == "encoder" else None
        tooth_path = tooth_path if info.chain == "teeth" else None
    check_calibration_options(info, encoder=enc_path, tooth_calibration=tooth_path)
    if override is not None and not engine_override:
        check_engine_against(override, info, f"--engine {engine}")
    desc = override if override is not None else info.engine
    if desc.is_default:
        note(default_engine_warning(desc), warn)
    cal: EncoderCalibration | ToothCalibration | None
    if info.chain == "angle":  # an angle-domain export: the angle is the file's column, no calibration
        cal = None
    elif info.chain == "teeth":
        from .tooth_calibration import ToothCalibration

        cal = ToothCalibration.load(tooth_path) if tooth_path is not None else None
        if cal is None:
            note(str(missing_calibration_warning(info.chain)), say)
    else:
        from .calibration import EncoderCalibration, check_against_recording, encoder_ppr

        enc = EncoderCalibration.load(enc_path, ppr=encoder_ppr(info.metadata)) if enc_path is not None else None
        if enc is None:  # what it costs here (tdc says what it assumes: missing_calibration_warning)
            note("warning: no --encoder calibration: acceleration will carry the encoder's mark errors", say)
        else:  # plausible for this recording? (a table of another encoder makes the acceleration rougher)
            check_against_recording(enc, read_counter_blocks(rec, list(ENCODER_TOPICS)), str(enc_path))
        cal = enc
    for line in adc_correction(info, desc, adc_clock_ppm,
                               stated=f"--engine {engine}" if engine is not None else "the recording's engine").notes:
        note(line, say)
    plan = ProcessPlan(src=src, info=info, override=override, engine=desc, calibration=cal, notes=notes,
                       adc_clock_ppm=adc_clock_ppm)
    calibration_option = (("--encoder", encoder) if encoder is not None and info.chain == "encoder" else
                          ("--tooth-calibration", tooth_calibration) if tooth_calibration is not None
                          and info.chain != "encoder" else None)
    plan.tdc_options, plan.tdc_note = estimate_tdc_offset(plan, engine_path=engine, progress=progress,
                                                          say=lambda line: note(line, say),
                                                          calibration_option=calibration_option,
                                                          engine_override=engine_override)
    return plan


def tdc_command(src: str | Path, *, fired: bool, engine_path: str | Path | None = None,
                calibration_option: tuple[str, str | Path] | None = None, engine_override: bool = False) -> str:
    """The ``crankpress tdc`` line that writes the offset ``process`` estimated into a description: on
    the same recording with the same calibration and engine description, into a copy of that
    description beside it (``engine.toml`` -> ``engine_tdc.toml``: ``tdc`` never replaces one of its
    inputs) or, without one, into ``engine.toml``."""
    parts = ["crankpress tdc", str(src)]
    if fired:
        parts.append("--fired")
    if calibration_option is not None:
        parts += [calibration_option[0], str(calibration_option[1])]
    if engine_path is not None:
        parts += ["--engine", str(engine_path)]
        if engine_override:
            parts.append("--engine-override")
        p = Path(engine_path)
        out = str(p.with_name(f"{p.stem}_tdc{p.suffix or '.toml'}"))
    else:
        out = "engine.toml"
    return " ".join([*parts, "-o", out])


def tdc_unknown(config: PipelineConfig) -> bool:
    """Whether ``config``'s chain counts its angles from the index or the wheel frame: no TDC offset (an
    angle-domain export's axis states its TDC)."""
    return config.kind != "angle" and config.tdc_offset_deg is None


def offset_frame(chain: str) -> str:
    """Where the angles of a chain ``"encoder"`` or ``"teeth"`` count from without a TDC offset."""
    return "the index" if chain == "encoder" else "the wheel frame (0 = the first tooth after the gap)"


def estimate_tdc_offset(plan: ProcessPlan, *, engine_path: str | Path | None = None, progress: bool = False,
                        say: Callable[[str], object] = _silent,
                        calibration_option: tuple[str, str | Path] | None = None,
                        engine_override: bool = False) -> tuple[dict, str]:
    """The TDC offset to process ``plan``'s recording with when none is stated: ``({"tdc_offset_deg":
    estimate}, note)``, or ``({}, note)`` when there is no pressure or no usable estimate (every figure
    is then flagged TDC_UNKNOWN). The pressure decides the method
    (:func:`~crankpress.process.tdc.pressure_asymmetry`, not the recording's ``mode``): fired cycles by
    the compression before combustion (:func:`~crankpress.process.tdc.find_fired_tdc_offset`), motored
    ones by the loss-angle method (:func:`~crankpress.process.tdc.find_tdc_offset`, centred on their
    symmetry axis). ``engine_path`` names the description the note says to write the offset into (a
    copy of it, :func:`tdc_command`, with ``calibration_option`` and ``engine_override``);
    ``say`` gets the line that the estimate is being made (with ``progress``)."""
    from .tdc import (
        FIRED_KNOWN_BIAS,
        FIRED_MIN_CYCLES,
        METHODS_TOLERANCE_DEG,
        TdcError,
        find_fired_tdc_offset,
        find_tdc_offset,
    )

    info, override, cal, src = plan.info, plan.override, plan.calibration, plan.src
    stated = (override or info.engine).tdc_offset_deg
    if stated is not None or info.chain == "angle":  # angle: the axis states TDC
        return {}, ""
    frame = offset_frame(info.chain)
    if not info.analog_channels:
        note = ("warning: no tdc_offset_deg stated (crank deg from the firing TDC of cylinder 1 to the index or "
                f"reference tooth) and no pressure to estimate it from: angles count from {frame}")
        return {}, note
    where = (f"a copy of --engine {engine_path}, and pass that with --engine" if engine_path
             else "an engine description (--engine)")
    def command(fired: bool) -> str:
        return tdc_command(src, fired=fired, engine_path=engine_path, calibration_option=calibration_option,
                           engine_override=override is not None and engine_override)
    if progress:  # the summary says what was found; this pass over the file takes a while
        say("no tdc_offset_deg stated: estimating it from the pressure (one more pass over the file)")
    try:
        res = find_fired_tdc_offset(src, calibration=cal, engine=override, progress=progress,
                                    adc_clock_ppm=plan.adc_clock_ppm, clock_check=False)  # (checked at the end)
        why = res.usable()
        if res.is_motored:
            mres = find_tdc_offset(src, calibration=cal, engine=override,
                                   expected_offset_deg=res.motored_offset_deg, progress=progress,
                                   adc_clock_ppm=plan.adc_clock_ppm)
            if mres.thermodynamic.n < FIRED_MIN_CYCLES:
                why = f"motored cycles; {mres.thermodynamic.n} usable (fewer than {FIRED_MIN_CYCLES})"
            elif not mres.disagreement_deg <= METHODS_TOLERANCE_DEG:
                why = f"motored cycles; the loss-angle and symmetry methods differ by {mres.disagreement_deg:.2f} deg"
            else:
                why = None
            if why is None:
                note = (f"TDC offset estimated from {mres.thermodynamic.n} motored cylinder-cycles (the pressure "
                        f"shows no combustion): tdc_offset_deg = {mres.offset_deg:+.2f} deg (spread "
                        f"{mres.thermodynamic.std_deg:.2f} deg std over cycles; method: thermodynamic loss angle, "
                        f"the curve symmetry within {mres.disagreement_deg:.2f} deg); to make it permanent, write it "
                        f"into {where}: `{command(False)}`")
                return {"tdc_offset_deg": mres.offset_deg}, note
    except TdcError as e:
        res, why = None, str(e)
    if why is not None or res is None:
        note = (f"warning: no tdc_offset_deg stated and none could be estimated from the pressure ({why}): "
                f"angles count from {frame} and every per-cycle figure is flagged TDC_UNKNOWN; state it in the "
                "engine description ([engine] tdc_offset_deg), e.g. with `crankpress tdc` on motored cycles")
        return {}, note
    note = (f"TDC offset estimated from {res.n} fired cylinder-cycles: tdc_offset_deg = {res.offset_deg:+.2f} deg "
            f"(median; spread {res.std_deg:.2f} deg std over cycles; method: {res.method}; known bias: "
            f"{FIRED_KNOWN_BIAS}); to make it permanent, "
            f"write it into {where}: `{command(True)}`")
    return {"tdc_offset_deg": res.offset_deg}, note


def process_file(src: str | Path, dst: str | Path, *, encoder: str | Path | None = None,
                 tooth_calibration: str | Path | None = None, engine: str | Path | None = None,
                 engine_override: bool = False, step_deg: float = 1.0, pegging_method: str = "auto",
                 overwrite: bool = False, progress: bool = False, only_its_calibration: bool = False,
                 listeners: Sequence[Callable[[B.Block], object]] = (), plan: ProcessPlan | None = None,
                 say: Callable[[str], object] = _silent, warn: Callable[[str], object] = _silent,
                 source_sha256: str | None = None, overlap: bool = True, adc_clock_ppm: float = 0.0) -> ProcessSummary:
    """Process the raw recording ``src`` into the derived recording ``dst`` as ``crankpress process``
    does: :func:`plan_processing` (the calibration, the engine, the TDC offset; pass ``plan`` when
    made already), then :func:`process_recording` with the stated offset checked against the fired
    cycles (:func:`~crankpress.process.tdc.stated_offset_warning`). The summary carries the plan's
    TDC note; :func:`refuse_unusable` says whether the result can be used.

    Parameters are those of :func:`plan_processing` and :func:`process_recording`; the inputs
    (``src``, the calibration, the engine description) are never replaced by ``dst``.
    """
    src, dst = Path(src), Path(dst)
    inputs = tuple(Path(p) for p in (src, encoder, tooth_calibration, engine) if p is not None)
    check_output(dst, inputs=inputs, overwrite=overwrite, what=OutputKind.RECORDING)
    if plan is None:
        plan = plan_processing(src, encoder=encoder, tooth_calibration=tooth_calibration, engine=engine,
                               engine_override=engine_override, progress=progress,
                               only_its_calibration=only_its_calibration, say=say, warn=warn,
                               adc_clock_ppm=adc_clock_ppm)
    summary = process_recording(src, dst, calibration=plan.calibration, step_deg=step_deg, overwrite=overwrite,
                                progress=progress, pegging_method=pegging_method, engine=plan.override,
                                info=plan.info, listeners=listeners,
                                check_tdc_offset=not plan.tdc_options,
                                source_sha256=source_sha256, overlap=overlap, adc_clock_ppm=plan.adc_clock_ppm,
                                **plan.tdc_options)
    summary.tdc_note = plan.tdc_note
    return summary


def refuse_unusable(summary: ProcessSummary, source: Path) -> str | None:
    """None, or the error line when the run gave no usable result (:func:`no_usable_result`;
    ``process`` then exits 1, ``batch`` counts the recording failed). A file without a single cycle
    is removed (before the summary is printed, which then says so); one whose cycles are all flagged
    is kept: its flags say, cycle by cycle, why no figure can be used (``crankpress info``, ``view``)."""
    why = no_usable_result(summary)
    if why is None:
        return None
    if summary.flags:
        kept = f"{summary.path} kept for its flags (crankpress info)"
    else:
        summary.path.unlink(missing_ok=True)
        kept = "no file kept"
    return f"error: {source}: no usable cycle ({why}): {kept}"


def engine_as_processed(desc: EngineDescription, config: PipelineConfig) -> dict:
    """The ``engine`` section of a derived recording: the engine as the chain used it, with
    the TDC offset it processed with (stated, declared by the source, or estimated by
    ``process``; left out when none was known: every figure is then flagged TDC_UNKNOWN)."""
    offset = config.tdc_offset_deg
    if desc.tdc_offset_deg != offset:
        desc = replace(desc, tdc_offset_deg=offset)
    return desc.to_metadata(with_source=True)


def engine_provenance(info: RecordingInfo, engine: EngineDescription | None = None) -> str:
    """Where the engine used for ``info`` came from (the derived file's provenance ``engine``):
    ``--engine NAME`` (noting when it overrides the recording's), else the recording's note."""
    if engine is None:
        return info.engine_note
    return f"--engine {Path(engine.origin).name}" + ("" if info.engine.is_default else
                                                      " (overrides the recording's metadata)")


def describe_engine(desc: EngineDescription, note: str) -> str:
    """One line on an engine description and its one source (every value comes from it):
    ``engine: 79.0 x 76.5 mm, ..., TDC offset not known (built-in default: ...)``."""
    where = note if desc.source is EngineSource.DEFAULT or desc.source.value in note else f"{desc.source.value}: {note}"
    return f"engine: {desc.summary()} ({where})"


def describe_pressure(pressure: dict) -> str:
    """One line on the indicated cylinders and the pegging method (of :func:`pressure_provenance`)."""
    peg = pressure["pegging"]
    method = peg["method"]
    if method == "manifold":
        how = "two-BDC on the manifold pressure p_man"
    elif method == "polytropic":
        a, b = peg["window_deg"]
        how = f"polytropic fit on compression (n = {peg['polytropic_n']}, {a:g}..{b:g} deg)"
    elif method == "fixed":
        how = f"fixed {peg['intake_bdc_bar']:g} bar at intake BDC"
    elif method == "two_point":
        a, b = peg["points_deg"]
        how = f"polytropic two-point on compression (n = {peg['polytropic_n']}, {a:g} and {b:g} deg)"
    elif method == "exhaust":
        a, b = peg["window_deg"]
        what = "the exhaust pressure p_exh" if "channel" in peg else f"{peg['exhaust_bar']:g} bar"
        how = f"exhaust back pressure {what} over {a:g}..{b:g} deg"
    else:
        how = method
    cyl = ", ".join(map(str, pressure["indicated_cylinders"]))
    return f"cylinders indicated: {cyl} of {pressure['n_cylinders']}; pegging: {how}"


def measured_speed_rpm(rec: Recording) -> float | None:
    """Crank speed of a recording as revolutions per time, rpm, measured from its data: the
    1 ppr edges of a raw encoder recording (revolutions over their time span), the teeth of a
    raw tooth-wheel recording (:func:`_tooth_speed_rpm`) or the derived kinematics of a processed
    one (the angle of every segment over its time span); None when it has none of them.
    :func:`mean_omega_over_angle_rpm` is the mean over angle samples."""
    from .edges import EdgeState, edges_step

    topics = {t.topic for t in rec.topics()}
    if "/raw/encoder/rev" in topics:
        state, n = EdgeState(), 0
        first: float | None = None
        last: float | None = None
        for block in read_counter_blocks(rec, ["/raw/encoder/rev"]):
            state, edges = edges_step(state, block)
            if len(edges.ticks):
                t = edges.seconds()
                first = t[0] if first is None else first
                last, n = t[-1], n + len(t)
        if n >= 2 and first is not None and last is not None and last > first:
            return 60.0 * (n - 1) / (last - first)
    wheels = sorted(t for t in topics if t.startswith(TOOTH_PREFIX))
    if wheels and "/derived/kinematics" not in topics:
        return _tooth_speed_rpm(rec, wheels[0])
    if "/derived/kinematics" in topics:
        spans: dict[int, list] = {}  # segment -> [first angle, first time, last angle, last time]
        for b in read_blocks(rec, ["/derived/kinematics"]):
            if isinstance(b, B.Kinematics) and len(b):
                first, last = b.first_index * b.step_deg, (b.first_index + len(b) - 1) * b.step_deg
                s = spans.setdefault(b.segment, [first, float(b.t_s[0]), last, float(b.t_s[-1])])
                s[2], s[3] = last, float(b.t_s[-1])
        angle = sum(s[2] - s[0] for s in spans.values())
        time = sum(s[3] - s[1] for s in spans.values())
        if time > 0:
            return revolutions_per_time_rpm(angle, time)
    return None


def _tooth_speed_rpm(rec: Recording, topic: str) -> float | None:
    """Revolutions per time, rpm, of the teeth of ``topic``: whole revolutions from a tooth
    after a gap (the block's ``gap`` flags) to the same tooth later, over their time span, in
    every run of teeth without a loss (``first_tooth`` continuing); None under one revolution."""
    from ..wheel import Wheel

    revolutions, span_s = 0, 0.0
    flags: list[float] = []  # times of the flagged teeth of the current run, s
    per_rev, next_tooth, last_tick, t_s = 1, -1, 0, 0.0

    def close_run() -> None:
        nonlocal revolutions, span_s
        whole = (len(flags) - 1) // per_rev
        if whole > 0:
            revolutions, span_s = revolutions + whole, span_s + flags[whole * per_rev] - flags[0]
        flags.clear()

    for _, _, block in rec.iter_messages([topic]):
        if not isinstance(block, B.ToothBlock) or not len(block.ticks):
            continue
        if block.first_tooth != next_tooth:
            close_run()
            wheel = Wheel.from_pattern(block.pattern) if block.pattern else Wheel.missing_tooth(block.teeth,
                                                                                                block.missing)
            per_rev, last_tick = max(int(wheel.sync_tables.event.sum()), 1), int(block.ticks[0])
        ticks = np.concatenate([[last_tick], block.ticks.astype(np.int64)])
        times = t_s + np.cumsum(np.diff(ticks) % (1 << block.bits)) / block.timer_hz
        flags.extend(times[block.gap.astype(bool)].tolist())
        t_s, last_tick = float(times[-1]), int(ticks[-1])
        next_tooth = block.first_tooth + len(block.ticks)
    close_run()
    return 60.0 * revolutions / span_s if span_s > 0 else None


def mean_omega_over_angle_rpm(rec: Recording) -> float | None:
    """The mean of the derived kinematics' omega over its angle samples, rpm (None without
    them); above the revolutions per time of :func:`measured_speed_rpm` on uneven rotation."""
    omega = [b.omega_rad_s for b in read_blocks(rec, ["/derived/kinematics"]) if isinstance(b, B.Kinematics)]
    return float(rad_s_to_rpm(np.mean(np.concatenate(omega)))) if omega else None


def format_summary(s: ProcessSummary) -> str:
    """Readable end-of-run summary (every line at most :data:`~crankpress.wording.MAX_LINE_CHARS` wide)."""
    from ..wording import fit

    lines = [f"wrote {s.path}" if s.path.exists() else f"processed into nothing ({s.path} not kept)",
             f"  {seconds(s.data_s)} of data in {seconds(s.wall_s)} "
             f"({factor(s.data_s / s.wall_s if s.wall_s > 0 else float('inf'))} real time)"]
    if s.engine:
        lines.append("  " + s.engine)
    for name, count in sorted(s.counts.items()):
        lines.append(f"  {name:<18} {count:>7}")
    if s.pressure:
        lines.append("  " + describe_pressure(s.pressure))
    if s.tdc_note:
        lines.append("  " + s.tdc_note)
    if s.pmax_bar:
        lines.extend(format_figures(s.pmax_bar, s.imep_net_bar, s.flags, s.clipped, s.combustion, s.knock,
                                    motored=s.motored))
    if s.misfire_checks:
        from .misfire import misfire_lines

        lines.append("  misfires from the crank kinematics:")
        lines.extend("  " + line for line in misfire_lines(s.misfire_checks, s.burnt))
    elif s.motored:
        lines.append(f"  misfires from the crank kinematics: {MOTORED_NOT_RATED}")
    if s.phase:
        lines.append("  " + s.phase)
    lines.extend(warning_line(w, s.advice) for w in s.warnings)
    lines.extend(exclusion_lines(s))
    return "\n".join(fit(line) for line in lines)


def exclusion_lines(s: ProcessSummary) -> list[str]:
    """The summary's lines on what the run left out (``process``, ``record --process``): the revolutions
    excluded, with the source's advice, and the cylinder-cycles skipped, each with its first example."""
    from ..wording import plural

    lines = []
    if s.excluded_revolutions:
        lines.append(f"  {plural(len(s.excluded_revolutions), 'revolution')} excluded, "
                     f"e.g. {s.excluded_revolutions[0]}")
        if s.advice:
            lines.append(f"  ({s.advice})")
    if s.skipped_cycles:
        lines.append(f"  {plural(len(s.skipped_cycles), 'cylinder-cycle')} skipped (ends of the record, excluded "
                     f"revolutions), e.g. {s.skipped_cycles[0]}")
    return lines


def warning_text(warning: str, advice: str = "") -> str:
    """A run's warning in its words, ``advice`` (:func:`exclusion_advice`) added to a warning that the
    crank could not be synchronised: what the summaries print and the derived file stores."""
    return warning + (f"; {advice}" if advice and "synchronised" in warning else "")


def warning_line(warning: str, advice: str = "") -> str:
    """A run's warning as the summaries print it (``process``, ``record --process``): :func:`warning_text`."""
    return f"  warning: {warning_text(warning, advice)}"


def flag_meanings() -> dict:
    """What each :class:`~crankpress.recording.blocks.CycleFlag` means for the figures, and what to do
    (the warnings of :func:`format_figures` and :func:`figure_warnings`)."""
    from ..recording.blocks import CycleFlag

    return {CycleFlag.PMAX_AT_PEGGING: "no compression seen (Pmax at or below, or not 0.5 bar above, the pegged "
                                       "pressure at intake BDC: a dead channel, a wrong TDC offset, a failed "
                                       "pegging): excluded from the statistics",
            CycleFlag.PMAX_AT_EDGE: "Pmax at an end of its search window",
            CycleFlag.TDC_UNKNOWN: "the TDC offset is not known (neither stated nor estimated): every figure is in "
                                   "an arbitrary frame; state tdc_offset_deg in the engine description "
                                   "(`crankpress tdc`)",
            CycleFlag.SATURATED: "raw samples at the ADC rail or on a flat top (clipped): excluded from the "
                                 "statistics; lower the amplifier's gain or widen the ADC range",
            CycleFlag.PEGGING_DRIFT: "the pegging offset departs from its neighbours' (a step of the sensor's "
                                     "offset or a thermal shock; CycleMetrics.peg_offset_bar per cycle): excluded "
                                     "from the statistics",
            CycleFlag.MISFIRE: "the crank kinematics rated the firing a misfire (/derived/misfire): a reconstructed "
                               "Pmax of a firing that did not burn is no combustion figure; excluded from the "
                               "statistics",
            CycleFlag.IMPLAUSIBLE_RECONSTRUCTION: "the reconstruction is no possible pressure (written as NaN): the "
                                                  "model does not fit that cycle"}


def figure_warnings(s: ProcessSummary) -> list[str]:
    """One ``warning: ...`` line per :class:`~crankpress.recording.blocks.CycleFlag` that occurs in a
    run's per-cycle figures, without its counts (which differ from recording to recording; a batch
    counts the recordings that had each warning, its table has every cycle's flags)."""
    from .flags import flag_counts

    what = flag_meanings()
    return [f"warning: cylinder-cycles flagged {flag.name}: {what[flag]}" for flag in flag_counts(s.flags)]


#: What the summaries say of the misfire rating of a motored recording (it has none).
MOTORED_NOT_RATED = "not rated (a motored recording: no cylinder fires)"


def _per_cylinder_spread(key: str, values: np.ndarray, cylinders: np.ndarray, unit: str, fmt: str,
                         cfmt: str) -> str:
    """The spread of a figure on an engine of several indicated cylinders, as :func:`format_figures`
    prints it: the cylinders' means, and the cycle-to-cycle COV and LNV of each cylinder over its own
    cycles (their range, the cylinder of the largest COV, the lowest LNV). A COV pooled over the
    cylinders would count their differences in mean as cycle-to-cycle variation: two cylinders 1 %
    apart in IMEP read a COV of 0.5 % with none. A cylinder whose COV is no spread
    (:func:`~.flags.cov_problem`: one cycle, a mean at or below 0) is named instead."""
    from .flags import cov_problem
    from .metrics import figure_statistics

    per = {int(c): values[cylinders == c] for c in sorted(set(cylinders.tolist()))}
    means = [float(np.mean(x)) for x in per.values()]
    problems = {c: cov_problem(x) for c, x in per.items()}
    stats = {c: figure_statistics(key, x) for c, x in per.items() if problems[c] is None}
    out = f"per cylinder {min(means):{fmt}}-{max(means):{fmt}} {unit}"
    if stats:
        covs = {c: st.cov_pct for c, st in stats.items()}
        lo, hi = min(covs.values()), max(covs.values())
        worst = max(covs, key=lambda c: covs[c])
        span = f"{lo:{cfmt}}" if f"{lo:{cfmt}}" == f"{hi:{cfmt}}" else f"{lo:{cfmt}}-{hi:{cfmt}}"
        out += (f", COV {span} % (largest: cylinder {worst}), LNV "
                f"{min(st.lnv_pct for st in stats.values()):.1f} %")
    bad = [c for c, why in problems.items() if why is not None]
    if bad:
        names = ", ".join(map(str, bad))
        out += (f", COV not a spread on cylinder{'s' if len(bad) > 1 else ''} {names}: {problems[bad[0]]}"
                if len(bad) < len(per) else f", COV not a spread: {problems[bad[0]]} (each cylinder)")
    return out


def format_figures(pmax_bar: Sequence[float], imep_net_bar: Sequence[float], flags: Sequence[int],
                   clipped: Sequence[tuple[int, float, float]] = (), combustion: Sequence[int] = (),
                   knock: Sequence[tuple[float, float]] = (), *, motored: bool = False) -> list[str]:
    """The summary lines of the per-cycle figures: means and COVs over the cycles without a
    :class:`~crankpress.recording.blocks.CycleFlag`, a warning line per flag that occurs (for
    ``SATURATED`` one per cylinder, :func:`~.flags.saturation_warnings`, when ``clipped`` gives
    every cycle's cylinder, saturation fraction and highest sample; for ``PMAX_AT_PEGGING`` one per
    cylinder, naming its channel, :func:`~.flags.no_compression_warnings`), and a warning instead of a
    figure whose COV cannot be a spread (:func:`~.flags.cov_problem`), and how many cycles misfired or
    burnt partly (``combustion``: every cycle's :class:`~crankpress.recording.blocks.CombustionClass`; how many
    of them are flagged, whose heat release cannot be right either: a clipped trace reads as a partial burn), and
    how many knocked (``knock``: every cycle's ``knock_onset_deg`` and ``knock_mapo_bar``; NaN onset: no knock).
    ``motored``: the recording is motored (``test_point.mode``), where no heat release is what is expected,
    not a misfire: the line says that none burnt, or warns of those that did."""
    from ..recording.blocks import CombustionClass, CycleFlag
    from ..wording import fit, plural
    from .flags import cov_problem, flag_counts, no_compression_warnings, saturation_warnings
    from .metrics import figure_statistics

    lines: list[str] = []
    what = flag_meanings()
    for flag, n in flag_counts(flags).items():
        if flag is CycleFlag.SATURATED and len(clipped) == len(flags):
            lines.extend("  warning: " + w for w in saturation_warnings(flags, clipped))
            continue
        if flag is CycleFlag.PMAX_AT_PEGGING and len(clipped) == len(flags):
            lines.extend("  warning: " + w for w in no_compression_warnings(flags, clipped, pmax_bar))
            continue
        lines.append(f"  warning: {n} of {plural(len(flags), 'cylinder-cycle')} flagged {flag.name}: {what[flag]}")
    classes = [CombustionClass(c) for c in combustion]
    odd_classes = (CombustionClass.MISFIRE, CombustionClass.PARTIAL_BURN)
    odd = [f"{plural(classes.count(c), what)}" for c, what in zip(odd_classes, ("misfire", "partial burn"))
           if c in classes]
    if motored and classes:
        burnt = sum(c in (CombustionClass.NORMAL, CombustionClass.PARTIAL_BURN) for c in classes)
        if burnt:
            lines.append(f"  warning: {burnt} of {plural(len(classes), 'cylinder-cycle')} of this motored recording "
                         "burnt (from the heat release): is it motored (test_point.mode)?")
        else:
            lines.append(f"  combustion: none in {plural(len(classes), 'cylinder-cycle')}, as the recording is "
                         "motored (from the heat release)")
    elif odd:
        n_odd = sum(c in odd_classes for c in classes)
        n_flagged = sum(c in odd_classes and f != 0 for c, f in zip(classes, flags))
        among = "" if n_flagged == 0 else (f"; {'all' if n_flagged == n_odd else n_flagged} of them in flagged "
                                           "cylinder-cycles, whose heat release cannot be right either")
        lines.append(f"  combustion: {' and '.join(odd)} in {plural(len(classes), 'cylinder-cycle')} (from the "
                     f"heat release){among}")
    knocked = [mapo for onset, mapo in knock if np.isfinite(onset)]
    if knocked:
        lines.append(f"  knock: {len(knocked)} of {plural(len(knock), 'cylinder-cycle')} knocked (MAPO median "
                     f"{np.median(knocked):.2f} bar, largest {max(knocked):.2f} bar)")
    good = np.array([f == 0 for f in flags], dtype=bool)
    if not good.any():
        lines.append("  warning: no unflagged cylinder-cycle: no Pmax or IMEP printed")
        return lines
    p, imep = np.asarray(pmax_bar)[good], np.asarray(imep_net_bar)[good]
    cyl = np.array([c for c, _, _ in clipped])[good] if len(clipped) == len(flags) else None
    parts = []
    for name, key, v, unit, fmt, cfmt in (("Pmax", "pmax_bar", p, "bar", ".2f", ".1f"),
                                          ("net IMEP", "imep_net_bar", imep, "bar", ".3f", ".2f")):
        st = figure_statistics(key, v)
        if cyl is not None and len(set(cyl.tolist())) > 1:
            cov = _per_cylinder_spread(key, v, cyl, unit, fmt, cfmt)
        else:
            problem = cov_problem(v)
            cov = "COV not a spread: " + problem if problem else f"COV {st.cov_pct:{cfmt}} %, LNV {st.lnv_pct:.1f} %"
        parts.append(f"{name} {st.mean:{fmt}} {unit} ({cov})")
    n_out = int((~good).sum())
    over = f" over the {plural(int(good.sum()), 'unflagged cylinder-cycle')}" if n_out else ""
    lines.append("  " + ", ".join(parts) + over)
    return [fit(line) for line in lines]
