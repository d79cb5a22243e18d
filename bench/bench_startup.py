"""What numba's start-up costs in ``crankpress process``, and whether a second thread hides it.

Records a fired test point (``--cycles``, 1000 rpm 10 Nm) and its coast-down calibration into a
temporary folder, processes it once (kernels and filter designs cached, bytecode written), then,
each in a fresh interpreter (median of ``--repeat``):

* **kernels**: ``crankpress process`` with numba's cache loads timed: ``import numba``, the first
  cached kernel (numba's one-time initialisation of its typing and target contexts), every
  further kernel (wall and CPU), the whole run; and the scipy modules the run imported.
* **exit**: how long the interpreter takes to shut down after the command returned, as
  ``crankpress`` runs it (the heap frozen, :func:`crankpress.__main__.run`) and without the
  freeze, alternated in the same run: the process's wall time less the time its command took.
* **thread**: numba's start-up (import, first kernel) and reading + decoding the file, one after
  the other and in two threads: the same wall time in both means the two do not overlap (both
  Python work under the GIL).

    python bench/bench_startup.py [--cycles 100] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Instrumented ``crankpress process`` (argv after the script): times numba's cache loads.
KERNELS = r"""
import json, runpy, sys, time
t0, c0 = time.perf_counter(), time.process_time()
import numba
t_numba = time.perf_counter() - t0
from numba.core import caching
loads = []
original = caching.Cache.load_overload
def timed(self, sig, target_context):
    t, c = time.perf_counter(), time.process_time()
    result = original(self, sig, target_context)
    loads.append((self._name.split(" ")[1], time.perf_counter() - t, time.process_time() - c, result is not None))
    return result
caching.Cache.load_overload = timed
sys.argv = ["crankpress", *sys.argv[1:]]
try:
    runpy.run_module("crankpress", run_name="__main__")
except SystemExit as exc:
    assert not exc.code, exc.code
print(json.dumps({"numba_import_s": t_numba, "loads": loads, "wall_s": time.perf_counter() - t0,
                  "cpu_s": time.process_time() - c0,
                  "scipy": sorted({".".join(m.split(".")[:2]) for m in sys.modules if m.startswith("scipy.")})}))
"""

#: numba's start-up and the reading of the file (argv: mode, path), one after the other or in two threads.
THREAD = r"""
import json, sys, threading, time
import numpy as np
mode, path = sys.argv[1], sys.argv[2]
t0, c0 = time.perf_counter(), time.process_time()
def numba_start():
    from crankpress.process.edges import _unwrap
    out = np.zeros(4, dtype=np.int64)
    _unwrap(np.zeros(4, dtype=np.int64), np.int64(0), np.int64(0), np.int64(1) << 32, out)
def read():
    from crankpress.recording.reader import open_recording
    for _ in open_recording(path).iter_messages():
        pass
if mode == "sequential":
    numba_start(); read()
else:
    th = threading.Thread(target=numba_start); th.start(); read(); th.join()
print(json.dumps({"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}))
"""


#: ``crankpress`` (argv: mode, then the command line) ended by ``run`` (the heap frozen before the
#: interpreter exits) or by ``main`` alone; writes when the command returned, on the monotonic clock.
EXIT = r"""
import sys, time
mode, stamp = sys.argv[1], sys.argv[2]
sys.argv = ["crankpress", *sys.argv[3:]]
from crankpress.__main__ import run
from crankpress.cli import main
status = run() if mode == "frozen" else main()
open(stamp, "w").write(repr(time.monotonic()))
raise SystemExit(status)
"""


def exit_time_s(mode: str, argv: list[str], stamp: Path) -> float:
    """Seconds from the command's return to the end of the process (``mode`` of :data:`EXIT`)."""
    done = subprocess.run([sys.executable, "-c", EXIT, mode, str(stamp), *argv], capture_output=True, text=True,
                          env=environment())
    end = time.monotonic()
    if done.returncode != 0:
        raise SystemExit(f"bench_startup: exit {mode} failed: {done.stderr.strip()[-600:]}")
    return end - float(stamp.read_text())


def environment() -> dict[str, str]:
    """Bytecode written and read (as an installed package has it)."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def child(code: str, argv: list[str]) -> dict:
    done = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, env=environment())
    if done.returncode != 0:
        raise SystemExit(f"bench_startup: {' '.join(argv)} failed: {done.stderr.strip()[-600:]}")
    return json.loads(done.stdout.splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=100, help="cycles of the fired recording (default 100)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per figure (median; default 5)")
    args = ap.parse_args(argv)

    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.cli import main as cli

    with tempfile.TemporaryDirectory(prefix="bench_startup_") as tmp:
        d = Path(tmp)
        record(SimTestBed(mode="coast_down"), d / "coast.mcap", progress=False)
        record(SimTestBed(speed_rpm=1000, load_nm=10, cycles=args.cycles, seed=0), d / "run.mcap", progress=False)
        assert cli(["calibrate", str(d / "coast.mcap"), "-o", str(d / "enc.json"), "-q"]) == 0
        process = ["process", str(d / "run.mcap"), "--encoder", str(d / "enc.json"), "-o", str(d / "p.mcap"), "-q",
                   "--overwrite"]
        child(KERNELS, process)  # kernels, designs and bytecode cached
        runs = [child(KERNELS, process) for _ in range(args.repeat)]
        first = [r["loads"][0] for r in runs]
        rest = [r["loads"][1:] for r in runs]
        med = statistics.median
        print(f"crankpress process, {args.cycles} cycles (median of {args.repeat}; load {os.getloadavg()[0]:.2f}):")
        print(f"  whole run                 {med(r['wall_s'] for r in runs):.3f} s wall, "
              f"{med(r['cpu_s'] for r in runs):.3f} s CPU")
        print(f"  import numba              {med(r['numba_import_s'] for r in runs):.3f} s")
        print(f"  first cached kernel       {med(f[1] for f in first):.3f} s wall, "
              f"{med(f[2] for f in first):.3f} s CPU ({first[0][0]}: numba's one-time initialisation)")
        print(f"  {len(rest[0])} further kernels        {med(sum(k[1] for k in r) for r in rest):.3f} s wall, "
              f"{med(sum(k[2] for k in r) for r in rest):.3f} s CPU")
        for i, kernel in enumerate(rest[0]):
            print(f"    {kernel[0]:34s} {med(r[i][1] for r in rest) * 1e3:6.1f} ms"
                  f"{'' if all(r[i][3] for r in rest) else '  (compiled: not in the cache)'}")
        print(f"  scipy modules imported    {', '.join(runs[0]['scipy']) or 'none'}")
        exits = [(exit_time_s("frozen", process, d / "stamp"), exit_time_s("plain", process, d / "stamp"))
                 for _ in range(args.repeat)]
        frozen, plain = med(e[0] for e in exits), med(e[1] for e in exits)
        print(f"exit after the command (median of {args.repeat} pairs, alternated):")
        print(f"  heap frozen (crankpress)  {frozen:.3f} s")
        print(f"  without the freeze        {plain:.3f} s ({plain / frozen:.1f}x)")
        pairs = [(child(THREAD, ["sequential", str(d / "run.mcap")]), child(THREAD, ["threads", str(d / "run.mcap")]))
                 for _ in range(args.repeat)]
        print("numba start-up and reading the file:")
        for i, label in enumerate(("one after the other", "in two threads")):
            print(f"  {label:24s}  {med(p[i]['wall_s'] for p in pairs):.3f} s wall, "
                  f"{med(p[i]['cpu_s'] for p in pairs):.3f} s CPU")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
