"""Cost of the live viewer: `crankpress process` with ``--viewer save`` against ``--viewer none``.

Records the nominal test point (1000 rpm 10 Nm, default 400 cycles) and a coast-down to a
temporary folder, then times the real processing of the file (read, pipeline, write the
derived MCAP) with no viewer and with the viewer saving a .rrd (the same listener the
CLI attaches: derived blocks in bulk ``send_columns``), median of ``--repeat`` runs each,
interleaved so machine noise hits both alike.

    python bench/bench_viz.py [--cycles 400] [--repeat 3]

Acceptance: with the viewer at most 15 % slower (ratio <= 1.15).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli.viewer import block_listener, open_job_viewer
from crankpress.process.calibration import calibrate_recording
from crankpress.process.offline import process_recording


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        record(SimTestBed(mode="coast_down"), d / "coast.mcap", progress=False)
        record(SimTestBed(cycles=a.cycles), d / "run.mcap", progress=False)
        cal = calibrate_recording(d / "coast.mcap")
        process_recording(d / "run.mcap", d / "warm.mcap", calibration=cal, progress=False)  # numba cache
        t_none, t_save, size = [], [], 0
        for i in range(a.repeat):
            t0 = time.perf_counter()
            process_recording(d / "run.mcap", d / f"n{i}.mcap", calibration=cal, progress=False)
            t_none.append(time.perf_counter() - t0)
            rrd = d / f"v{i}.rrd"
            t0 = time.perf_counter()
            viewer = open_job_viewer(argparse.Namespace(viewer=["save", str(rrd)]), "bench")
            process_recording(d / "run.mcap", d / f"s{i}.mcap", calibration=cal, progress=False,
                              listeners=block_listener(viewer, batch_s=10.0, raw_kinematics=False, compact=True))
            viewer.close()
            t_save.append(time.perf_counter() - t0)
            size = rrd.stat().st_size
        none, save = statistics.median(t_none), statistics.median(t_save)
    print(f"processing {a.cycles} cycles (48 s of data at 400 cycles), median of {a.repeat}:")
    print(f"  --viewer none : {none:.3f} s")
    print(f"  --viewer save : {save:.3f} s  ({size / 1e6:.1f} MB .rrd)")
    print(f"  ratio save/none = {save / none:.3f}  -> {'PASS' if save / none <= 1.15 else 'FAIL'} (<= 1.15)")


if __name__ == "__main__":
    main()
