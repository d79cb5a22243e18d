"""Command-line front ends of the acquire stage: record, info, recover, sim-config."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DEFAULT_DIR = Path("recordings")


def _default_output(args) -> Path:
    if args.coast_down:
        name = f"coastdown_seed{args.seed}.mcap"
    else:
        name = f"sim_{args.rpm:g}rpm_{args.load:g}Nm_seed{args.seed}.mcap"
    return DEFAULT_DIR / name


def add_record(sub) -> None:
    p = sub.add_parser(
        "record",
        help="record a test point (or a coast-down) into an MCAP file",
        description=(
            "Record raw encoder counter values and ADC codes losslessly into MCAP. "
            "The default source is the built-in simulated test bed, which also writes its "
            "ground truth under /truth/. An existing file is never overwritten."
        ),
        epilog=(
            "examples:\n"
            "  crankpress record --rpm 1000 --load 10 --cycles 400 -o recordings/nominal.mcap\n"
            "  crankpress record --coast-down -o recordings/coastdown.mcap\n"
            "  crankpress sim-config -o bed.toml && crankpress record --config bed.toml"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--source", default="sim", help="acquisition source (default: sim, the simulated test bed)")
    p.add_argument("--rpm", type=float, default=1000.0, help="speed set point, rpm (default 1000)")
    p.add_argument("--load", type=float, default=10.0, help="brake torque set point, Nm (default 10)")
    p.add_argument("--cycles", type=int, default=400, help="engine cycles (720 deg) to record (default 400)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed; the same seed gives the same file (default 0)")
    p.add_argument("--coast-down", action="store_true", help="record the encoder coast-down rig instead of the engine")
    p.add_argument("--config", type=Path, help="simulator parameters (TOML; see `crankpress sim-config`)")
    p.add_argument("--sample-rate", type=float, help="ADC sample rate per channel, S/s (default 100000, max 2.5e6)")
    p.add_argument("-o", "--output", type=Path, help="output .mcap (default: recordings/<test point>.mcap)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_record)


def _make_source(args):
    from .sources import source_class

    cls = source_class(args.source)
    if args.source != "sim":  # pragma: no cover - other sources come with their adapters
        return cls.from_args(args)
    from .sim.config import SimConfig

    config = SimConfig.from_toml(args.config) if args.config else SimConfig()
    if args.sample_rate:
        import dataclasses

        config = config.replace(adc=dataclasses.replace(config.adc, sample_rate_hz=args.sample_rate))
    mode = "coast_down" if args.coast_down else "test_point"
    return cls(config, speed_rpm=args.rpm, load_nm=args.load, cycles=args.cycles, seed=args.seed, mode=mode)


def run_record(args) -> int:
    from .record import record

    out = args.output or _default_output(args)
    if out.exists() and not args.overwrite:
        print(f"error: {out} exists; crankpress never overwrites a recording "
              "(choose another -o name, or pass --overwrite)", file=sys.stderr)
        return 2
    source = _make_source(args)
    with source:
        summary = record(source, out, overwrite=args.overwrite, progress=not args.quiet)
    size = out.stat().st_size
    print(f"\nrecorded {out}")
    print(f"  {summary.duration_s:.2f} s of data, {summary.messages} messages, "
          f"{size / 1e6:.1f} MB on disk ({summary.bytes_data / max(size, 1):.1f}x compression)")
    print(f"  {summary.wall_s:.1f} s wall clock = {summary.realtime_factor:.1f}x real time")
    for name, count in sorted(summary.counts.items()):
        print(f"  {name:<16} {count:>7} blocks")
    for err in summary.listener_errors:
        print(f"  warning: live listener dropped: {err}")
    print(f"next: crankpress info {out}")
    return 0


def add_info(sub) -> None:
    p = sub.add_parser(
        "info",
        help="show topics, counts, duration, test point and metadata of a recording",
        description=(
            "Summarise a crankpress recording: every topic with its message type and count, "
            "the duration, the test point, and the metadata sections (engine, sensors, "
            "scalings, seed, format version). Damaged, cut-off and foreign MCAP files get a "
            "clear error (a cut-off file can be rewritten with `crankpress recover`)."
        ),
        epilog="example:\n  crankpress info recordings/sim_1000rpm_10Nm_seed0.mcap",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", type=Path, help="recording (.mcap)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run_info)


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


def run_info(args) -> int:
    from .reader import open_recording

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
    tp = rec.metadata.get("test_point", {})
    if tp:
        print("test point: " + ", ".join(f"{k}={_short(v)}" for k, v in tp.items()))
    print(f"duration: {(t1 - t0) / 1e9:.3f} s of log time")
    print("topics:")
    for t in topics:
        print(f"  {t.topic:<24} {t.message:<16} {t.count:>8} messages")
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


def add_recover(sub) -> None:
    p = sub.add_parser(
        "recover",
        help="rewrite a cut-off recording (crash, kill -9) whole",
        description=(
            "Copy everything up to the last complete chunk of an interrupted recording into a "
            "new, finished file. The input is only read; the output must be a new file."
        ),
        epilog="example:\n  crankpress recover recordings/crashed.mcap -o recordings/crashed_fixed.mcap",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", type=Path, help="the interrupted recording")
    p.add_argument("-o", "--output", type=Path, required=True, help="new output file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.set_defaults(func=run_recover)


def run_recover(args) -> int:
    from .recover import recover

    report = recover(args.file, args.output, overwrite=args.overwrite)
    state = "was already complete" if report.was_complete else "was cut off"
    print(f"{args.file} {state}; wrote {args.output}")
    print(f"  kept {report.messages} messages up to log time {report.last_time_ns / 1e9:.3f} s, "
          f"{report.metadata} metadata records, {report.attachments} attachments")
    return 0


def add_sim_config(sub) -> None:
    p = sub.add_parser(
        "sim-config",
        help="write the simulated test bed's default parameters as TOML",
        description=(
            "Write every parameter of the simulated test bed (engine geometry, combustion and "
            "its cycle-to-cycle variation, crank train, coupling, dynamometer, encoder, "
            "counters, pressure sensors, ADC, coast-down rig) with its default value. Edit "
            "the file and pass it to `crankpress record --config FILE`."
        ),
        epilog="example:\n  crankpress sim-config -o bed.toml && crankpress record --config bed.toml",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("-o", "--output", type=Path, help="output .toml (default: print)")
    p.set_defaults(func=run_sim_config)


def run_sim_config(args) -> int:
    from .sim.config import SimConfig

    text = SimConfig().to_toml()
    if args.output is None:
        print(text)
        return 0
    if args.output.exists():
        print(f"error: {args.output} exists; not overwriting", file=sys.stderr)
        return 2
    args.output.write_text(text)
    print(f"wrote {args.output}")
    return 0


COMMANDS = (add_record, add_info, add_recover, add_sim_config)
