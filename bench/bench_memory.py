"""Peak memory of `crankpress record` and `crankpress process` against the recording's length.

Each command runs in a fresh Python process, once on a short recording and once on one
``--factor`` times longer (default 10x); the process reports its own peak resident set
size (``ru_maxrss``). Streaming means the long run needs no more memory than the short
one: the target is a ratio of at most 1.15 for both commands. Then the figure to compare
between versions: the peak RSS of the command ``crankpress process`` of the nominal 48 s
recording (400 cycles, recorded by ``crankpress record``), as its parent sees it
(``getrusage(RUSAGE_CHILDREN)``); a change to the processing (threads, queues, buffers)
should not raise it.

    python bench/bench_memory.py [--cycles 200] [--factor 10]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_cli import crankpress_command  # bench/ is the script's folder, first on sys.path

RECORD = """
import resource, sys
from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
record(SimTestBed(cycles=int(sys.argv[1]), seed=1), sys.argv[2], progress=False)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""

PROCESS = """
import resource, sys
from crankpress.process.offline import process_recording
process_recording(sys.argv[1], sys.argv[2], progress=False)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""

COMMAND = """
import resource, subprocess, sys
subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
"""

BASELINE = """
import resource
import crankpress.acquire.sim.testbed, crankpress.process.offline, crankpress.acquire.capture
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def peak_mib(code: str, *args) -> float:
    """Peak RSS (MiB) of a fresh interpreter running ``code`` with ``args``."""
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], check=True, capture_output=True,
                         text=True).stdout
    return int(out.split()[-1]) / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=200, help="cycles of the short recording (default 200)")
    ap.add_argument("--factor", type=int, default=10, help="length of the long recording / short (default 10)")
    args = ap.parse_args()
    base = peak_mib(BASELINE)
    print(f"imports alone (same-run baseline): {base:.0f} MiB")
    with tempfile.TemporaryDirectory() as d:
        rows = []
        for what, code in (("record", RECORD), ("process", PROCESS)):
            peaks = []
            for n in (args.cycles, args.cycles * args.factor):
                raw, out = Path(d) / f"raw{n}.mcap", Path(d) / f"p{n}.mcap"
                peaks.append(peak_mib(code, n, raw) if what == "record" else peak_mib(code, raw, out))
            rows.append((what, *peaks))
        print(f"{'command':<9} {args.cycles:>6} cycles {args.cycles * args.factor:>7} cycles   ratio   above imports")
        for what, short, long in rows:
            print(f"{what:<9} {short:>9.0f} MiB {long:>11.0f} MiB   {long / short:5.2f}   "
                  f"{(long - base) / max(short - base, 1e-9):5.2f}x")
        worst = max(long / short for _, short, long in rows)
        print(f"worst ratio {worst:.2f} (target <= 1.15): {'met' if worst <= 1.15 else 'NOT met'}")
        cp = crankpress_command()
        nominal, out = Path(d) / "nominal.mcap", Path(d) / "nominal_p.mcap"
        subprocess.run([*cp, "record", "--rpm", "1000", "--load", "10", "--cycles", "400", "-o", str(nominal), "-q"],
                       check=True, stdout=subprocess.DEVNULL)
        peak = peak_mib(COMMAND, *cp, "process", nominal, "-o", out, "-q")
        print(f"crankpress process of the 48 s recording (400 cycles): peak RSS {peak:.0f} MiB "
              f"({peak - base:.0f} MiB above the imports)")


if __name__ == "__main__":
    main()
