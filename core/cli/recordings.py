"""Command-line tools for recording files of any source: info (what a file holds, its damage)
and recover (a recording killed mid-way, rewritten whole)."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

from ..wording import shell_word
from .options import add_command, add_input, add_write_options, beside_input, output_or_default

#: The default name's tag of ``recover``: ``x.mcap`` -> ``x_recovered.mcap``.
RECOVERED_TAG = "_recovered"

if TYPE_CHECKING:
    from ..recording.info import RecordingInfo
    from ..recording.reader import Recording
    from ..recording.scan import ScanResult


def add_info(sub: argparse._SubParsersAction) -> None:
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


def _short(value: Any) -> Any:
    """A number rounded to 6 significant digits for display; anything else unchanged."""
    if isinstance(value, float):
        return float(f"{value:.6g}")
    if isinstance(value, list):
        return [_short(v) for v in value]
    if isinstance(value, dict):
        return {k: _short(v) for k, v in value.items()}
    return value


def _fmt_section(value: Any, indent: str = "    ") -> list[str]:
    lines = []
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, dict):
                lines.append(f"{indent}{key}:")
                lines += _fmt_section(item, indent + "  ")
            else:
                from ..wording import MAX_LINE_CHARS

                head, text = f"{indent}{key}: ", json.dumps(_short(item))
                room = max(MAX_LINE_CHARS - len(head), 20)
                lines.append(head + (text if len(text) <= room else text[:room - 3] + "..."))
    else:
        lines.append(f"{indent}{json.dumps(value)}")
    return lines


def _print_damage(res: ScanResult) -> None:
    """The damaged byte ranges and dropped chunks of a scan, and what recover would keep."""
    from ..wording import fit, plural

    print(f"{res.path}: {plural(len(res.damage), 'damaged byte range')} in {res.size} B:")
    for d in res.damage:
        print(f"  {d}")
    for c in res.chunks:
        if not c.kept:
            print(f"  chunk at byte {c.offset}: dropped: {c.reason}")
    for part in res.parts[1:]:
        print(f"  another MCAP file starts at byte {part.start}: files written one after the other")
    if len(res.parts) > 1:
        first = [c for c in res.kept_chunks if res.part_at(c.offset) == 0]
        print(fit(f"recover would keep the first file's {plural(len(first), 'intact chunk')} "
                  f"({plural(sum(c.messages for c in first), 'message')}) and, with --split, write each further "
                  "file to its own:"))
        print(f"  crankpress recover {shell_word(res.path)} -o FIXED.mcap --split")
        return
    print(fit(f"recover would keep {len(res.kept_chunks)} of {plural(len(res.chunks), 'chunk')} "
              f"({plural(res.kept_messages(), 'message')}), {plural(len(res.metadata), 'metadata record')}, "
              f"{plural(len(res.attachments), 'attachment')}:"))
    print(f"  crankpress recover {shell_word(res.path)} -o FIXED.mcap")


def run_info(args: argparse.Namespace) -> int:
    from ..recording.reader import RecordingError, open_recording

    verified = None
    if not args.quick:
        from ..recording.scan import scan

        res = scan(args.file)
        if res.damaged or not res.complete:
            if args.json:
                print(json.dumps({
                    "file": str(args.file), "damaged": True,
                    "mcap_files_at": [part.start for part in res.parts],
                    "damage": [{"start": d.start, "end": d.end, "reason": d.reason} for d in res.damage],
                    "chunks": [{"offset": c.offset, "end": c.end, "kept": c.kept, "reason": c.reason,
                                "messages": c.messages} for c in res.chunks],
                }, indent=2))
            else:
                _print_damage(res)
            raise RecordingError(f"{res.summary_line()}; recover it with "
                                 f"`crankpress recover {shell_word(args.file)} -o FIXED.mcap`")
        verified = len(res.chunks)
    from ..recording.info import WARNINGS_SECTION, RecordingInfo, is_motored
    from ..wording import fit, plural, seconds

    rec = open_recording(args.file)
    topics = rec.topics()
    rinfo = RecordingInfo.from_metadata(rec.metadata, [t.topic for t in topics], path=args.file)
    attachments = rec.attachments()
    if args.json:
        print(json.dumps({
            "file": str(args.file),
            "format_version": rec.format_version,
            "duration_s": _duration_s(rinfo)[0],
            "topics": {t.topic: {"message": t.message, "count": t.count} for t in topics},
            "metadata": rec.metadata,
            "attachments": {k: {"media_type": v[0], "bytes": len(v[1])} for k, v in attachments.items()},
        }, indent=2))
        return 0
    size = args.file.stat().st_size
    print(f"{args.file}  ({size / 1e6:.1f} MB, format v{rec.format_version}, {rec.root.get('writer', '?')})")
    tp = dict(rec.metadata.get("test_point", {}) or {})
    if tp.get("speed_rpm") is None and tp.get("mode") != "coast_down":
        from ..process.offline import mean_omega_over_angle_rpm, measured_speed_rpm

        speed = measured_speed_rpm(rec)
        if speed is not None:  # the recording does not say: measured (revolutions per time), load unknown
            tp = {**tp, "speed_rpm": f"{speed:.1f} (measured: revolutions per time)", "load_nm": tp.get("load_nm", "?")}
            over_angle = mean_omega_over_angle_rpm(rec)
            if over_angle is not None:
                tp["omega_mean_over_angle_rpm"] = f"{over_angle:.1f}"
    if tp:
        print(fit("test point: " + ", ".join(f"{k}={_short(v)}" for k, v in tp.items())))
    from ..process.offline import describe_engine

    if rinfo.kind is not None:
        print(f"kind: {rinfo.kind.value}" + (" (the tooth before the gap left out)"
                                              if rinfo.chain == "teeth" and rinfo.skip_tooth_beside_gap else ""))
    print(fit(describe_engine(rinfo.engine, rinfo.engine_note)))
    stop = rec.metadata.get("interrupted")
    if isinstance(stop, dict) and stop.get("interrupted"):
        cycles = (f", {stop['cycles']} of {plural(stop['requested_cycles'], 'cycle')}"
                  if stop.get("cycles") is not None and stop.get("requested_cycles") else "")
        kept = _duration_s(rinfo)[0]
        kept = kept if kept is not None else stop.get("duration_s")
        print(f"INTERRUPTED by {stop.get('signal', '?')} after "
              f"{seconds(kept) if isinstance(kept, (int, float)) else '?'} of data{cycles}")
    print(duration_line(rinfo))
    if verified is not None:
        print(f"integrity: {plural(verified, 'chunk')}, every CRC verified")
    print("topics:")
    for t in topics:
        print(f"  {t.topic:<24} {t.message:<16} {plural(t.count, 'message'):>17}")
    if any(t.topic == "/raw/adc" for t in topics):
        print("analogue channels:")
        print("\n".join(fit(line) for line in _analog_lines(rec)))
    if any(t.topic == "/derived/cycles" for t in topics):
        print("per-cycle figures:")
        print("\n".join(_cycle_figure_lines(rec)))
    if (any(t.topic == "/derived/cycles" for t in topics) and not any(t.topic == "/derived/misfire" for t in topics)
            and is_motored(rec.metadata.get("test_point"))):
        from ..process.offline import MOTORED_NOT_RATED

        print(f"misfires from the crank kinematics: {MOTORED_NOT_RATED}")
    if any(t.topic == "/derived/misfire" for t in topics):
        from ..process.misfire import misfire_lines
        from ..recording.blocks import CycleMetrics, MisfireCheck

        burnt = {(b.cylinder, b.firing_tdc_deg): b.combustion for _, _, b in rec.iter_messages(["/derived/cycles"])
                 if isinstance(b, CycleMetrics)}
        print("misfires from the crank kinematics:")
        print("\n".join(fit(line) for line in misfire_lines([b for _, _, b in rec.iter_messages(["/derived/misfire"])
                                                          if isinstance(b, MisfireCheck)], burnt)))
    warnings = rinfo.stored_warnings
    if warnings:  # the warnings of the run that wrote it (process), as it printed them
        print(f"warnings of its processing ({plural(len(warnings), 'warning')}, as `crankpress process` "
              "printed them):")
        print("\n".join(fit(f"  warning: {w}") for w in warnings))
    if attachments:
        print("attachments:")
        for name, (media, data) in attachments.items():
            print(f"  {name} ({media}, {plural(len(data), 'byte')})")
    print("metadata:")
    for section, value in rec.metadata.items():
        if section == "simulator":
            print(f"  {section}: (full simulator configuration; crankpress info --json shows it)")
            continue
        if section == WARNINGS_SECTION:  # shown above, whole
            print(f"  {section}: {plural(len(warnings), 'line')} (shown above)" if warnings else f"  {section}: none")
            continue
        print(f"  {section}:")
        print("\n".join(_fmt_section(value)))
    return 0


def _duration_s(info: RecordingInfo) -> tuple[float | None, str]:
    """``info``'s duration (:attr:`~crankpress.recording.info.RecordingInfo.duration_s`), and why
    it is None when a chunk it is read from cannot be read (``info --quick`` of a damaged file)."""
    from ..recording.reader import RecordingError

    try:
        return info.duration_s, ""
    except RecordingError as exc:
        return None, f"the chunk it is read from cannot be read: {exc}"


def duration_line(info: RecordingInfo) -> str:
    """``info``'s duration (:attr:`~crankpress.recording.info.RecordingInfo.duration_s`) with what it means."""
    from ..wording import fit, seconds

    duration, problem = _duration_s(info)
    if problem:
        return fit(f"duration: - ({problem})")
    if info.is_processed:
        source = info.provenance.get("source_recording", "the raw recording")
        if duration is None:
            return f"duration: not stored (that of {source}, the raw recording it was processed from)"
        return f"duration: {seconds(duration)} (of {source}, the raw recording it was processed from)"
    if duration is None:
        return "duration: - (no raw samples or edges)"
    return f"duration: {seconds(duration)} (from the first to the last sample or edge)"


def _cycle_figure_lines(rec: Recording) -> list[str]:
    """A processed file's per-cycle figures as ``process`` summarises them: a warning per
    :class:`~crankpress.recording.blocks.CycleFlag` that occurs, and the means over the unflagged
    cylinder-cycles only (:func:`~crankpress.process.offline.format_figures`)."""
    from ..process.offline import format_figures
    from ..recording.blocks import CycleMetrics
    from ..recording.info import is_motored
    from ..recording.reader import RecordingError

    try:
        cycles = [b for _, _, b in rec.iter_messages(["/derived/cycles"]) if isinstance(b, CycleMetrics)]
    except RecordingError as exc:
        return [f"  (the cycle figures cannot be read: {exc})"]
    if not cycles:
        return ["  (no cycle figures)"]
    from ..wording import plural

    lines = [f"  {plural(len(cycles), 'cylinder-cycle')}"]
    lines += format_figures([c.pmax_bar for c in cycles], [c.imep_net_bar for c in cycles], [c.flags for c in cycles],
                            [(c.cylinder, c.saturation_fraction, c.pmax_sample_bar) for c in cycles],
                            [c.combustion for c in cycles], [(c.knock_onset_deg, c.knock_mapo_bar) for c in cycles],
                            motored=is_motored(rec.metadata.get("test_point")))
    return lines


def _analog_lines(rec: Recording) -> list[str]:
    """One line per analogue channel: what is stored, its scaling and where the scaling came from."""
    from ..recording.blocks import AnalogBlock
    from ..recording.reader import RecordingError

    try:  # the first analogue block (info --quick on a damaged file: the summary's word is all there is)
        block = next((b for _, _, b in rec.iter_messages(["/raw/adc"]) if isinstance(b, AnalogBlock)), None)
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


def add_recover(sub: argparse._SubParsersAction) -> None:
    p = add_command(
        sub, "recover", run_recover,
        help="rewrite a cut-off or damaged recording (crash, kill -9, bad disk) whole",
        description=(
            "Copy every message of every intact chunk of an interrupted or damaged recording "
            "into a new, finished file: damaged chunks (CRC mismatch, cut off, bad zstd frame) "
            "are skipped and reported, the chunks after them kept; a damaged summary or footer "
            "is rebuilt. The input is only read; the output must be a new file.\n\n"
            "A file holding more than one recording (files concatenated, another recording's "
            "data or repeated chunks in it) is never merged: the output holds the first recording, "
            "each of its messages once; what was found is listed with its byte offset and recover "
            "exits with status 1. With --split every recording found is written, the first to "
            "OUTPUT, the next ones to OUTPUT's name with .2, .3, ... before its suffix "
            "(fixed.mcap, fixed.2.mcap, ...), and the exit status is 0.\n\n"
            "FILE may name the recording that was never finished: when NAME.mcap does not exist, "
            "recover reads what the interrupted recording left beside it, NAME.mcap.<token>.partial "
            "(killed outright: kill -9, power loss) or NAME.incomplete.mcap (Ctrl-C), and says which; "
            "of several, the newest, naming the others."
        ),
        epilog=("examples:\n  crankpress recover recordings/crashed.mcap -o recordings/crashed_fixed.mcap\n"
                "  crankpress recover joined.mcap -o parts.mcap --split    # parts.mcap, parts.2.mcap, ..."),
    )
    add_input(p, "file", expects="a .mcap recording", action=_FindLeftover,
              help="the interrupted recording, or the name it was recorded to (NAME.mcap: its .partial file)")
    from ..recording.output import OutputKind

    default = beside_input(OutputKind.RECORDING, RECOVERED_TAG)
    add_write_options(p, f"new output file (the first recording found; {default})", quiet=False)
    p.add_argument("--split", action="store_true",
                   help="write each further recording found in the file beside OUTPUT, numbered before its "
                        "suffix (-o fixed.mcap: fixed.2.mcap, fixed.3.mcap, ...)")


class _FindLeftover(argparse.Action):
    """The file argument of recover: a NAME.mcap that does not exist is replaced by the newest
    file an interrupted recording to it left (:func:`crankpress.recording.recover.leftovers`);
    ``named`` keeps the name given and ``leftovers`` every such file found (newest first)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        from pathlib import Path

        from ..recording.recover import leftovers

        named = Path(values)
        found = [] if named.exists() else leftovers(named)
        namespace.named, namespace.leftovers = named, found
        setattr(namespace, self.dest, found[0] if found else named)


def _say(text: str, indent: str = "") -> None:
    """Print ``text`` wrapped to the widest line a command prints, further lines indented by two more
    spaces (a file name is never broken)."""
    import textwrap

    from ..wording import MAX_LINE_CHARS

    print(textwrap.fill(text, MAX_LINE_CHARS, initial_indent=indent, subsequent_indent=indent + "  ",
                        break_long_words=False, break_on_hyphens=False))


def _say_leftover(args: argparse.Namespace) -> None:
    """Which file recover reads when FILE named a recording that was never finished."""
    import time

    found = getattr(args, "leftovers", [])
    if not found:
        return
    what = ("left by a recording ended by Ctrl-C or a signal" if found[0].name.endswith(".mcap")
            else "left by a recording that was killed (kill -9, power loss)")
    _say(f"{args.named}: no such file; reading {found[0]}, {what}")
    if len(found) > 1:
        _say(f"the newest of {len(found)} such files beside it; to recover another, name it:", indent="  ")
        for p in found:
            written = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(p.stat().st_mtime))
            print(f"    {p}  ({p.stat().st_size / 1e6:.1f} MB, last written {written})")


def run_recover(args: argparse.Namespace) -> int:
    import sys

    from ..recording.output import OutputKind
    from ..recording.recover import recover, split_path
    from ..wording import plural

    _say_leftover(args)
    output_or_default(args, args.file, OutputKind.RECORDING, RECOVERED_TAG)
    report = recover(args.file, args.output, overwrite=args.overwrite, split=args.split)
    several = len(report.recordings) > 1
    if report.not_one_recording:
        state = f"holds {len(report.recordings)} recordings" if several else "holds repeated data"
    else:
        state = ("was already complete" if report.was_complete else
                 "was cut off" if report.only_cut_off else "was cut off or damaged")
    print(f"{args.file} {state}; wrote {args.output}" + (" (the first recording)" if several else ""))
    for line in report.in_words():
        _say(line, indent="  ")
    kept = len(report.chunks) - len(report.dropped_chunks)
    chunks = (f"{plural(report.recordings[0].chunks, 'chunk')}; {kept} of {len(report.chunks)} chunks in the "
              "file intact" if report.not_one_recording else f"{kept} of {plural(len(report.chunks), 'chunk')}")
    print(f"  kept {plural(report.messages, 'message')} ({chunks}) up to log time {report.last_time_ns / 1e9:.3f} s")
    print(f"  and {plural(report.metadata, 'metadata record')}, {plural(report.attachments, 'attachment')}")
    if report.orphan_messages:
        print(f"  dropped {plural(report.orphan_messages, 'message')} whose channel definition was lost")
    for f in report.findings:
        print(f"  found at {f}")
    if report.repeated_messages:
        print(f"  left out {plural(report.repeated_messages, 'repeated message')} (each message is kept once)")
    for r in report.recordings[1:]:
        where = f"wrote {r.output}" if r.output is not None else (
            "not written: its description (the 'crankpress' metadata record) is not there"
            if args.split else "not written")
        print(f"  recording {r.number} from byte {r.start}: {plural(r.messages, 'message')}, "
              f"{plural(r.metadata, 'metadata record')}, log time {(r.first_time_ns or 0) / 1e9:.3f}-"
              f"{r.last_time_ns / 1e9:.3f} s; {where}")
    if not report.not_one_recording:
        return 0
    if not args.split:
        n = len(report.recordings) - 1
        left = "1 further recording was" if n == 1 else f"{n} further recordings were"
        what = (f"{left} left out; to write each to its own file ({split_path(args.output, 2).name}, ...), "
                "run again with --split" if several else
                "the repeated copies were left out; run again with --split to accept that")
        print(f"{args.file}: not one recording: {args.output} holds the first one, each message once; {what}",
              file=sys.stderr)
        return 1
    lost = [r for r in report.unwritten]
    if lost:
        which = ", ".join(str(r.number) for r in lost)
        print(f"{args.file}: recording{'s' if len(lost) > 1 else ''} {which} not written: its 'crankpress' "
              "metadata record (the recording's description) did not survive; the others were written",
              file=sys.stderr)
        return 1
    return 0


COMMANDS = (add_info, add_recover)
