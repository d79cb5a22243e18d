"""Cost of the live viewer: processing with ``--viewer save`` against ``--viewer none``.

The workload is a simulated recording (100 cycles at 1000 rpm by default): the real
processing driver (:func:`crankpress.process.cycles.process_blocks`) is timed over its
raw blocks, and the viewer's listener (:class:`crankpress.viz.log_blocks.BlockLogger`)
over the same raw blocks plus the derived blocks such a run produces (kinematics on the
1-deg grid, three cylinder pressures and the merged trace per cycle, per-cycle metrics),
written to a .rrd file and flushed. ``--viewer none`` is just iterating the blocks.

    python bench/bench_viz.py [--cycles 100] [--adc-stride 1] [--repeat 3]

Prints each time and the ratio (processing + logging) / (processing + iterating);
acceptance: at most 1.15.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from crankpress.acquire import blocks as B
from crankpress.acquire.sim.testbed import SimTestBed


def derived_blocks(raw, engine_cycles, cylinder_cycles):
    """Derived blocks of the size a processing run produces (values from the run and the sim)."""
    out = []
    for b in raw:
        if isinstance(b, B.TruthKinematics):  # stands in for /derived/kinematics: same grid, same size
            n = len(b)
            first = int(round(b.theta0_deg))
            out.append(B.Kinematics(0, first, 1.0, 0.0, b.t_s, b.omega_rad_s, b.alpha_rad_s2,
                                    b.omega_rad_s, b.alpha_rad_s2, b.time_s))
            assert n == len(out[-1])
    for ec in engine_cycles:
        theta0 = float(ec.theta_deg[0])
        out.append(B.CylinderPressure(ec.cycle, theta0, 1.0, ec.p_cyl_bar, float(ec.t_s[0])))
        out.append(B.MergedPressure(ec.cycle, theta0, 1.0, ec.p_bar, float(ec.t_s[0])))
    for cc in cylinder_cycles:
        k = int(np.argmax(cc.grid_p_bar))
        out.append(B.CycleMetrics(cc.cycle, cc.cylinder, cc.firing_tdc_deg, float(cc.grid_p_bar[k]),
                                  float(cc.grid_theta_local_deg[k]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                  cc.t_firing_tdc_s))
    out.sort(key=lambda b: b.time_s)
    return out


def time_processing(path: Path) -> tuple[float, list, list]:
    """A processing run: read the recording's raw topics and run the processing driver."""
    from crankpress.acquire.reader import open_recording
    from crankpress.process.cycles import process_blocks

    t0 = time.perf_counter()
    rec = open_recording(path)
    raw = (b for _, _, b in rec.iter_messages(["/raw/encoder/rev", "/raw/encoder/deg", "/raw/adc"]))
    ccs, ecs, _ = process_blocks(raw)
    return time.perf_counter() - t0, ccs, ecs


def time_logging(blocks, path: Path | None, adc_stride: int) -> float:
    from crankpress.viz.log_blocks import BlockLogger
    from crankpress.viz.stream import ViewerSpec, open_viewer

    t0 = time.perf_counter()
    if path is None:  # --viewer none: the blocks are only iterated
        for block in blocks:
            pass
        return time.perf_counter() - t0
    viewer = open_viewer(ViewerSpec("save", str(path)))
    listen = viewer.listener(lambda rec: BlockLogger(rec, adc_stride=adc_stride))
    for block in blocks:
        listen(block)
    viewer.close()
    assert not viewer.errors, viewer.errors
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=100, help="engine cycles of the simulated recording")
    ap.add_argument("--adc-stride", type=int, default=1, help="log every n-th ADC row (1 = all)")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions; medians are reported")
    args = ap.parse_args()
    from crankpress.acquire.record import record

    raw = list(SimTestBed(cycles=args.cycles).blocks())
    data_s = max(b.time_s for b in raw)
    everything = [b for b in raw if not type(b).__name__.startswith("Truth")]
    rows = {"derived": [], "all": []}
    procs, nones, sizes = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        mcap = Path(tmp) / "bench.mcap"
        record(SimTestBed(cycles=args.cycles), mcap, progress=False)
        _, ccs, ecs = time_processing(mcap)  # warm-up: numba compiles, rerun imports
        derived = derived_blocks(raw, ecs, ccs)
        time_logging(derived[:50], Path(tmp) / "warmup.rrd", args.adc_stride)
        workloads = {"derived": derived, "all": sorted(everything + derived, key=lambda b: b.time_s)}
        for rep in range(args.repeat):
            procs.append(time_processing(mcap)[0])
            nones.append(time_logging(workloads["all"], None, args.adc_stride))
            for name, blocks in workloads.items():
                path = Path(tmp) / f"{name}{rep}.rrd"
                rows[name].append(time_logging(blocks, path, args.adc_stride))
                if name == "all":
                    sizes.append(path.stat().st_size)
    p, n = statistics.median(procs), statistics.median(nones)
    d, a = statistics.median(rows["derived"]), statistics.median(rows["all"])
    print(f"workload: {args.cycles} cycles = {data_s:.1f} s of data; {len(derived)} derived blocks, "
          f"{len(everything)} raw blocks; ADC stride {args.adc_stride}")
    print(f"processing run (read .mcap + process_blocks): {p:7.3f} s")
    print(f"  --viewer none (iterate the blocks):         {n:7.3f} s")
    print(f"  --viewer save, derived blocks:              {d:7.3f} s")
    print(f"  --viewer save, raw + derived blocks:        {a:7.3f} s  ({statistics.median(sizes) / 1e6:.1f} MB, "
          f"{a / data_s * 1e3:.1f} ms per second of data)")
    for name, t in (("derived", d), ("raw + derived", a)):
        ratio = (p + t) / (p + n)
        print(f"ratio save / none, {name:<13} = {ratio:.3f} ({(ratio - 1) * 100:+.1f} %); acceptance <= 1.15: "
              f"{'PASS' if ratio <= 1.15 else 'FAIL'}")


if __name__ == "__main__":
    main()
