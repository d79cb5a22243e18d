"""Where the processing time goes, stage by stage, against what the hardware allows, in one run.

Records a simulated test point (default: the nominal 1000 rpm 10 Nm, 400 cycles, ~48 s, 4 ADC
channels at 100 kS/s; ``--cylinders 4`` or ``6`` an in-line engine of that many, ``--teeth`` the
60-2 tooth-wheel path instead of the encoder), processes its raw blocks in memory as ``crankpress
process`` does (runs of ``COALESCE_S`` s, :func:`crankpress.process.pipeline.run`), and prints:

* the processing's CPU time (median of ``--repeat`` runs; one thread, so CPU time is the time it
  takes on a free core, whatever the other load on the machine);
* per stage, from one instrumented run (each stage's CPU time, ``_cycle_outputs`` with its parts
  below it), in ms, in ns per ADC sample row (all channels at one instant) and in ns per output
  point where a stage makes points (the 0.1-deg fine grid of the pressure stage);
* the floors measured in the same run: one ``np.sum`` pass over the raw codes (each byte read once:
  what any stage that looks at every sample pays), and writing float64 values as many as the fine
  grid has points (what the pressure stage must at least write).

    python bench/bench_stages.py [--cycles 400] [--repeat 5] [--cylinders 3] [--teeth] [--rpm 1000]
"""

from __future__ import annotations

import argparse
import collections
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.teeth_source import SimTeethSource
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process import pipeline as P
from crankpress.process import pressure as PR
from crankpress.process.calibration import calibrate_from_blocks
from crankpress.process.coalesce import coalesce
from crankpress.process.offline import COALESCE_S
from crankpress.recording.blocks import AnalogBlock, CounterBlock
from crankpress.recording.info import RecordingInfo
from crankpress.recording.reader import open_recording

#: (module, function, parent): the stages timed, a part indented under its parent.
STAGES = [
    (P, "edges_step", None), (P, "revolutions_step", None), (P, "teeth_step", None),
    (P, "kinematics_step", None),
    (P, "pressure_step", None), (PR, "_fine_kernel", "pressure_step"), (PR, "_fir_decimate3", "pressure_step"),
    (P, "cycles_step", None),
    (P, "_cycle_outputs", None), (P, "cycle_metrics_array", "_cycle_outputs"), (P, "knock_array", "_cycle_outputs"),
    (P, "window_saturation", "_cycle_outputs"), (P, "cycle_flags", "_cycle_outputs"),
    (P, "combustion_classes", "_cycle_outputs"),
    (P, "misfire_step", None),
]
#: Firing TDC of each cylinder (cylinder order) of the in-line engines ``--cylinders`` makes.
FIRING = {1: [0.0], 3: [0.0, 240.0, 480.0], 4: [0.0, 180.0, 540.0, 360.0],
          6: [0.0, 480.0, 240.0, 600.0, 120.0, 360.0]}


def stage_split(blocks: list, cfg: P.PipelineConfig) -> tuple[float, dict]:
    """CPU time of one processing of ``blocks`` and of each stage in it (s)."""
    acc: collections.Counter = collections.Counter()
    originals = {(mod, name): getattr(mod, name) for mod, name, _ in STAGES if hasattr(mod, name)}

    def wrap(name, f):
        def g(*a, **k):
            t0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                acc[name] += time.process_time() - t0
        return g

    try:
        for (mod, name), f in originals.items():
            setattr(mod, name, wrap(name, f))
        t0 = time.process_time()
        list(P.run(blocks, cfg))
        total = time.process_time() - t0
    finally:
        for (mod, name), f in originals.items():
            setattr(mod, name, f)
    return total, dict(acc)


def cpu_time(fn, repeat: int) -> list[float]:
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=400, help="engine cycles of the test point")
    ap.add_argument("--repeat", type=int, default=5, help="repetitions; the median is reported")
    ap.add_argument("--cylinders", type=int, default=3, choices=sorted(FIRING), help="in-line engine of so many")
    ap.add_argument("--teeth", action="store_true", help="the 60-2 tooth-wheel path instead of the encoder")
    ap.add_argument("--rpm", type=float, default=1000.0, help="engine speed, rpm")
    args = ap.parse_args()

    sim = SimConfig()
    if args.cylinders != 3:
        sim = sim.replace(engine={"n_cylinders": args.cylinders, "firing_tdc_deg": FIRING[args.cylinders]})
    bed = SimTestBed(sim, cycles=args.cycles, speed_rpm=args.rpm, seed=0)
    cal = None
    if not args.teeth:
        cal = calibrate_from_blocks([b for b in SimTestBed(mode="coast_down").blocks() if isinstance(b, CounterBlock)])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "stages.mcap"
        record(SimTeethSource(bed) if args.teeth else bed, path, progress=False)
        rec = open_recording(path)
        cfg = P.PipelineConfig.for_recording(RecordingInfo.from_metadata(rec.metadata), calibration=cal)
        raw = [b for _topic, _t, b in rec.iter_messages([t.topic for t in rec.topics() if t.topic.startswith("/raw/")])]
    blocks = list(coalesce(raw, COALESCE_S))
    adc = [b for b in raw if isinstance(b, AnalogBlock)]
    rows = sum(len(b) for b in adc)
    duration_s = rows / adc[0].sample_rate_hz
    list(P.run(blocks, cfg))  # warm-up: kernels loaded, caches filled

    t_proc = statistics.median(cpu_time(lambda: list(P.run(blocks, cfg)), args.repeat))
    t_split, split = stage_split(blocks, cfg)
    codes = [b.codes for b in adc]
    t_sum = statistics.median(cpu_time(lambda: [c.sum() for c in codes], args.repeat))
    n_fine = int(round(duration_s * args.rpm * 6.0 / cfg.pressure_config().fine_step_deg)) * (adc[0].codes.shape[1])
    buf = np.empty(n_fine)
    t_write = statistics.median(cpu_time(lambda: buf.fill(1.0), args.repeat))

    engine = f"{args.cylinders}-cylinder" + (", 60-2 tooth wheel" if args.teeth else ", encoder")
    print(f"recording: {engine}, {args.rpm:g} rpm, {args.cycles} cycles, {duration_s:.2f} s, {rows} ADC rows x "
          f"{adc[0].codes.shape[1]} channels ({adc[0].codes.dtype}); load {os.getloadavg()[0]:.2f}")
    print(f"processing in memory (CPU, median of {args.repeat}): {t_proc:7.3f} s = {t_proc / rows * 1e9:6.1f} ns a "
          f"row -> {duration_s / t_proc:6.1f}x real time")
    print(f"floors: np.sum over the raw codes {t_sum * 1e3:6.1f} ms ({t_sum / rows * 1e9:.2f} ns a row); "
          f"writing {n_fine / 1e6:.1f} M float64 (the fine grid's points) {t_write * 1e3:6.1f} ms "
          f"({t_write / n_fine * 1e9:.2f} ns a point)")
    print(f"stages (CPU, one instrumented run of {t_split:.3f} s):")
    print(f"    {'stage':24s} {'ms':>7s} {'ns/row':>7s} {'share':>6s}")
    top = 0.0
    for _mod, name, parent in STAGES:
        if name not in split:
            continue
        t = split[name]
        top += t if parent is None else 0.0
        label = ("  " + name) if parent else name
        extra = f"   {t / n_fine * 1e9:5.2f} ns a fine point" if name in ("pressure_step", "_fine_kernel") else ""
        print(f"    {label:24s} {t * 1e3:7.1f} {t / rows * 1e9:7.2f} {100 * t / t_split:5.1f}%{extra}")
    other = t_split - top
    print(f"    {'other (chain, blocks)':24s} {other * 1e3:7.1f} {other / rows * 1e9:7.2f} "
          f"{100 * other / t_split:5.1f}%")


if __name__ == "__main__":
    main()
