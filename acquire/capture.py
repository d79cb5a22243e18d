"""Run a source into a recorder (and any live listeners), with progress and a summary."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..progress import bar as progress_bar
from ..progress import track_data
from ..recording.blocks import Block, CounterBlock, Marker
from ..recording.info import block_span_s
from ..recording.recorder import Recorder
from .sources import Source, SourceError


class StopRecording(KeyboardInterrupt):
    """A signal (SIGINT, SIGTERM, SIGHUP) asking a recording to end like Ctrl-C; ``signal_name`` says which."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


class NothingReceived(SourceError):
    """A live recording ended (its source idle, a signal, a time-out) without a single block: its
    file is removed, and the message names the source and how long it waited."""


#: Signals asking the running :func:`record` to stop (set by :func:`request_stop`).
_stop_requested: list[str] = []
#: The source the running :func:`record` reads: a live source's ``stop()`` ends its wait for data.
_recording: list[Source] = []


def request_stop(signal_name: str) -> None:
    """Ask a running :func:`record` to end after the block in hand, like Ctrl-C.

    Signal handlers call this instead of raising: an exception raised at an arbitrary
    point could cut the MCAP writer in the middle of a chunk. :func:`record` checks the
    request between blocks and raises :class:`StopRecording` there.
    """
    if not _stop_requested:
        _stop_requested.append(signal_name)
    for source in _recording:  # a live source waiting for data (no block to check between) ends its wait
        stop = getattr(source, "stop", None)
        if callable(stop):
            stop()


def raise_if_stop_requested() -> None:
    """Raise :class:`StopRecording` if :func:`request_stop` was called: :func:`record` calls
    it between blocks, and a source whose work between two blocks is long (the simulator's
    pre-roll) calls it inside, so that the first signal ends the recording within a block's time."""
    if _stop_requested:
        raise StopRecording(_stop_requested[0])


def clear_stop_request() -> None:
    """Forget a stop asked for by :func:`request_stop` (before and after a recording under
    signal handlers, so that one signal ends one recording)."""
    _stop_requested.clear()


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
    #: what ended the recording early ("SIGINT", "SIGTERM", "SIGHUP"), or None: it ran to its end
    interrupted: str | None = None
    #: 1-ppr (once per revolution) encoder edges recorded
    revolution_edges: int = 0
    #: where an interrupted live recording was kept (``run.incomplete.mcap``, or ``run.incomplete.1.mcap``
    #: when that name was taken), None otherwise
    kept_path: Path | None = None

    @property
    def realtime_factor(self) -> float:
        """Recorded seconds per wall-clock second."""
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("inf")


def record(source: Source, path: str | Path, *, listeners: Iterable[Callable[[Block], object]] = (),
           overwrite: bool = False, progress: bool = True, extra_metadata: dict | None = None,
           inputs: Iterable[str | Path] = (), keep_partial_as: str | Path | None = None) -> RecordSummary:
    """Record every block of ``source`` into a new MCAP file at ``path``.

    ``path`` appears only when the source is exhausted (see
    :mod:`crankpress.recording.output`); ``inputs`` (the imported file) are refused as
    ``path``. If the run fails or is interrupted the file is removed, or, given
    ``keep_partial_as`` (a live recording), kept under that name.

    ``listeners`` are callables ``f(block)`` fed the same stream (live processing, live
    viewer). They are not critical: an exception in one is reported in the summary and
    that listener is dropped, while the recording goes on.

    Ctrl-C (KeyboardInterrupt, or :class:`StopRecording` raised by a SIGTERM/SIGHUP
    handler) ends the recording early: the file is finished (and, with ``keep_partial_as``,
    kept under that incomplete name) with everything recorded so
    far, an ``/events`` Marker of kind ``interrupted`` and the metadata section
    ``interrupted`` (``{"interrupted": true, "signal", "duration_s", "cycles",
    "requested_cycles"}``); then the KeyboardInterrupt is raised again, carrying the
    summary as its ``summary`` attribute.

    A live source (one without file ``suffixes``) that delivered no block at all, whatever ended
    it (idle, a signal, a time-out), leaves no file: it is removed and :class:`NothingReceived`
    is raised instead.
    """
    metadata = source.recording_metadata()
    metadata.update(extra_metadata or {})
    summary = RecordSummary(path=Path(path))
    live = list(listeners)
    t_start = time.perf_counter()
    bar = progress_bar(source.duration_s or None, f"recording {Path(path).name}", quiet=not progress)
    stop = None
    rec: Recorder | None = None
    _recording.append(source)
    try:
        with Recorder(path, metadata, source.attachments(), overwrite=overwrite, inputs=inputs,
                      keep_partial_as=keep_partial_as) as rec:
            try:
                _write_all(source, rec, summary, live, bar)
            except KeyboardInterrupt as exc:
                stop = exc
                summary.interrupted = getattr(exc, "signal_name", "SIGINT")
                mark_interrupted(rec, summary, metadata)
                summary.counts["Marker"] = summary.counts.get("Marker", 0) + 1
            summary.messages = rec.message_count
            summary.bytes_data = rec.bytes_written
            if stop is not None:
                # the recorder finishes the file and keeps it under its incomplete name
                summary.wall_s = time.perf_counter() - t_start
                stop.summary = summary  # type: ignore[attr-defined]  # read by the command's handler
                raise stop
    except KeyboardInterrupt:
        if rec is not None and rec.kept_path is not None:
            _refuse_empty(source, summary, Path(rec.kept_path), metadata, t_start)
        raise
    except Exception as exc:  # the source failed (e.g. a live source's start time-out)
        if rec is not None and rec.kept_path is not None:
            _refuse_empty(source, summary, Path(rec.kept_path), metadata, t_start, exc)
        raise
    finally:
        _recording.remove(source)
        bar.close()
        if rec is not None:
            summary.kept_path = rec.kept_path
    summary.duration_s = max(summary.duration_s, source.duration_s or 0.0)
    summary.wall_s = time.perf_counter() - t_start
    _refuse_empty(source, summary, Path(path), metadata, t_start)
    return summary


def _refuse_empty(source: Source, summary: RecordSummary, kept: Path, metadata: dict, t_start: float,
                  why: Exception | None = None) -> None:
    """Remove ``kept`` and raise :class:`NothingReceived` when the live ``source`` delivered no block
    (only the recorder's own markers); nothing for a file source or a recording with data. ``why``: the
    source's error that ended it; a :class:`~crankpress.acquire.sources.SourceRefused` (the source
    sent, but what it sent cannot be recorded as stated) says what to state instead of asking to
    check the connection."""
    from .sources import SourceRefused

    if source.suffixes or any(n for name, n in summary.counts.items() if name != "Marker"):
        return
    kept.unlink(missing_ok=True)
    where = source.name
    can = metadata.get("can")
    if isinstance(can, dict) and can.get("interface") is not None:
        where += f" {can['interface']}:{can.get('channel')}"
    waited = time.perf_counter() - t_start
    if isinstance(why, SourceRefused):
        raise NothingReceived(f"nothing recorded in {waited:.1f} s from {where}: no file kept ({why})") from None
    said = f" ({why})" if why is not None else ""
    raise NothingReceived(f"received nothing in {waited:.1f} s from {where}: no file kept"
                          f"{said}; check that the source is connected and sending (on a CAN bus also --channel, "
                          "--tooth-id and --status-id)") from None


def _cycles(summary: RecordSummary) -> int:
    """Complete engine cycles (two revolutions) between the first and last 1-ppr edge."""
    return max(summary.revolution_edges - 1, 0) // 2


def mark_interrupted(rec: Recorder, summary: RecordSummary, metadata: dict) -> None:
    """The /events marker and the final ``interrupted`` metadata of a recording ended early
    (the raw recording, and the derived one of live processing alike)."""
    requested = metadata.get("test_point", {}).get("cycles")
    cycles = _cycles(summary) if summary.revolution_edges else None
    detail = (f"recording ended by {summary.interrupted} after {summary.duration_s:.3f} s of data"
              + (f", {cycles} of {requested} cycles" if cycles is not None and requested else ""))
    rec.write(Marker(time_s=summary.duration_s, kind="interrupted", detail=detail))
    rec.add_final_metadata("interrupted", {
        "interrupted": True, "signal": summary.interrupted, "duration_s": summary.duration_s,
        "cycles": cycles, "requested_cycles": requested, "messages": rec.message_count,
    })


def _write_all(source: Source, rec: Recorder, summary: RecordSummary, live: list, bar: Any) -> None:
    """Every block of ``source`` into ``rec`` and the listeners ``live``, counted in ``summary``."""
    for block in track_data(source.blocks(), bar):
        rec.write(block)
        if isinstance(block, CounterBlock) and block.channel == "rev":
            summary.revolution_edges += len(block.ticks)
        name = type(block).__name__
        summary.counts[name] = summary.counts.get(name, 0) + 1
        span = block_span_s(block)  # a raw block ends at its last sample, edge or frame, not where it starts
        summary.duration_s = max(summary.duration_s, block.time_s if span is None else span[1])
        for listener in list(live):
            try:
                listener(block)
            except Exception as exc:  # a viewer or live stage must never stop a recording
                summary.listener_errors.append(f"{listener!r}: {exc}")
                live.remove(listener)
        raise_if_stop_requested()
    raise_if_stop_requested()  # a live source ended its wait for data on the request (request_stop)
