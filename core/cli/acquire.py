"""Command-line front ends of the acquire stage: record, import, info, recover, sim-config."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import signal
import sys
import threading
import warnings
from pathlib import Path

from .engine import add_engine_option
from .options import add_command, add_input, add_output, add_write_options

DEFAULT_DIR = Path("recordings")


def _live_sources() -> dict:
    """Registered sources ``record --source`` offers (those that import no files), name -> class."""
    from ..acquire.sources import available_sources

    return {n: c for n, c in available_sources().items() if not c.suffixes}


def _file_sources() -> dict:
    """Registered sources ``import FILE`` chooses from by suffix, name -> class."""
    from ..acquire.sources import available_sources

    return {n: c for n, c in available_sources().items() if c.suffixes}


def _add_source_options(parser, classes, title) -> None:
    """The declared options of every source class, one argument group per source.

    An option several sources declare alike (the CAN layout, ``--duration``) is added
    once, in the group of the first; later groups name it. An option argparse refuses
    (a plug-in source reusing a command's own flag) is left out with a warning.
    """
    from ..acquire.sources import SourceWarning

    seen = set()
    for cls in classes:
        shared = [o.flag for o in cls.options if o.flag in seen]
        group = parser.add_argument_group(title(cls), f"also takes {', '.join(shared)}" if shared else None)
        for o in cls.options:
            if o.flag in seen:
                continue
            kwargs = {"dest": o.keyword, "help": o.help.replace("%", "%%")}
            if o.type is bool:
                kwargs["action"] = "store_true"
            else:
                kwargs.update(type=o.type, default=o.default, metavar=o.flag.lstrip("-").replace("-", "_").upper())
            try:
                group.add_argument(o.flag, **kwargs)
            except argparse.ArgumentError as exc:
                warnings.warn(f"source {cls.name!r}: option {o.flag} left out: {exc}", SourceWarning, stacklevel=2)
            seen.add(o.flag)


#: Options whose value, when given to ``record`` with a hardware source, is the recorded test point.
_TEST_POINT_FLAGS = ("rpm", "load")


class _NotedStore(argparse._StoreAction):
    """A stored option that also notes, in ``args.given``, that it was given on the command line."""

    def __call__(self, parser, namespace, values, option_string=None):
        super().__call__(parser, namespace, values, option_string)
        namespace.given = {*getattr(namespace, "given", ()), self.dest}


def _given(args, name: str):
    """The value of option ``name`` when it was given on the command line (see :class:`_NotedStore`), else None."""
    return getattr(args, name, None) if name in getattr(args, "given", ()) else None


def _option_values(cls, args) -> dict:
    """Keyword arguments of ``cls.from_options`` from the parsed command line."""
    return {o.keyword: getattr(args, o.keyword, o.default) for o in cls.options}


def _engine_metadata(args, source, mapped=None) -> dict:
    """The ``engine`` and ``test_point`` sections a hardware or imported recording stores:
    ``--engine`` > the mapping's ``[engine]`` > the source's own; nothing when none says."""
    from .engine import engine_override, test_point_section

    desc = engine_override(args) or mapped
    extra = {}
    if desc is not None:
        extra["engine"] = desc.to_metadata(with_source=True)
    tp = test_point_section(desc, _given(args, "rpm"), _given(args, "load"))
    if tp is not None:
        extra["test_point"] = {**source.metadata().get("test_point", {}), **tp}
    return extra


def _record_class(args):
    """The class of ``record --source NAME`` (a SourceError for unknown and file sources)."""
    from ..acquire.sources import SourceError, available_sources, source_class

    cls = available_sources().get(args.source) or source_class(args.source)
    if cls.suffixes:
        raise SourceError(f"source {args.source!r} reads {', '.join(cls.suffixes)} files; "
                          "bring them in with `crankpress import FILE -o OUT.mcap`")
    return cls


def _default_output(args) -> Path:
    cls = _record_class(args)
    return DEFAULT_DIR / f"{cls.recording_stem(**_option_values(cls, args))}.mcap"


def add_record(sub) -> None:
    live = _live_sources()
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
    p.add_argument("--source", default="sim",
                   help=f"acquisition source: {', '.join(live)} (default: sim, the simulated test bed)")
    add_write_options(p, "output .mcap (default: recordings/<test point>.mcap)")
    _add_source_options(p, live.values(), lambda cls: f"--source {cls.name}: {cls.description}")
    g = p.add_argument_group("your engine (hardware sources)")
    add_engine_option(g, "the built-in defaults (not with --source sim: its engine is its --config)")
    for action in p._actions:  # --rpm / --load given: a hardware source's test point (else unknown)
        if action.dest in _TEST_POINT_FLAGS and type(action) is argparse._StoreAction:
            action.__class__ = _NotedStore
    g = p.add_argument_group("live processing")
    g.add_argument("--process", action="store_true",
                   help="run the processing chain block by block beside the recording and write "
                        "its derived topics to <output>_processed.mcap (and to the viewer)")
    add_input(g, "--encoder", expects="an encoder calibration .json",
              help="encoder calibration for --process (from `crankpress calibrate`)")
    from .viewer import add_viewer_argument

    add_viewer_argument(p)


def _make_source(args):
    cls = _record_class(args)
    return cls.from_options(**_option_values(cls, args))


def _live_processing(args, source, out, viewer_listeners, extra=None):
    """The pipeline as a listener writing a derived recording beside the raw one."""
    from ..process.calibration import EncoderCalibration, encoder_ppr
    from ..process.derived import open_derived
    from ..process.offline import engine_as_processed
    from ..process.pipeline import LivePipeline, PipelineConfig
    from ..recording.info import RecordingInfo
    from .engine import warn_default_engine

    info = RecordingInfo.from_metadata({**source.recording_metadata(), **(extra or {})})
    cal = EncoderCalibration.load(args.encoder, ppr=encoder_ppr(info.metadata)) if args.encoder else None
    warn_default_engine(info.engine)
    config = PipelineConfig.for_recording(info, calibration=cal)
    from ..recording.output import incomplete_path

    path = out.with_name(out.stem + "_processed.mcap")
    derived = open_derived(path, config, source_metadata={**info.metadata,
                                                         "engine": engine_as_processed(info.engine, config)},
                           source_name=out.name, overwrite=args.overwrite, inputs=_record_inputs(args),
                           keep_partial_as=incomplete_path(path), provenance={"engine": info.engine_note})
    return LivePipeline(config, sinks=[derived.write, *viewer_listeners]), derived


@contextlib.contextmanager
def _signals_end_recording():
    """SIGINT, SIGTERM and SIGHUP end a recording like Ctrl-C while inside.

    The first signal asks :func:`~crankpress.acquire.capture.record` to stop after the block
    in hand (:func:`~crankpress.acquire.capture.request_stop`), so the writer is never cut
    mid-chunk; a second one raises :class:`~crankpress.acquire.capture.StopRecording` at
    once (a source that hangs). The previous handlers are restored on exit."""
    from ..acquire.capture import StopRecording, _stop_requested, request_stop

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = []
    _stop_requested.clear()

    def handler(signum, frame):
        fired.append(signum)
        if len(fired) == 1:
            request_stop(signal.Signals(signum).name)
        elif len(fired) == 2:
            raise StopRecording(signal.Signals(fired[0]).name)

    names = [n for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n)]
    previous = {n: signal.signal(getattr(signal, n), handler) for n in names}
    try:
        yield
    finally:
        for n, h in previous.items():
            signal.signal(getattr(signal, n), h)
        _stop_requested.clear()


def _record_interruptible(source, out, **kwargs):
    """``record(...)`` under :func:`_signals_end_recording`; returns ``(summary, signal name or None)``."""
    from ..acquire.capture import record

    try:
        with _signals_end_recording():
            return record(source, out, **kwargs), None
    except KeyboardInterrupt as exc:
        summary = getattr(exc, "summary", None)
        if summary is None:  # before the file was opened: nothing to finish
            raise
        return summary, summary.interrupted


def _say_interrupted(out: Path, summary, stopped: str | None) -> int:
    """Exit status of a recording command: 0, or 130 (after one stderr line) when it was
    ended early by Ctrl-C, SIGTERM or SIGHUP (all alike: 128 + SIGINT)."""
    if stopped is None:
        return 0
    print(f"interrupted by {stopped}: kept {out}, complete with the {summary.duration_s:.2f} s recorded "
          "(marked interrupted in its metadata and /events)", file=sys.stderr)
    return 130


def _refuses_existing(out: Path, overwrite: bool, inputs=()) -> bool:
    """True (after saying so on stderr) when ``out`` exists and ``--overwrite`` was not given,
    or ``out`` is one of ``inputs`` (refused with ``--overwrite`` too)."""
    from ..recording.output import check_output

    try:
        check_output(out, inputs=inputs, overwrite=overwrite, what="a recording")
    except (FileExistsError, ValueError, IsADirectoryError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return True
    return False


def _record_inputs(args) -> tuple:
    """Files ``record`` reads (a --config, an --encoder table): never to be written over."""
    return tuple(p for p in (getattr(args, "config", None), getattr(args, "encoder", None)) if p is not None)


def run_record(args) -> int:
    from ..recording.output import incomplete_path

    out = args.output or _default_output(args)
    if args.source == "sim" and getattr(args, "engine", None) is not None:
        raise ValueError(f"--engine {args.engine}: the simulated test bed's engine is its own configuration; "
                         "write it with `crankpress sim-config -o bed.toml`, edit [engine] there and pass "
                         "--config bed.toml (--engine is for hardware sources)")
    if _refuses_existing(out, args.overwrite, _record_inputs(args)):
        return 2
    from .viewer import block_listener, open_job_viewer

    source = _make_source(args)
    extra = {} if args.source == "sim" else _engine_metadata(args, source)
    viewer = open_job_viewer(args, out.name, raw=True)
    listeners = block_listener(viewer, adc_stride=10)
    live = derived = None
    if getattr(args, "process", False):
        live, derived = _live_processing(args, source, out, listeners, extra)
        listeners = [live]
    try:
        with source:
            summary, stopped = _record_interruptible(
                source, out, overwrite=args.overwrite, progress=not args.quiet, listeners=listeners,
                inputs=_record_inputs(args), keep_partial_as=incomplete_path(out), extra_metadata=extra)
        if live is not None:
            if stopped is None:
                live.finish()
                derived.close()
            else:
                derived.abort()
    except BaseException:
        if derived is not None:
            derived.abort()
        kept = [p for p in (incomplete_path(out), derived and derived.kept_path) if p and Path(p).exists()]
        if kept:
            print("interrupted: kept " + ", ".join(map(str, kept)) + " (incomplete)", file=sys.stderr)
        raise
    if stopped is not None:  # the recorder kept the finished file under its incomplete name
        out = incomplete_path(out)
    if live is not None:
        counts = ", ".join(f"{v} {k}" for k, v in sorted(live.counts.items()))
        print(f"live processing wrote {derived.kept_path or derived.path}: {counts}")
    if viewer is not None:
        viewer.close()
    size = out.stat().st_size
    print(f"\nrecorded {out}")
    print(f"  {summary.duration_s:.2f} s of data, {summary.messages} messages, "
          f"{size / 1e6:.1f} MB on disk ({summary.bytes_data / max(size, 1):.1f}x compression)")
    print(f"  {summary.wall_s:.1f} s wall clock = {summary.realtime_factor:.1f}x real time")
    for name, count in sorted(summary.counts.items()):
        print(f"  {name:<16} {count:>7} blocks")
    for err in summary.listener_errors:
        print(f"  warning: live listener dropped: {err}")
    _print_stream_counts(source)
    print(f"next: crankpress info {out}")
    return _say_interrupted(out, summary, stopped)


def _print_stream_counts(source) -> None:
    """Frame and fault counts of a CAN tooth stream (nothing for other sources)."""
    dec = getattr(source, "decoder", None)
    if dec is None:
        return
    c = dec.counts
    print(f"  CAN: {c['frames']} stream frames ({c['status_frames']} status), {c['teeth']} teeth, "
          f"{c['ignored_frames']} frames of other ids ignored")
    faults = {k: v for k, v in c.items() if k in dec.FAULT_KINDS and v}
    if faults:
        print("  marked in /events: " + ", ".join(f"{k}={v}" for k, v in faults.items()))


def add_import(sub) -> None:
    readers = _file_sources()
    p = add_command(
        sub, "import", run_import,
        help="import a TDMS, text/CSV (.csv .tsv .txt) or CAN log (.blf .asc .log .trc) file into an MCAP recording",
        description=(
            "Turn a foreign recording into the same raw blocks a live recording holds. "
            "TDMS (LabVIEW/NI, needs the tdms extra) and text/CSV exports need a mapping file "
            "(--map, docs/importing.md) from their channel names to roles; CAN logs are "
            "decoded with the tooth-stream layout (docs/can-frame-layout.md), frames of "
            "other identifiers are ignored. An existing output is never overwritten."
        ),
        epilog=(
            "examples:\n"
            "  crankpress import run.tdms --map bed.toml -o recordings/run.mcap\n"
            "  crankpress import vehicle.blf -o recordings/vehicle.mcap --tooth-id 0x3A0\n"
            "  crankpress import scope.csv --map hall.toml -o recordings/scope.mcap\n"
            "  crankpress import export.txt --map bench.toml -o recordings/bench.mcap"
        ),
    )
    add_input(p, "file", expects="a file of one of the known suffixes ("
              + ", ".join(sorted(s for c in readers.values() for s in c.suffixes)) + ")",
              help="input, read by the source of its suffix: "
                   + "; ".join(f"{' '.join(c.suffixes)} ({n})" for n, c in readers.items()))
    add_write_options(p, "output .mcap", required=True)
    g = p.add_argument_group("your engine and test point")
    add_engine_option(g, "the mapping's [engine] table")
    g.add_argument("--rpm", type=float, default=None, action=_NotedStore,
                   help="engine speed of the recording, rpm (overrides [operating_point] speed_rpm)")
    g.add_argument("--load", type=float, default=None, action=_NotedStore,
                   help="engine load (brake torque) of the recording, N m (overrides [operating_point] load_nm)")
    _add_source_options(p, readers.values(), lambda cls: f"{' '.join(cls.suffixes)} ({cls.name}): {cls.description}")


def _import_source(args):
    from ..acquire.sources import source_for_file

    cls = source_for_file(args.file)
    return cls.from_options(args.file, **_option_values(cls, args))


def run_import(args) -> int:
    inputs = (args.file, *(p for p in (getattr(args, "mapping", None), args.engine) if p is not None))
    if _refuses_existing(args.output, args.overwrite, inputs):
        return 2
    if args.rpm is not None and not (math.isfinite(args.rpm) and args.rpm > 0):
        raise ValueError(f"--rpm {args.rpm}: the engine speed must be a number > 0 rpm, e.g. --rpm 1200")
    if args.load is not None and not math.isfinite(args.load):
        raise ValueError(f"--load {args.load}: the load must be a finite number of N m, e.g. --load 15")
    source = _import_source(args)
    mapping = getattr(source, "map", None)
    extra = _engine_metadata(args, source, getattr(mapping, "engine", None))
    with source:
        summary, stopped = _record_interruptible(source, args.output, overwrite=args.overwrite,
                                                 progress=not args.quiet, inputs=inputs, extra_metadata=extra)
    if stopped is not None:
        print(f"interrupted by {stopped}: nothing written to {args.output} (run the import again)", file=sys.stderr)
        return 130
    print(f"imported {args.file} -> {args.output}: {summary.messages} messages, "
          f"{summary.duration_s:.2f} s of data")
    for name, count in sorted(summary.counts.items()):
        print(f"  {name:<16} {count:>7} blocks")
    _print_stream_counts(source)
    print(f"next: crankpress info {args.output}")
    return 0


def add_info(sub) -> None:
    p = add_command(
        sub, "info", run_info,
        help="show topics, counts, duration, test point and metadata of a recording",
        description=(
            "Summarise a crankpress recording: every topic with its message type and count, "
            "the duration, the test point, and the metadata sections (engine, sensors, "
            "scalings, seed, format version). Every chunk is decompressed and its CRC checked "
            "first (--quick skips that): a damaged or cut-off file is listed by damaged byte "
            "range with what `crankpress recover` would keep, and info exits with status 2."
        ),
        epilog="example:\n  crankpress info recordings/sim_1000rpm_10Nm_seed0.mcap",
    )
    add_input(p, "file", expects="a .mcap recording", help="recording (.mcap)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quick", action="store_true",
                   help="read only the summary; skip decompressing every chunk and checking its CRC")


def _short(value):
    """A number rounded to 6 significant digits for display; anything else unchanged."""
    if isinstance(value, float):
        return float(f"{value:.6g}")
    if isinstance(value, list):
        return [_short(v) for v in value]
    if isinstance(value, dict):
        return {k: _short(v) for k, v in value.items()}
    return value


def _fmt_section(value, indent="    ") -> list[str]:
    lines = []
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, dict):
                lines.append(f"{indent}{key}:")
                lines += _fmt_section(item, indent + "  ")
            else:
                text = json.dumps(_short(item))
                lines.append(f"{indent}{key}: {text if len(text) < 90 else text[:87] + '...'}")
    else:
        lines.append(f"{indent}{json.dumps(value)}")
    return lines


def _print_damage(res) -> None:
    """The damaged byte ranges and dropped chunks of a scan, and what recover would keep."""
    print(f"{res.path}: {len(res.damage)} damaged byte range(s) in {res.size} B:")
    for d in res.damage:
        print(f"  {d}")
    for c in res.chunks:
        if not c.kept:
            print(f"  chunk at byte {c.offset}: dropped: {c.reason}")
    print(f"recover would keep {len(res.kept_chunks)} of {len(res.chunks)} chunks "
          f"({res.kept_messages()} messages), {len(res.metadata)} metadata records, "
          f"{len(res.attachments)} attachments: crankpress recover {res.path} -o FIXED.mcap")


def run_info(args) -> int:
    from ..recording.reader import RecordingError, open_recording

    verified = None
    if not args.quick:
        from ..recording.scan import scan

        res = scan(args.file)
        if res.damaged or not res.complete:
            if args.json:
                print(json.dumps({
                    "file": str(args.file), "damaged": True,
                    "damage": [{"start": d.start, "end": d.end, "reason": d.reason} for d in res.damage],
                    "chunks": [{"offset": c.offset, "end": c.end, "kept": c.kept, "reason": c.reason,
                                "messages": c.messages} for c in res.chunks],
                }, indent=2))
            else:
                _print_damage(res)
            raise RecordingError(res.summary_line())
        verified = len(res.chunks)
    rec = open_recording(args.file)
    topics = rec.topics()
    t0, t1 = rec.time_range_ns()
    attachments = rec.attachments()
    if args.json:
        print(json.dumps({
            "file": str(args.file),
            "format_version": rec.format_version,
            "duration_s": (t1 - t0) / 1e9,
            "topics": {t.topic: {"message": t.message, "count": t.count} for t in topics},
            "metadata": rec.metadata,
            "attachments": {k: {"media_type": v[0], "bytes": len(v[1])} for k, v in attachments.items()},
        }, indent=2))
        return 0
    size = args.file.stat().st_size
    print(f"{args.file}  ({size / 1e6:.1f} MB, format v{rec.format_version}, {rec.root.get('writer', '?')})")
    tp = dict(rec.metadata.get("test_point", {}) or {})
    if tp.get("speed_rpm") is None and tp.get("mode") != "coast_down":
        from ..process.offline import measured_speed_rpm

        speed = measured_speed_rpm(rec)
        if speed is not None:  # the recording does not say: measured (mean crank speed), load unknown
            tp = {**tp, "speed_rpm": f"{speed:.1f} (measured)", "load_nm": tp.get("load_nm", "?")}
    if tp:
        print("test point: " + ", ".join(f"{k}={_short(v)}" for k, v in tp.items()))
    from ..process.offline import describe_engine
    from ..recording.info import RecordingInfo

    rinfo = RecordingInfo.from_metadata(rec.metadata, [t.topic for t in topics], path=args.file)
    if rinfo.kind is not None:
        print(f"kind: {rinfo.kind.value}" + (" (the tooth before the gap left out)"
                                              if rinfo.chain == "teeth" and rinfo.skip_tooth_beside_gap else ""))
    print(describe_engine(rinfo.engine, rinfo.engine_note))
    stop = rec.metadata.get("interrupted")
    if isinstance(stop, dict) and stop.get("interrupted"):
        cycles = (f", {stop['cycles']} of {stop['requested_cycles']} cycles"
                  if stop.get("cycles") is not None and stop.get("requested_cycles") else "")
        print(f"INTERRUPTED by {stop.get('signal', '?')} after {_short(stop.get('duration_s'))} s of data{cycles}")
    print(f"duration: {(t1 - t0) / 1e9:.3f} s of log time")
    if verified is not None:
        print(f"integrity: {verified} chunks, every CRC verified")
    print("topics:")
    for t in topics:
        print(f"  {t.topic:<24} {t.message:<16} {t.count:>8} messages")
    if any(t.topic == "/raw/adc" for t in topics):
        print("analogue channels:")
        print("\n".join(_analog_lines(rec)))
    if attachments:
        print("attachments:")
        for name, (media, data) in attachments.items():
            print(f"  {name} ({media}, {len(data)} bytes)")
    print("metadata:")
    for section, value in rec.metadata.items():
        if section == "simulator":
            print(f"  {section}: (full simulator configuration; crankpress info --json shows it)")
            continue
        print(f"  {section}:")
        print("\n".join(_fmt_section(value)))
    return 0


def _analog_lines(rec) -> list:
    """One line per analogue channel: what is stored, its scaling and where the scaling came from."""
    from ..recording.reader import RecordingError

    try:  # the first analogue block (info --quick on a damaged file: the summary's word is all there is)
        block = next((b for _, _, b in rec.iter_messages(["/raw/adc"])), None)
    except RecordingError as exc:
        return [f"  (the first analogue block cannot be read: {exc})"]
    if block is None:
        return ["  (no analogue block)"]
    md = rec.metadata
    found = {**{r: v for r, v in (md.get("sensors", {}).get("adc", {}) or {}).items() if isinstance(v, dict)},
             **(md.get("csv", {}).get("analog", {}) or {})}
    stored = "int16 codes" if block.codes.dtype.kind == "i" else f"{block.codes.dtype.name} samples"
    source = md.get("source", {})
    default = f"as the source wrote it ({source.get('name', '?') if isinstance(source, dict) else source})"
    lines = []
    for ch in block.channels:
        src = found[ch.name].get("scaling", default) if isinstance(found.get(ch.name), dict) else default
        lines.append(f"  {ch.name:<8} {stored}, value = (x * {ch.volts_per_code:.9g} + {ch.volts_offset:.9g}) "
                     f"* {ch.unit_per_volt:.9g} + {ch.unit_offset:.9g} {ch.unit}; scaling: {src}")
    return lines


def add_recover(sub) -> None:
    p = add_command(
        sub, "recover", run_recover,
        help="rewrite a cut-off or damaged recording (crash, kill -9, bad disk) whole",
        description=(
            "Copy every message of every intact chunk of an interrupted or damaged recording "
            "into a new, finished file: damaged chunks (CRC mismatch, cut off, bad zstd frame) "
            "are skipped and reported, the chunks after them kept; a damaged summary or footer "
            "is rebuilt. The input is only read; the output must be a new file."
        ),
        epilog="example:\n  crankpress recover recordings/crashed.mcap -o recordings/crashed_fixed.mcap",
    )
    add_input(p, "file", expects="a .mcap recording", help="the interrupted recording")
    add_write_options(p, "new output file", required=True, quiet=False)


def run_recover(args) -> int:
    from ..recording.recover import recover

    report = recover(args.file, args.output, overwrite=args.overwrite)
    state = "was already complete" if report.was_complete else "was cut off or damaged"
    print(f"{args.file} {state}; wrote {args.output}")
    kept = len(report.chunks) - len(report.dropped_chunks)
    print(f"  kept {report.messages} messages ({kept} of {len(report.chunks)} chunks) up to log time "
          f"{report.last_time_ns / 1e9:.3f} s, {report.metadata} metadata records, "
          f"{report.attachments} attachments")
    for c in report.dropped_chunks:
        print(f"  dropped chunk at bytes {c.offset}-{c.end}: {c.reason}")
    for d in report.damage:
        print(f"  damaged {d}")
    if report.orphan_messages:
        print(f"  dropped {report.orphan_messages} messages whose channel definition was lost")
    return 0


def add_sim_config(sub) -> None:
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
    add_output(p, "output .toml (default: print)")


def run_sim_config(args) -> int:
    from ..acquire.sim.config import SimConfig

    text = SimConfig().to_toml()
    if args.output is None:
        print(text)
        return 0
    from ..recording.output import atomic_output

    if _refuses_existing(args.output, False):
        return 2
    with atomic_output(args.output, what="a configuration") as tmp:
        tmp.write_text(text)
    print(f"wrote {args.output}")
    return 0


COMMANDS = (add_record, add_import, add_info, add_recover, add_sim_config)
