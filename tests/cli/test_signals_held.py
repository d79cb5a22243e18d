"""``stop_signals_held``: a stop signal sent inside waits and is handled on leaving (numba's set-up at
the start of a command is not cut by it; core/numba_start.py). In a fresh interpreter."""

import json
import subprocess
import sys

_CASE = """
import json, os, signal
from crankpress.stop_signals import stop_signals_held
left, seen = [], []
signal.signal(signal.SIGTERM, lambda s, f: seen.append(len(left)))
with stop_signals_held():
    os.kill(os.getpid(), signal.SIGTERM)
    sum(range(100000))  # bytecode for a handler to run at, were the signal not held
    during = list(seen)
    left.append(1)
sum(range(100000))
print(json.dumps({"during": during, "seen": seen,
                  "blocked_after": signal.SIGTERM in signal.pthread_sigmask(signal.SIG_BLOCK, [])}))
"""


def test_a_signal_inside_is_handled_on_leaving():
    out = subprocess.run([sys.executable, "-c", _CASE], capture_output=True, text=True, timeout=120, check=True)
    r = json.loads(out.stdout.splitlines()[-1])
    assert r["during"] == []  # not handled inside
    assert r["seen"] == [1]  # handled once, after leaving
    assert r["blocked_after"] is False  # the mask put back
