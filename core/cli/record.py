"""Command-line front ends of the acquire stage: record, import, sim-config."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..wording import factor, seconds, shell_word
from .engine import add_engine_option
from .options import (
    FINITE_FLOAT,
    POSITIVE_FLOAT,
    add_command,
    add_input,
    add_output,
    add_overwrite,
    add_when_parsed,
    add_write_options,
    beside_input,
    option_type,
    output_or_default,
    refuses_existing,
)
from .signals import record_interruptible, say_interrupted

if TYPE_CHECKING:
    from ..acquire.sources import Source
    from ..engine_description import EngineDescription
    from ..process.can_results import ResultsCanSink
    from ..process.offline import ProcessSummary
    from ..process.pipeline import LivePipeline
    from ..recording.recorder import Recorder
    from ..viz.stream import Viewer

DEFAULT_DIR = Path("recordings")


def _live_sources() -> dict[str, type[Source]]:
    """Registered sources ``record --source`` offers (those that import no files), name -> class."""
    from ..acquire.sources import available_sources

    return {n: c for n, c in available_sources().items() if not c.suffixes}


def _file_sources() -> dict[str, type[Source]]:
    """Registered sources ``import FILE`` chooses from by suffix, name -> class."""
    from ..acquire.sources import available_sources

    return {n: c for n, c in available_sources().items() if c.suffixes}


def _add_source_options(parser: argparse.ArgumentParser, classes: Iterable[type[Source]],
                        title: Callable[[type[Source]], str], shared: tuple[str, Callable[[type[Source]], str]]
                        | None = None) -> None:
    """The declared options of every source class, one argument group per source.

    An option several sources declare alike (``--map``, the CAN layout, ``--duration``) is
    added once: with ``shared`` (a title and a label of a source), to a group of that title,
    its help naming the sources that take it; without, to the group of the first source. The
    groups of the other sources name it ("also takes"). An option argparse refuses (a plug-in
    source reusing a command's own flag) is left out with a warning.
    """
    from ..acquire.sources import SourceWarning

    classes = list(classes)
    takers: dict[str, list[type[Source]]] = {}
    for cls in classes:
        for o in cls.options:
            takers.setdefault(o.flag, []).append(cls)
    several = {flag for flag, owners in takers.items() if len(owners) > 1}
    common = parser.add_argument_group(shared[0]) if shared is not None and several else None
    seen: set[str] = set()
    for cls in classes:
        also = [o.flag for o in cls.options if o.flag in (several if common is not None else seen)]
        group = parser.add_argument_group(title(cls), f"also takes {', '.join(also)}" if also else None)
        for o in cls.options:
            if o.flag in seen:
                continue
            kwargs: dict[str, Any] = {"dest": o.keyword, "help": o.help.replace("%", "%%")}
            if common is not None and shared is not None and o.flag in several:
                kwargs["help"] += f"; for {', '.join(shared[1](c) for c in takers[o.flag])}"
            if o.type is bool:
                kwargs["action"] = "store_true"
            else:
                kwargs.update(type=option_type(o.type), default=o.default,
                              metavar=o.flag.lstrip("-").replace("-", "_").upper())
            try:
                action = (common if common is not None and o.flag in several else group).add_argument(o.flag, **kwargs)
                if o.type is Path:  # a file the source reads: checked up front, in the command's input set
                    action.expects = f"a {o.flag.lstrip('-')} file"  # type: ignore[attr-defined]  # as add_input
            except argparse.ArgumentError as exc:
                warnings.warn(f"source {cls.name!r}: option {o.flag} left out: {exc}", SourceWarning, stacklevel=2)
            seen.add(o.flag)


#: Options whose value, when given to ``record`` with a hardware source, is the recorded test point.
_TEST_POINT_FLAGS = ("rpm", "load")


class _NotedStore(argparse._StoreAction):
    """A stored option that also notes, in ``args.given``, that it was given on the command line."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        super().__call__(parser, namespace, values, option_string)
        namespace.given = {*getattr(namespace, "given", ()), self.dest}


def _given(args: argparse.Namespace, name: str) -> Any:
    """The value of option ``name`` when it was given on the command line (see :class:`_NotedStore`), else None."""
    return getattr(args, name, None) if name in getattr(args, "given", ()) else None


def _option_values(cls: type[Source], args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments of ``cls.from_options`` from the parsed command line."""
    return {o.keyword: getattr(args, o.keyword, o.default) for o in cls.options}


def _engine_metadata(args: argparse.Namespace, source: Source, mapped: EngineDescription | None = None) -> dict:
    """The ``engine`` and ``test_point`` sections a hardware or imported recording stores:
    ``--engine`` > the mapping's ``[engine]`` > the source's own; nothing when none says."""
    from .engine import engine_override, test_point_section

    desc = engine_override(args) or mapped
    extra: dict[str, dict] = {}
    if desc is not None:
        extra["engine"] = desc.to_metadata(with_source=True)
    tp = test_point_section(desc, _given(args, "rpm"), _given(args, "load"))
    if tp is not None:
        own = source.metadata().get("test_point", {})
        if "mode" in own and (desc is None or "mode" not in desc.operating_point):
            tp["mode"] = own["mode"]  # the source's own mode (a motored run), not the default of --rpm
        extra["test_point"] = {**own, **tp}
    return extra


def _record_class(args: argparse.Namespace) -> type[Source]:
    """The class of ``record --source NAME`` (a SourceError for unknown and file sources)."""
    from ..acquire.sources import SourceError, available_sources, source_class

    cls = available_sources().get(args.source) or source_class(args.source)
    if cls.suffixes:
        raise SourceError(f"source {args.source!r} reads {', '.join(cls.suffixes)} files; "
                          "bring them in with `crankpress import FILE -o OUT.mcap`")
    return cls


def _default_output(args: argparse.Namespace) -> Path:
    cls = _record_class(args)
    return DEFAULT_DIR / f"{cls.recording_stem(**_option_values(cls, args))}.mcap"


def add_record(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "record", run_record,
        help="record a test point (or a coast-down) into an MCAP file",
        description=(
            "Record raw encoder counter values and ADC codes losslessly into MCAP. "
            "The default source is the built-in simulated test bed, which also writes its "
            "ground truth under /truth/. An existing file is never overwritten. Ctrl-C, SIGTERM "
            "and SIGHUP end the recording early: the file is finished with what was recorded, "
            "marked interrupted (metadata and an /events marker), and the exit status is 130."
        ),
        epilog=(
            "examples:\n"
            "  crankpress record --rpm 1000 --load 10 --cycles 400 -o recordings/nominal.mcap\n"
            "  crankpress record --coast-down -o recordings/coastdown.mcap\n"
            "  crankpress sim-config -o bed.toml && crankpress record --config bed.toml\n"
            "  crankpress record --source can --interface socketcan --channel can0 -o run.mcap"
        ),
    )
    add_when_parsed(sub, "record", lambda: _add_record_options(p))


def _add_record_options(p: argparse.ArgumentParser) -> None:
    """The options of ``record``: those of every live source, its engine, live processing."""
    live = _live_sources()
    p.add_argument("--source", default="sim",
                   help=f"acquisition source: {', '.join(live)} (default: sim, the simulated test bed)")
    add_write_options(p, "output .mcap (default: recordings/<test point>.mcap)")
    _add_source_options(p, live.values(), lambda cls: f"--source {cls.name}: {cls.description}")
    g = p.add_argument_group("your engine (hardware sources)")
    add_engine_option(g, "the built-in defaults (not with --source sim: its engine is its --config)", checked=False)
    for action in p._actions:  # --rpm / --load given: a hardware source's test point (else unknown)
        if action.dest in _TEST_POINT_FLAGS and type(action) is argparse._StoreAction:
            action.__class__ = _NotedStore
    g = p.add_argument_group("live processing")
    g.add_argument("--process", action="store_true",
                   help="run the processing chain block by block beside the recording and write "
                        "its derived topics to <output>_processed.mcap (and to the viewer), with the "
                        "--engine file's [sensors] scalings; warns of what `crankpress process` would")
    add_input(g, "--encoder", expects="an encoder calibration .json",
              help="encoder calibration for --process (from `crankpress calibrate`)")
    from .can_results import add_results_can_options
    from .viewer import add_viewer_argument

    add_results_can_options(p)
    add_viewer_argument(p)


def check_source_options(args: argparse.Namespace) -> None:
    """Refuse an option of another source than the one chosen (given with a value other than its
    default), which the chosen source would silently ignore (``--duration`` with the simulator).
    ``--rpm`` / ``--load`` are a hardware source's test point, so every source takes them."""
    chosen = _record_class(args)
    mine = {o.keyword for o in chosen.options} | set(_TEST_POINT_FLAGS)
    takers: dict[str, list[str]] = {}
    for name, cls in _live_sources().items():
        for o in cls.options:
            if o.keyword not in mine and getattr(args, o.keyword, o.default) != o.default:
                takers.setdefault(o.flag, []).append(name)
    if takers:
        flag, names = next(iter(takers.items()))
        raise ValueError(f"{flag} is an option of --source {', '.join(names)}, not of --source {args.source} "
                         f"(which would ignore it); leave it out, or use --source {names[0]}")


def _make_source(args: argparse.Namespace) -> Source:
    cls = _record_class(args)
    return cls.from_options(**_option_values(cls, args))


def _live_processing(args: argparse.Namespace, source: Source, out: Path,
                     viewer_listeners: Iterable[Callable[[Any], object]],
                     extra: dict | None = None
                     ) -> tuple[LivePipeline, Recorder, ResultsCanSink | None, Callable[[Path], list[str]],
                                ProcessSummary]:
    """The pipeline as a listener writing a derived recording beside the raw one (and, with
    ``--results-can``, sending every cycle's results on CAN), and the checks of the end of the run.

    As ``crankpress process`` of the raw file with the same ``--engine``: the ADC blocks the chain sees
    are corrected by the description's ``[sensors]`` scalings (:func:`~crankpress.process.adc.adc_correction`,
    said at once as ``process`` says it), the derived file stores them, and the last element of the
    tuple, given the raw recording's path once the pipeline is finished, gives the warnings of
    :func:`~crankpress.process.offline.end_of_run_warnings` (channel order, pegging at intake BDC, the
    stated TDC offset, the ADC's clock). The :class:`~crankpress.process.offline.ProcessSummary` that
    ends it tallies the derived blocks as ``process`` does: its ``warnings`` are the markers of the whole
    run (no revolution, no firing TDC, the cycle phase not known) that ``process`` prints, and
    :func:`~crankpress.process.offline.no_usable_result` of it is ``process``'s verdict."""
    from ..process.adc import adc_correction
    from ..process.calibration import EncoderCalibration, encoder_ppr
    from ..process.derived import open_derived, pressure_provenance
    from ..process.offline import (
        ProcessSummary,
        derived_source_metadata,
        end_of_run_warnings,
        exclusion_advice,
        is_motored,
        offset_frame,
        pressure_sample,
        tdc_unknown,
    )
    from ..process.pipeline import LivePipeline, PipelineConfig
    from ..recording.info import RecordingInfo
    from ..wording import shell_word
    from .engine import engine_override, warn_default_engine

    info = RecordingInfo.from_metadata({**source.recording_metadata(), **(extra or {})})
    from ..process.offline import check_calibration_options

    check_calibration_options(info, encoder=args.encoder)
    cal = EncoderCalibration.load(args.encoder, ppr=encoder_ppr(info.metadata)) if args.encoder else None
    from ..process.offline import missing_calibration_warning

    missing = missing_calibration_warning(info.chain) if cal is None else None
    if missing is not None:  # as `process` says it; record takes no tooth table: `process` of the recording does
        print(missing + ("; `crankpress process` of the recording takes one (--tooth-calibration)"
                         if info.chain == "teeth" else ""))
    warn_default_engine(info.engine)
    config = PipelineConfig.for_recording(info, calibration=cal)
    stated = engine_override(args)  # (the recording's engine section holds it too, its [sensors] with it)
    adc = adc_correction(info, stated if stated is not None else info.engine,
                         stated=f"--engine {args.engine}" if stated is not None else "the recording's engine")
    for line in adc.notes:
        print(line)
    unknown_offset = tdc_unknown(config)
    if unknown_offset:
        then = ("the end of the recording says where the fired cycles put TDC" if config.with_pressure
                else "state it in the engine description ([engine] tdc_offset_deg, --engine)")
        print(f"warning: no tdc_offset_deg stated: the live figures count from {offset_frame(config.kind)} and are "
              f"flagged TDC_UNKNOWN; {then}")
    from ..recording.output import incomplete_path
    from .can_results import open_results_sink, refuse_without_pressure

    refuse_without_pressure(args, info.has_adc and config.with_pressure, f"--source {args.source}")
    results = open_results_sink(args, config)  # the bus opened (or refused) before any file is made

    path = processed_path(out)
    try:
        derived = open_derived(path, config, source_metadata=derived_source_metadata(info, info.engine, config, adc),
                               source_name=out.name, overwrite=args.overwrite, inputs=_record_inputs(args),
                               keep_partial_as=incomplete_path(path),
                               provenance={"engine": info.engine_note, **adc.provenance()})
    except BaseException:
        if results is not None:
            results.close()
        raise
    from .viewer import attach_combustion

    attach_combustion(viewer_listeners, config.geometry, config.metrics)
    sample = pressure_sample(config)
    tally = ProcessSummary(path=path, advice=exclusion_advice(info), motored=is_motored(info.test_point))
    if info.analog_channels is not None and config.with_pressure:
        tally.pressure = pressure_provenance(config) | {"n_cylinders": config.geometry.n_cylinders}
    sinks: list[Callable[[Any], object]] = [derived.write, tally.add, *([results] if results is not None else []),
                                            *viewer_listeners, *([sample] if config.with_pressure else [])]

    def checks(raw: Path) -> list[str]:  # the stated TDC offset is checked: record never estimates one
        options = "".join(f" {flag} {shell_word(str(v))}" for flag, v in (("--encoder", args.encoder),
                                                                        ("--engine", args.engine)) if v)
        fix = (f"`crankpress process {shell_word(str(raw))}{options}` estimates it over the whole recording and "
               "processes the recording with it") if unknown_offset else None
        return end_of_run_warnings(config, info, sample, raw, check_tdc_offset=True, unknown_offset_fix=fix)

    return LivePipeline(config, sinks=sinks, adc=adc), derived, results, checks, tally



def processed_path(out: Path) -> Path:
    """The derived recording ``record --process`` writes beside ``out``: ``<stem>_processed.mcap``,
    the name ``crankpress process`` gives it by default."""
    from ..recording.output import PROCESSED_TAG, OutputKind, default_output

    return default_output(out, OutputKind.RECORDING, PROCESSED_TAG)


def _record_inputs(args: argparse.Namespace) -> tuple[Path, ...]:
    """Files ``record`` reads (a --config, an --encoder table): never to be written over."""
    return tuple(p for p in (getattr(args, "config", None), getattr(args, "encoder", None)) if p is not None)


def run_record(args: argparse.Namespace) -> int:
    from ..recording.output import incomplete_path

    out = args.output or _default_output(args)
    if args.source == "sim" and getattr(args, "engine", None) is not None:
        raise ValueError(f"--engine {args.engine}: the simulated test bed's engine is its own configuration; "
                         "write it with `crankpress sim-config -o bed.toml`, edit [engine] there and pass "
                         "--config bed.toml (--engine is for hardware sources)")
    if args.encoder is not None and not args.process:
        raise ValueError(f"--encoder {args.encoder}: the calibration is used by the live processing only; "
                         "add --process, or leave it out and give it to `crankpress process` later")
    if refuses_existing(out, args.overwrite, _record_inputs(args)):
        return 2
    from ..recording.info import SOURCE_DURATION_KEY, read_info
    from ..recording.output import declare_output
    from ..wording import fit
    from .can_results import check_results_can
    from .viewer import block_listener, check_viewer_save, open_job_viewer

    check_source_options(args)
    check_results_can(args)
    declare_output(out, "output")
    if getattr(args, "process", False):
        declare_output(processed_path(out), "processed output")
    check_viewer_save(args)
    from ..progress import starting

    starting(f"recording {out}" + (" (simulated test bed)" if args.source.startswith("sim") else ""))
    source = _make_source(args)
    kind = source.recording_kind() if hasattr(source, "recording_kind") else None
    viewer: Viewer | None = None
    live: LivePipeline | None = None
    derived: Recorder | None = None
    results: ResultsCanSink | None = None
    checks: Callable[[Path], list[str]] | None = None
    tally: ProcessSummary | None = None
    warned: list[str] = []
    unusable: str | None = None  # process's "no usable cycle" verdict on the live derived file
    try:  # refused before recording (the engine, the --encoder, the results bus): nothing left behind
        extra = {} if args.source == "sim" else _engine_metadata(args, source)
        viewer = open_job_viewer(args, out.name, raw=True, combustion=bool(getattr(args, "process", False)),
                                 teeth=kind is not None and kind.chain == "teeth")
        listeners: list[Callable[[Any], object]] = list(block_listener(viewer, adc_stride=10))
        if getattr(args, "process", False):
            live, derived, results, checks, tally = _live_processing(args, source, out, listeners, extra)
            listeners = [live]
    except BaseException:
        if viewer is not None:  # a --viewer save leaves no partial .rrd
            viewer.abort()
        source.close()  # a live source's bus, opened when it was made
        raise
    try:
        with source:
            summary, stopped = record_interruptible(
                source, out, overwrite=args.overwrite, progress=not args.quiet, listeners=listeners,
                inputs=_record_inputs(args), keep_partial_as=incomplete_path(out), extra_metadata=extra)
        if live is not None:
            assert derived is not None  # made together by _live_processing
            # every stage flushed, a stop by a signal included: the derived file then holds what
            # `crankpress process` of the raw file kept gives (the cycles and misfire ratings the
            # stages still held), and --results-can sends them
            live.finish()
            raw = out if stopped is None else (summary.kept_path or incomplete_path(out))
            assert checks is not None and tally is not None  # made together by _live_processing
            # the markers of the whole run, then the checks of `crankpress process` of the raw file,
            # on the same cycles: what `process` prints and stores, in its order
            warned = [*tally.warnings, *checks(raw)]
            from ..process.offline import no_usable_result, warning_text
            from ..recording.info import WARNINGS_SECTION

            derived.add_final_metadata(WARNINGS_SECTION, [warning_text(w, tally.advice) for w in warned])
            unusable = no_usable_result(tally)
            duration = read_info(raw).duration_s  # the raw recording's, stored in the processed file
            if duration is not None:
                derived.add_final_metadata(SOURCE_DURATION_KEY, duration)
            if unusable is not None and not tally.flags:  # as `process`: a derived file without a cycle is
                derived.abort(keep=False)  # not kept (the raw recording is, and `process` can be run on it)
            elif stopped is None:
                derived.close()
            else:  # kept as <stem>_processed.incomplete.mcap, marked like the raw one
                from ..acquire.capture import mark_interrupted

                mark_interrupted(derived, summary, {**source.recording_metadata(), **extra})
                derived.abort()
    except BaseException as exc:
        from ..acquire.capture import NothingReceived

        if results is not None:
            results.close()
        if derived is not None:  # kept beside a kept recording; a live source that sent nothing leaves neither
            derived.abort(keep=False if isinstance(exc, NothingReceived) else None)
        kept = [p for p in (incomplete_path(out), derived and derived.kept_path) if p and Path(p).exists()]
        if viewer is not None:  # a --viewer save is kept beside a kept recording, else removed
            viewer.close() if kept else viewer.abort()
        if kept:
            print("interrupted: kept " + ", ".join(map(str, kept)) + " (incomplete)", file=sys.stderr)
        from ..acquire.sources import SourceError

        if isinstance(exc, SourceError) and not args.source.startswith("sim") and not str(exc).startswith("-"):
            # a live source's error names the source, not a file the command read (its --engine)
            raise type(exc)(f"--source {args.source}: {exc}") from None
        raise
    if stopped is not None:  # the recorder kept the finished file under its incomplete name (or a numbered one)
        out = summary.kept_path or incomplete_path(out)
    if live is not None:
        assert derived is not None  # made together by _live_processing
        assert tally is not None  # made together by _live_processing
        counts = ", ".join(f"{v} {k}" for k, v in sorted(live.counts.items()))
        kept_derived = derived.kept_path or derived.path
        print(f"live processing wrote {kept_derived}" if kept_derived.exists() else
              f"live processing derived nothing to use ({kept_derived} not kept)")
        print(fit(f"  {counts}"))
        from ..process.offline import warning_line

        for w in warned:  # as `crankpress process` prints them
            print(fit(warning_line(w, tally.advice)))
        from ..process.offline import exclusion_lines

        for line in exclusion_lines(tally):  # the revolutions excluded (a lost CAN frame), the cycles skipped
            print(fit(line))
        if unusable is not None:  # the recording itself is whole: record's status stays 0
            verdict = (f"{kept_derived} kept for its flags (crankpress info)" if kept_derived.exists() else
                       "no processed file kept")
            print(fit(f"  warning: live processing: no usable cycle ({unusable}): {verdict}; the recording {out} "
                      "is kept whole"))
    if results is not None:
        results.close()
        print(fit(f"  {results.summary()}"))
    if viewer is not None:
        viewer.close()
    print(f"\nrecorded {out}")
    print(data_line(out, summary.messages))
    print(size_line(out, summary.bytes_data))
    print(f"  {seconds(summary.wall_s)} wall clock = {factor(summary.realtime_factor)} real time")
    _print_block_counts(summary.counts)
    for err in summary.listener_errors:
        print(f"  warning: live listener dropped: {err}")
    _print_stream_counts(source)
    print(f"next: crankpress info {shell_word(out)}")
    return say_interrupted(out, summary, stopped)


def data_line(path: Path, messages: int) -> str:
    """The report's line on how much data a new recording holds: its duration (the one
    :attr:`~crankpress.recording.info.RecordingInfo.duration_s`) and its messages."""
    from ..recording.info import read_info
    from ..wording import plural, seconds

    duration = read_info(path).duration_s
    span = "no raw samples or edges" if duration is None else f"{seconds(duration)} of data"
    return f"  {span} (from the first to the last sample or edge), {plural(messages, 'message')}"


def size_line(path: Path, bytes_data: int) -> str:
    """The report's line on a new recording's size on disk against the messages it holds."""
    size = path.stat().st_size
    share = f"{100 * size / bytes_data:.0f} % of" if bytes_data else "for"
    return (f"  {size / 1e6:.2f} MB on disk: {share} the {bytes_data / 1e6:.2f} MB of messages it holds "
            "(compressed, with its metadata)")


def _print_block_counts(counts: dict) -> None:
    """One line per block type written, with its count."""
    from ..wording import plural

    for name, count in sorted(counts.items()):
        print(f"  {name:<16} {plural(count, 'block'):>14}")


def _print_stream_counts(source: Source) -> None:
    """Frame and fault counts of a CAN tooth stream (nothing for other sources)."""
    dec = getattr(source, "decoder", None)
    if dec is None:
        return
    from ..wording import plural

    c = dec.counts
    print(f"  CAN: {plural(c['frames'], 'stream frame')} ({c['status_frames']} status), "
          f"{plural(c['teeth'], 'tooth', 'teeth')}, {plural(c['ignored_frames'], 'frame')} of other ids ignored")
    faults = {k: v for k, v in c.items() if k in dec.FAULT_KINDS and v}
    if faults:
        print("  marked in /events: " + ", ".join(f"{k}={v}" for k, v in faults.items()))
    ended = getattr(source, "ended_by", "")
    if ended:  # a bus that fell silent ends a recording: say so, a stream that was to go on is cut there
        print(f"  ended by {ended}")


def add_import(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "import", run_import,
        help="import a TDMS, MDF4 (.mf4), text/CSV (.csv .tsv .txt) or CAN log (.blf .asc .log .trc) file into an MCAP "
             "recording",
        description=(
            "Turn a foreign recording into the same raw blocks a live recording holds. "
            "TDMS (LabVIEW/NI, needs the tdms extra), MDF4 (the mdf extra) and text/CSV exports need a mapping file "
            "(--map, docs/importing.md) from their channel names to roles; CAN logs are "
            "decoded with the tooth-stream layout (docs/can-frame-layout.md), frames of "
            "other identifiers are ignored. An existing output is never overwritten."
        ),
        epilog=(
            "examples:\n"
            "  crankpress import run.tdms --map bed.toml -o recordings/run.mcap\n"
            "  crankpress import run.mf4 --map bed.toml -o recordings/run.mcap\n"
            "  crankpress import vehicle.blf -o recordings/vehicle.mcap --tooth-id 0x3A0\n"
            "  crankpress import scope.csv --map hall.toml -o recordings/scope.mcap\n"
            "  crankpress import export.txt --map bench.toml -o recordings/bench.mcap"
        ),
    )
    add_when_parsed(sub, "import", lambda: _add_import_options(p))


def _add_import_options(p: argparse.ArgumentParser) -> None:
    """The options of ``import``: its file, the engine and test point, those of every file source."""
    readers = _file_sources()
    add_input(p, "file", expects="a file of one of the known suffixes ("
              + ", ".join(sorted(s for c in readers.values() for s in c.suffixes)) + ")",
              help="input, read by the source of its suffix: "
                   + "; ".join(f"{' '.join(c.suffixes)} ({n})" for n, c in readers.items()))
    from ..recording.output import OutputKind

    add_write_options(p, f"output .mcap ({beside_input(OutputKind.RECORDING, example='x.tdms')})")
    g = p.add_argument_group("your engine and test point")
    add_engine_option(g, "the mapping's [engine] table", checked=False)
    g.add_argument("--rpm", type=POSITIVE_FLOAT, default=None, action=_NotedStore,
                   help="engine speed of the recording, rpm (overrides [operating_point] speed_rpm)")
    g.add_argument("--load", type=FINITE_FLOAT, default=None, action=_NotedStore,
                   help="engine load (brake torque) of the recording, N m (overrides [operating_point] load_nm)")
    _add_source_options(p, readers.values(), lambda cls: f"{' '.join(cls.suffixes)} ({cls.name}): {cls.description}",
                        ("options of several formats", lambda cls: cls.name))


def _import_source(args: argparse.Namespace) -> Source:
    from ..acquire.sources import source_for_file
    from ..recording.info import RecordingKind

    cls = source_for_file(args.file)
    mapping = getattr(args, "mapping", None)
    if mapping is None:
        from ..acquire.can_import import CanLogSource, is_python_can_csv

        if is_python_can_csv(args.file):  # a .csv CAN log of python-can, not a text table
            cls = CanLogSource
    if cls.kind is not RecordingKind.ANGLE_DOMAIN and mapping is not None:
        from ..acquire.angle_import import AngleSource, is_angle_mapping

        if is_angle_mapping(mapping):  # a text table of pressure per crank angle ([angle] in the mapping)
            cls = AngleSource
    if cls.kind is RecordingKind.ANGLE_DOMAIN:  # its speed: the mapping's, else --rpm or the --engine file's
        from .engine import engine_override

        desc = engine_override(args)
        rpm = _given(args, "rpm") or (desc.operating_point.get("speed_rpm") if desc is not None else None)
        return cls.from_options(args.file, mapping=mapping, speed_rpm=rpm)
    return cls.from_options(args.file, **_option_values(cls, args))


def run_import(args: argparse.Namespace) -> int:
    from ..recording.output import OutputKind
    from ..wording import fit

    output_or_default(args, args.file, OutputKind.RECORDING)
    inputs = (args.file, *(p for p in (getattr(args, "mapping", None), args.engine) if p is not None))
    if refuses_existing(args.output, args.overwrite, inputs):
        return 2
    from ..progress import starting

    starting(f"importing {args.file} into {args.output}")
    source = _import_source(args)
    mapping = getattr(source, "map", None)
    extra = _engine_metadata(args, source, getattr(mapping, "engine", None))
    with source:
        summary, stopped = record_interruptible(source, args.output, overwrite=args.overwrite,
                                                 progress=not args.quiet, inputs=inputs, extra_metadata=extra)
    if stopped is not None:
        print(f"interrupted by {stopped}: nothing written to {args.output} (run the import again)", file=sys.stderr)
        return 130
    print(fit(f"imported {args.file} -> {args.output}"))
    print(data_line(args.output, summary.messages))
    _print_block_counts(summary.counts)
    _print_stream_counts(source)
    notes = getattr(source, "notes", None)  # what a mapped file's import decided (time column, edge lists, glitches)
    for line in notes() if callable(notes) else ():
        print(fit("  " + line))
    print(f"next: crankpress info {shell_word(args.output)}")
    return 0



def add_sim_config(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "sim-config", run_sim_config,
        help="write the simulated test bed's default parameters as TOML",
        description=(
            "Write every parameter of the simulated test bed (engine geometry, combustion and "
            "its cycle-to-cycle variation, crank train, coupling, dynamometer, encoder, "
            "counters, pressure sensors, ADC, coast-down rig) with its default value. Edit "
            "the file and pass it to `crankpress record --config FILE`."
        ),
        epilog="example:\n  crankpress sim-config -o bed.toml && crankpress record --config bed.toml",
    )
    add_output(p, "output .toml (default: print it, to read or to redirect; no file is written unasked)")
    add_overwrite(p)


def run_sim_config(args: argparse.Namespace) -> int:
    from ..acquire.sim.config import SimConfig

    text = SimConfig().to_toml()
    if args.output is None:
        print(text)
        return 0
    from ..recording.output import OutputKind, atomic_output

    if refuses_existing(args.output, args.overwrite, what=OutputKind.SIM_CONFIG):
        return 2
    with atomic_output(args.output, overwrite=args.overwrite, what=OutputKind.SIM_CONFIG) as tmp:
        tmp.write_text(text)
    print(f"wrote {args.output}")
    return 0


COMMANDS = (add_record, add_import, add_sim_config)
