"""Run a source into a recorder (and any live listeners), with progress and a summary."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from ..recording.recorder import Recorder


@dataclass
class RecordSummary:
    """What one recording run produced."""

    path: Path
    messages: int = 0
    bytes_data: int = 0
    duration_s: float = 0.0
    wall_s: float = 0.0
    counts: dict = field(default_factory=dict)
    listener_errors: list = field(default_factory=list)

    @property
    def realtime_factor(self) -> float:
        """Recorded seconds per wall-clock second."""
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("inf")


def record(source, path, *, listeners=(), overwrite=False, progress=True, extra_metadata=None,
           inputs=(), keep_partial_as=None) -> RecordSummary:
    """Record every block of ``source`` into a new MCAP file at ``path``.

    ``path`` appears only when the source is exhausted (see
    :mod:`crankpress.recording.output`); ``inputs`` (the imported file) are refused as
    ``path``. If the run fails or is interrupted the file is removed, or, given
    ``keep_partial_as`` (a live recording), kept under that name.

    ``listeners`` are callables ``f(block)`` fed the same stream (live processing, live
    viewer). They are not critical: an exception in one is reported in the summary and
    that listener is dropped, while the recording goes on.
    """
    metadata = {"source": {"name": source.name}}
    metadata.update(source.metadata())
    metadata.update(extra_metadata or {})
    summary = RecordSummary(path=Path(path))
    live = list(listeners)
    t_start = time.perf_counter()
    bar = tqdm(
        total=round(source.duration_s or 0, 1) or None,
        unit="s",
        desc=f"recording {Path(path).name}",
        disable=None if progress else True,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total_fmt} s [{elapsed}<{remaining}]",
    )
    shown = 0.0
    with Recorder(path, metadata, source.attachments(), overwrite=overwrite, inputs=inputs,
                  keep_partial_as=keep_partial_as) as rec:
        for block in source.blocks():
            rec.write(block)
            name = type(block).__name__
            summary.counts[name] = summary.counts.get(name, 0) + 1
            summary.duration_s = max(summary.duration_s, block.time_s)
            for listener in list(live):
                try:
                    listener(block)
                except Exception as exc:  # a viewer or live stage must never stop a recording
                    summary.listener_errors.append(f"{listener!r}: {exc}")
                    live.remove(listener)
            target = min(round(block.time_s, 1), bar.total or block.time_s)
            if target - shown >= 0.1:
                bar.update(target - shown)
                shown = target
        summary.messages = rec.message_count
        summary.bytes_data = rec.bytes_written
    if bar.total:
        bar.update(bar.total - shown)
    bar.close()
    summary.duration_s = max(summary.duration_s, source.duration_s or 0.0)
    summary.wall_s = time.perf_counter() - t_start
    return summary
