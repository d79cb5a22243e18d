"""How a command ends on a signal. Any command: SIGINT, SIGTERM and SIGHUP end it with one
line ``interrupted`` and status 130, never a traceback (:func:`command_signals`). A recording:
they finish the file like Ctrl-C (through :func:`crankpress.acquire.capture.request_stop`), a
second signal stops at once.

This module imports at its top only what Python has loaded at start-up, and ``signal``:
``main`` installs its handlers before any other import (numba, numpy take a second), so a
signal in the first second is handled too."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from pathlib import Path

from ..stop_signals import STOP_SIGNALS

TYPE_CHECKING = False  # typing itself costs ~5 ms of the start-up
if TYPE_CHECKING:
    from collections.abc import Iterator
    from types import FrameType
    from typing import Any

    from ..acquire.capture import RecordSummary
    from ..acquire.sources import Source


#: Exit status of a command ended by a signal (all alike: 128 + SIGINT, as a shell reports Ctrl-C).
INTERRUPTED_STATUS = 130


#: The signal raised as KeyboardInterrupt in the running command (at most one per command).
_raised: list[str] = []

#: ``sys.unraisablehook`` before the command's work began (put back after it).
_hook_before: list[Any] = []

#: Whether the command is at work (a swallowed KeyboardInterrupt is raised again only then).
_at_work: list[bool] = [False]

#: SIGALRM's handler before :func:`_swallowed` set its timer (put back when the command ends).
_alarm_before: list[Any] = []


def interrupted_line(signal_name: str | None) -> str:
    """The stderr line of a command ended by ``signal_name``: ``interrupted`` (Ctrl-C) or
    ``interrupted by SIGTERM``."""
    return "interrupted" if signal_name in (None, "SIGINT") else f"interrupted by {signal_name}"


def signal_name_of(exc: KeyboardInterrupt) -> str:
    """Which signal ``exc`` stands for: its ``signal_name``, the name it was raised with by
    :func:`command_signals`, else SIGINT (Python's own Ctrl-C)."""
    name = getattr(exc, "signal_name", None) or (exc.args[0] if exc.args else None)
    return name if isinstance(name, str) and name.startswith("SIG") else "SIGINT"


def interrupting_signal() -> str | None:
    """The stop signal raised in the running command (``"SIGINT"`` ...), or None. A signal that
    came during an import can reach ``main`` as another exception (a C extension's
    initialisation turns the KeyboardInterrupt into ``ImportError: initialization failed``):
    the command was still interrupted."""
    return _raised[0] if _raised else None


def _stop_at_once(signum: int, frame: FrameType | None) -> None:
    """End the process now: the ``interrupted`` line, status 130, nothing raised (a
    KeyboardInterrupt raised inside an import or at exit would print a traceback)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    with contextlib.suppress(OSError):
        os.write(2, (interrupted_line(signal.Signals(signum).name) + "\n").encode())
    os._exit(INTERRUPTED_STATUS)


def _interrupt(signum: int, frame: FrameType | None) -> None:
    """The first signal raises KeyboardInterrupt (named after the signal), so that the
    command removes its unfinished outputs on the way out; a second one ends at once."""
    if _raised:
        _stop_at_once(signum, frame)
    _raised.append(signal.Signals(signum).name)
    raise KeyboardInterrupt(_raised[0])


def _raise_again(signum: int, frame: FrameType | None) -> None:
    """The timer of :func:`_swallowed`: raise the command's KeyboardInterrupt again."""
    raise KeyboardInterrupt(_raised[0])


def _swallowed(unraisable: Any) -> None:
    """``sys.unraisablehook`` of a command: a KeyboardInterrupt raised where Python cannot pass it
    on (a weakref callback inside an import, a ``__del__``, a ctypes callback of numba's compiler)
    would be printed and lost, and the command would run on to status 0; while the command works it
    is raised again 5 ms later instead (again, if that lands in such a place too). Once a stop
    signal came, the other exceptions Python cannot pass on are not printed either: they come from
    objects the interrupt left half made (an llvmlite handle whose constructor it cut, finalised
    later). Before any signal, the hook of before the command prints them."""
    if not _raised:
        (_hook_before[0] if _hook_before else sys.__unraisablehook__)(unraisable)
    elif isinstance(unraisable.exc_value, KeyboardInterrupt) and _at_work[0] and hasattr(signal, "setitimer"):
        if not _alarm_before:  # armed once; a re-raise swallowed again only sets the timer again
            _alarm_before.append(signal.signal(signal.SIGALRM, _raise_again))
        signal.setitimer(signal.ITIMER_REAL, 0.005)


def _cancel_raise_again() -> None:
    """Stop a pending :func:`_swallowed` timer and put SIGALRM's handler back (the command is over)."""
    if _alarm_before:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, _alarm_before.pop())


def _install(handler: Any) -> dict[int, Any]:
    """``handler`` for every stop signal; returns the previous handlers (none outside the
    main thread, where Python does not let a handler be set)."""
    try:
        return {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    except ValueError:  # not the main thread
        return {}


def command_signals(phase: str, previous: dict[int, Any] | None = None) -> dict[int, Any]:
    """Set what a stop signal does in ``phase`` of a command; returns the handlers it replaced.

    ``"start"`` (imports, option parsing: nothing to clean up): end at once with
    ``interrupted`` and status 130; the signals :mod:`crankpress.__main__` held are released
    (one that came meanwhile is handled now). ``"work"``: raise KeyboardInterrupt once (the command's
    ``finally`` blocks remove unfinished outputs; ``main`` prints the line), a second signal
    ends at once. ``"done"`` (the process is exiting with its status): ignored.
    ``"restore"``: put ``previous`` back (``main`` called from Python, e.g. a test).
    """
    _at_work[0] = phase == "work"
    if phase == "work":
        if sys.unraisablehook is not _swallowed:
            _hook_before[:] = [sys.unraisablehook]
        sys.unraisablehook = _swallowed
    else:
        _cancel_raise_again()
        # a process exiting after a signal keeps the quiet hook (its half-made objects are finalised at exit)
        if sys.unraisablehook is _swallowed and not (phase == "done" and _raised):
            sys.unraisablehook = _hook_before[0] if _hook_before else sys.__unraisablehook__
    if phase == "restore":
        for s, h in (previous or {}).items():  # empty outside the main thread
            signal.signal(s, h)
        return {}
    if phase == "work":
        _raised.clear()
    handlers = {"start": _stop_at_once, "work": _interrupt, "done": signal.SIG_IGN}
    replaced = _install(handlers[phase])
    if phase == "start" and hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)  # held by crankpress.__main__ until now
    return replaced


@contextlib.contextmanager
def signals_end_recording() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP end a recording like Ctrl-C while inside.

    The first signal asks :func:`~crankpress.acquire.capture.record` to stop after the block
    in hand (:func:`~crankpress.acquire.capture.request_stop`), so the writer is never cut
    mid-chunk; a second one raises :class:`~crankpress.acquire.capture.StopRecording` at
    once (a source that hangs). The previous handlers are restored on exit."""
    import threading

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
    from ..recording.info import read_info
    from ..wording import seconds

    try:  # the kept file's one duration (the recording's summary as a fallback: it is only said)
        duration = read_info(out).duration_s
    except (OSError, ValueError):
        duration = summary.duration_s
    print(f"interrupted by {stopped}: kept {out}, complete with the {seconds(duration or 0.0)} recorded "
          "(marked interrupted in its metadata and /events)", file=sys.stderr)
    return 130
