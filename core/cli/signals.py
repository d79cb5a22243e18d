"""How a recording command ends on a signal: SIGINT, SIGTERM and SIGHUP finish the file like
Ctrl-C (through :func:`crankpress.acquire.capture.request_stop`), a second signal stops at once."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..acquire.capture import RecordSummary
    from ..acquire.sources import Source


@contextlib.contextmanager
def signals_end_recording() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP end a recording like Ctrl-C while inside.

    The first signal asks :func:`~crankpress.acquire.capture.record` to stop after the block
    in hand (:func:`~crankpress.acquire.capture.request_stop`), so the writer is never cut
    mid-chunk; a second one raises :class:`~crankpress.acquire.capture.StopRecording` at
    once (a source that hangs). The previous handlers are restored on exit."""
    from ..acquire.capture import StopRecording, clear_stop_request, request_stop

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []
    clear_stop_request()

    def handler(signum: int, frame: FrameType | None) -> None:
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
        clear_stop_request()


def record_interruptible(source: Source, out: str | Path, **kwargs: Any) -> tuple[RecordSummary, str | None]:
    """``record(...)`` under :func:`signals_end_recording`; returns ``(summary, signal name or None)``."""
    from ..acquire.capture import record

    try:
        with signals_end_recording():
            return record(source, out, **kwargs), None
    except KeyboardInterrupt as exc:
        summary = getattr(exc, "summary", None)
        if summary is None:  # before the file was opened: nothing to finish
            raise
        return summary, summary.interrupted


def say_interrupted(out: Path, summary: RecordSummary, stopped: str | None) -> int:
    """Exit status of a recording command: 0, or 130 (after one stderr line) when it was
    ended early by Ctrl-C, SIGTERM or SIGHUP (all alike: 128 + SIGINT)."""
    if stopped is None:
        return 0
    print(f"interrupted by {stopped}: kept {out}, complete with the {summary.duration_s:.2f} s recorded "
          "(marked interrupted in its metadata and /events)", file=sys.stderr)
    return 130
