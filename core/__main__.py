"""``python -m crankpress`` and the ``crankpress`` command (:func:`run`): :func:`crankpress.cli.main`.

Before anything else is imported, SIGINT, SIGTERM and SIGHUP are held (blocked, so a signal
waits instead of raising KeyboardInterrupt inside an import); ``main`` releases them once
its handlers are in place (:func:`crankpress.cli.signals.command_signals`), so a signal at
any moment ends the command with one line and status 130, never a traceback.
"""

import _signal  # type: ignore[import-not-found]  # built into the interpreter: no file to find, so the signals are held from the first microsecond

if hasattr(_signal, "pthread_sigmask"):
    _signal.pthread_sigmask(_signal.SIG_BLOCK, {_signal.SIGINT, _signal.SIGTERM, _signal.SIGHUP})

from crankpress.cli import main  # noqa: E402  (after the signals are held)
from crankpress.cli.signals import INTERRUPTED_STATUS  # noqa: E402


def run() -> int:
    """The ``crankpress`` command: :func:`~crankpress.cli.main` on the process's command line.

    A command ended by a signal has removed its unfinished outputs and printed its line; it
    leaves with status 130 at once (streams flushed), because the interpreter's own exit can
    turn a KeyboardInterrupt it saw pass by into death by SIGINT (status -2), which was seen
    on a loaded machine. Otherwise the heap is frozen (``gc.freeze``) before the interpreter
    exits: its shutdown would run full collections over every object numba and the command
    made (0.3-0.5 s after ``process`` of a 48 s recording), to free memory the operating
    system takes back anyway. ``atexit`` still runs; objects that are garbage only as a cycle
    are left to the operating system (crankpress closes its files itself).
    """
    status = main()
    if status == INTERRUPTED_STATUS:
        import os
        import sys

        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(status)
    import gc

    gc.freeze()
    return status


if __name__ == "__main__":
    raise SystemExit(run())
