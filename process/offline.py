"""Offline processing of a recording file into a derived recording (``crankpress process``)."""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .. import __version__
from ..recording import blocks as B
from ..recording.reader import open_recording
from ..recording.recorder import Recorder
from .calibration import EncoderCalibration
from .coalesce import coalesce
from .pipeline import PipelineConfig, pipeline_flush, pipeline_init, pipeline_step

RAW_TOPICS = ["/raw/encoder/rev", "/raw/encoder/deg", "/raw/adc"]
#: Offline processing merges raw blocks into runs of about this many seconds.
COALESCE_S = 4.0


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


def sha256_of(path, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file (provenance of derived recordings)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while data := f.read(chunk):
            h.update(data)
    return h.hexdigest()


def run_pipeline(blocks, config: PipelineConfig, sinks=(), on_block=None):
    """Feed raw blocks through the chain; hand every derived block to each sink.

    Returns the list of derived blocks.
    """
    state = pipeline_init(config)
    out_all = []
    for block in blocks:
        state, out = pipeline_step(state, block)
        if on_block is not None:
            on_block(block)
        for d in out:
            for sink in sinks:
                sink(d)
        out_all += out
    state, out = pipeline_flush(state)
    for d in out:
        for sink in sinks:
            sink(d)
    return out_all + out


def process_recording(src, dst, *, calibration: EncoderCalibration | None = None, step_deg: float = 1.0,
                      overwrite: bool = False, progress: bool = True, listeners=()) -> ProcessSummary:
    """Process the raw topics of ``src`` into a new derived recording ``dst``.

    The derived file carries the source's engine/sensor/test-point metadata, a
    ``provenance`` section (source file and SHA-256, encoder calibration, crankpress
    version, settings) and the calibration table as the attachment ``encoder.json``.
    """
    src, dst = Path(src), Path(dst)
    rec = open_recording(src)
    if not any(t.topic.startswith("/raw/encoder/") for t in rec.topics()):
        raise ValueError(f"{src}: no raw encoder topics (/raw/encoder/...); is it a raw recording?")
    config = PipelineConfig.from_metadata(rec.metadata, calibration=calibration, step_deg=step_deg)
    provenance = {
        "source_recording": src.name,
        "source_sha256": sha256_of(src),
        "encoder_calibration": calibration.source if calibration is not None else "none (nominal 1 deg marks)",
        "step_deg": step_deg,
        "crankpress": __version__,
    }
    metadata = {k: v for k, v in rec.metadata.items() if k in ("source", "engine", "sensors", "test_point",
                                                                 "simulator", "seed")}
    metadata["provenance"] = provenance
    attachments = [("encoder.json", "application/json", calibration.to_json().encode())] if calibration else []
    t0_ns, t1_ns = rec.time_range_ns()
    total = (t1_ns - t0_ns) / 1e9
    summary = ProcessSummary(path=dst, data_s=total)
    start = time.perf_counter()
    bar = tqdm(total=round(total, 1), unit="s", desc=f"processing {src.name}", disable=None if progress else True,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total_fmt} s [{elapsed}<{remaining}]")
    shown = [0.0]

    def on_block(block):
        target = min(round(block.time_s, 1), bar.total)
        if target - shown[0] >= 0.5:
            bar.update(target - shown[0])
            shown[0] = target

    if dst.exists() and not overwrite:
        raise FileExistsError(f"{dst} exists; crankpress never overwrites a recording (choose another -o name)")
    partial = dst.with_name(dst.name + ".partial")  # renamed when complete: no half-processed output
    with Recorder(partial, metadata, attachments, overwrite=True) as out:
        def sink(d):
            out.write(d)
            name = type(d).__name__
            summary.counts[name] = summary.counts.get(name, 0) + 1
            if isinstance(d, B.Marker):
                (summary.excluded_revolutions if d.kind == "excluded_revolution"
                 else summary.skipped_cycles).append(d.detail)
            elif isinstance(d, B.CycleMetrics):
                summary.pmax_bar.append(d.pmax_bar)
                summary.imep_net_bar.append(d.imep_net_bar)

        # a file need not be processed in the source's 0.1 s blocks: ~4 s runs give the
        # same output (chunk-size invariance) at a fraction of the per-call overhead
        blocks = coalesce((b for _, _, b in rec.iter_messages(RAW_TOPICS)), COALESCE_S)
        try:
            run_pipeline(blocks, config, sinks=(sink, *listeners), on_block=on_block)
        except BaseException:
            out.close()
            partial.unlink(missing_ok=True)
            raise
    partial.replace(dst)
    bar.update(bar.total - shown[0])
    bar.close()
    summary.wall_s = time.perf_counter() - start
    return summary


def format_summary(s: ProcessSummary) -> str:
    """Readable end-of-run summary."""
    lines = [f"wrote {s.path}",
             f"  {s.data_s:.1f} s of data in {s.wall_s:.1f} s ({s.data_s / max(s.wall_s, 1e-9):.0f}x real time)"]
    for name, count in sorted(s.counts.items()):
        lines.append(f"  {name:<18} {count:>7}")
    if s.pmax_bar:
        p, imep = np.array(s.pmax_bar), np.array(s.imep_net_bar)
        lines.append(f"  Pmax {p.mean():.2f} bar (COV {100 * p.std() / p.mean():.1f} %), "
                     f"net IMEP {imep.mean():.3f} bar (COV {100 * imep.std() / imep.mean():.2f} %)")
    if s.excluded_revolutions:
        lines.append(f"  {len(s.excluded_revolutions)} revolutions excluded, e.g. {s.excluded_revolutions[0]}")
    if s.skipped_cycles:
        lines.append(f"  {len(s.skipped_cycles)} cylinder-cycles skipped (ends of the record, excluded "
                     f"revolutions), e.g. {s.skipped_cycles[0]}")
    return "\n".join(lines)


def tooth_derived_blocks(blocks, calibration=None):
    """The production-wheel path over ToothBlocks: Kinematics at tooth resolution + Markers.

    Angles are in the wheel frame (0 = the first tooth after the gap of the first
    synchronised revolution): a tooth wheel alone cannot tell the firing TDC.
    """
    from .kinematics import kinematics_flush, kinematics_step
    from .teeth import teeth_init, teeth_step, tooth_kinematics_init

    teeth_state = kin = None
    for block in blocks:
        if not isinstance(block, B.ToothBlock):
            continue
        if teeth_state is None:
            teeth_state = teeth_init(block.teeth, block.missing)
            kin = tooth_kinematics_init(calibration, teeth=block.teeth, missing=block.missing,
                                        timer_hz=block.timer_hz)
        teeth_state, revs = teeth_step(teeth_state, block)
        for r, reason in revs.reasons:
            yield B.Marker(block.time_s, "excluded_revolution", f"revolution {r}: {reason}",
                           f"/raw/teeth/{block.channel}", {"revolution": str(r)})
        kin, grids = kinematics_step(kin, revs)
        for g in grids:
            yield _tooth_kinematics(g)
    if kin is not None:
        kin, grids = kinematics_flush(kin)
        for g in grids:
            yield _tooth_kinematics(g)


def _tooth_kinematics(g) -> B.Kinematics:
    return B.Kinematics(g.segment, g.first_index, g.step_deg, 0.0, g.t_s, g.omega_rad_s, g.alpha_rad_s2,
                        g.omega_raw_rad_s, g.alpha_raw_rad_s2, float(g.t_s[0]))


def process_tooth_recording(src, dst, *, calibration=None, overwrite: bool = False) -> ProcessSummary:
    """Process the /raw/teeth/ topics of ``src`` (e.g. an imported CAN log) into ``dst``."""
    src, dst = Path(src), Path(dst)
    rec = open_recording(src)
    topics = [t.topic for t in rec.topics() if t.topic.startswith("/raw/teeth/")]
    if not topics:
        raise ValueError(f"{src}: no tooth topics (/raw/teeth/...)")
    if len(topics) > 1:
        raise ValueError(f"{src}: several tooth wheels ({', '.join(topics)}); one at a time is supported")
    if dst.exists() and not overwrite:
        raise FileExistsError(f"{dst} exists; crankpress never overwrites a recording (choose another -o name)")
    metadata = {k: v for k, v in rec.metadata.items() if k in ("source", "engine", "sensors", "test_point")}
    metadata["provenance"] = {"source_recording": src.name, "source_sha256": sha256_of(src),
                              "tooth_calibration": calibration.source if calibration else "none (nominal pitch)",
                              "frame": "wheel (0 = first tooth after the gap)", "crankpress": __version__}
    attachments = [("teeth.json", "application/json", calibration.to_json().encode())] if calibration else []
    summary = ProcessSummary(path=dst)
    t0_ns, t1_ns = rec.time_range_ns()
    summary.data_s = (t1_ns - t0_ns) / 1e9
    start = time.perf_counter()
    partial = dst.with_name(dst.name + ".partial")
    with Recorder(partial, metadata, attachments, overwrite=True) as out:
        for d in tooth_derived_blocks((b for _, _, b in rec.iter_messages(topics)), calibration):
            out.write(d)
            summary.counts[type(d).__name__] = summary.counts.get(type(d).__name__, 0) + 1
            if isinstance(d, B.Marker):
                summary.excluded_revolutions.append(d.detail)
    partial.replace(dst)
    summary.wall_s = time.perf_counter() - start
    return summary
