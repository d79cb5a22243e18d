"""Processes a test starts in their own session (a viewer, a server, Xvfb)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess


def stop_group(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """End ``proc`` and its children (started with ``start_new_session=True``): SIGTERM to its
    process group, SIGKILL when it has not ended after ``timeout_s``. A shim such as ``rerun``
    runs the real program as its child, so the whole group is signalled."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=timeout_s)
