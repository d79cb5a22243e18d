"""What `crankpress process`'s checks cost beside the chain, split into numba's one-time start-up and work.

Records a simulated test point (default 42 cycles at 1000 rpm 10 Nm, ~5 s; ``--cycles 400`` the
48 s nominal one) and a coast-down's encoder table (or takes ``RECORDING`` and ``--encoder``), then
in one process, ``--repeat`` times each:

* :func:`~crankpress.process.offline.plan_processing` (the recording's info, the encoder table
  against its first revolutions, the engine, the TDC offset): CPU and wall time and the bytes read
  from the file (``/proc/self/io`` rchar, Linux); its first call includes numba's start-up (the first
  cached kernel's load), which the chain would pay otherwise;
* :func:`~crankpress.process.calibration.check_against_recording` alone;
* :func:`~crankpress.process.tdc.stated_offset_warning` on the first cycles the chain kept
  (:class:`~crankpress.process.tdc.PressureSample`), the check of a stated TDC offset, and
  :func:`~crankpress.process.tdc.clock_drift_warning` on the first and last (the ADC's clock);
* the whole :func:`~crankpress.process.offline.process_file` in the calling thread (``overlap=False``),
  so that its CPU time is one thread's (its bytes read include the source's SHA-256 for the provenance).

CPU time is what a free core takes whatever the other load; the bytes say what is read twice.

    python bench/bench_checks.py [RECORDING] [--encoder TABLE.json] [--cycles 42] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from crankpress.process import offline as O
from crankpress.process import tdc as T
from crankpress.process.calibration import EncoderCalibration, check_against_recording
from crankpress.recording.reader import open_recording

#: Calibrates the simulator's encoder from a coast-down into the table ``argv[1]`` (in a process of its own,
#: so that this one's first plan loads numba's kernels as ``crankpress process`` does).
CALIBRATE = ("import sys; from crankpress.acquire.sim.testbed import SimTestBed; "
             "from crankpress.process.calibration import calibrate_from_blocks; "
             "from crankpress.recording.blocks import CounterBlock; "
             "calibrate_from_blocks([b for b in SimTestBed(mode='coast_down').blocks() "
             "if isinstance(b, CounterBlock)]).save(sys.argv[1])")


def bytes_read() -> int | None:
    """Bytes this process has read so far (``/proc/self/io`` rchar), None where there is none."""
    try:
        with open("/proc/self/io") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("rchar"))
    except (OSError, StopIteration):
        return None


def measured(fn: Callable[[], object]) -> tuple[float, float, float | None]:
    """(CPU s, wall s, MB read) of one call of ``fn``."""
    r0, c0, w0 = bytes_read(), time.process_time(), time.perf_counter()
    fn()
    c, w, r1 = time.process_time() - c0, time.perf_counter() - w0, bytes_read()
    return c, w, (r1 - r0) / 1e6 if r0 is not None and r1 is not None else None


def row(name: str, runs: list[tuple[float, float, float | None]]) -> str:
    cpu, wall, mb = zip(*runs)
    read = f"{statistics.median(mb):7.2f} MB" if mb[0] is not None else "      -"
    return (f"{name:44s} cpu {1e3 * statistics.median(cpu):7.1f} ms  wall {1e3 * statistics.median(wall):7.1f} ms  "
            f"read {read}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", nargs="?", type=Path, help="raw recording (default: one recorded here)")
    ap.add_argument("--encoder", type=Path, help="encoder table (default: calibrated here from a coast-down)")
    ap.add_argument("--cycles", type=int, default=42, help="engine cycles of the recorded test point")
    ap.add_argument("--repeat", type=int, default=3, help="warm repetitions; the median is reported")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_checks_"))
    src = args.recording
    if src is None:
        src = work / "point.mcap"  # recorded in a process of its own, as the calibration: see CALIBRATE
        subprocess.run([sys.executable, "-m", "crankpress", "record", "--rpm", "1000", "--load", "10", "--cycles",
                        str(args.cycles), "-o", str(src), "-q"], check=True, stdout=subprocess.DEVNULL)
    enc = args.encoder
    if enc is None:
        enc = work / "encoder.json"  # calibrated in a process of its own: this one's kernels stay unloaded
        subprocess.run([sys.executable, "-c", CALIBRATE, str(enc)], check=True)
    print(f"{src} ({src.stat().st_size / 1e6:.1f} MB), encoder table {enc}")
    first = measured(lambda: O.plan_processing(src, encoder=enc))
    print(row("plan_processing, first call (numba start-up)", [first]))
    plan = O.plan_processing(src, encoder=enc)
    print(row("plan_processing", [measured(lambda: O.plan_processing(src, encoder=enc))
                                  for _ in range(args.repeat)]))
    cal = EncoderCalibration.load(enc)

    def check_table() -> None:
        check_against_recording(cal, O.read_counter_blocks(open_recording(src), list(O.ENCODER_TOPICS)), str(enc))

    print(row("  check_against_recording", [measured(check_table) for _ in range(args.repeat)]))
    kept: list = []
    kept_drift: list = []
    original, original_drift = T.stated_offset_warning, T.clock_drift_warning

    def keeping(*a: object, **k: object) -> str | None:
        kept.append(a)
        return original(*a, **k)  # type: ignore[arg-type]

    def keeping_drift(*a: object, **k: object) -> str | None:
        kept_drift.append(a)
        return original_drift(*a, **k)  # type: ignore[arg-type]

    T.stated_offset_warning, T.clock_drift_warning = keeping, keeping_drift  # type: ignore[assignment]
    try:
        runs = [measured(lambda: O.process_file(src, work / "p.mcap", encoder=enc, plan=plan, overwrite=True,
                                                overlap=False)) for _ in range(args.repeat + 1)]
    finally:
        T.stated_offset_warning, T.clock_drift_warning = original, original_drift
    print(row("process_file, first call (more kernels)", runs[:1]))
    print(row("process_file (one thread)", runs[1:]))
    if kept:
        print(row("  stated_offset_warning (first cycles)", [measured(lambda: original(*kept[0]))
                                                              for _ in range(args.repeat)]))
    if kept_drift:  # the first cycles' fit again, and the last cycles'
        print(row("  clock_drift_warning (first and last cycles)", [measured(lambda: original_drift(*kept_drift[0]))
                                                                    for _ in range(args.repeat)]))


if __name__ == "__main__":
    main()
