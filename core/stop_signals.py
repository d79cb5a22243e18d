"""The signals that stop a command, and holding them while native set-up must not be cut.

:data:`STOP_SIGNALS` end a command like Ctrl-C (:mod:`crankpress.cli.signals` says how);
:func:`stop_signals_held` makes one wait (used by :mod:`crankpress.numba_start`).
"""

from __future__ import annotations

import contextlib
import signal

TYPE_CHECKING = False  # typing itself costs ~5 ms of the start-up
if TYPE_CHECKING:
    from collections.abc import Iterator

__all__ = ["STOP_SIGNALS", "stop_signals_held"]

#: The signals that end a command like Ctrl-C (those the platform has).
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))


@contextlib.contextmanager
def stop_signals_held() -> Iterator[None]:
    """Inside, a stop signal waits (blocked in this thread, as :mod:`crankpress.__main__` holds them
    during its imports) and is handled on leaving: for native set-up that an interrupt would leave
    half made (numba building its target: an llvmlite handle cut in its constructor was freed twice at
    exit, ``free(): double free``). Nothing where signals cannot be blocked."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    before = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)
