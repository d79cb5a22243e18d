"""Benchmark of the simulated test bed (a script, not a test).

Runs the simulator for N cycles (numba compile excluded by a warm-up run), prints
simulated seconds / wall seconds, and the ratio to a baseline measured in the same
run: generating the same number of float32 normal draws as the recording has ADC
values, with numpy. The baseline makes figures comparable on noisy machines.

    python bench/bench_sim.py [--cycles 400] [--rpm 1000] [--load 10] [--fs 100e3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=400)
    ap.add_argument("--rpm", type=float, default=1000.0)
    ap.add_argument("--load", type=float, default=10.0)
    ap.add_argument("--fs", type=float, default=100e3)
    a = ap.parse_args()
    cfg = SimConfig().replace(adc={"sample_rate_hz": a.fs})
    for _ in SimTestBed(cfg, speed_rpm=a.rpm, load_nm=a.load, cycles=2).blocks():
        pass  # warm-up: load the numba cache / compile
    tb = SimTestBed(cfg, speed_rpm=a.rpm, load_nm=a.load, cycles=a.cycles, seed=1)
    t0 = time.perf_counter()
    n_values = 0
    for b in tb.blocks():
        if hasattr(b, "codes"):
            n_values += b.codes.size
    wall = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    done = 0
    while done < n_values:
        k = min(1_000_000, n_values - done)
        rng.standard_normal(k, dtype=np.float32)
        done += k
    base = time.perf_counter() - t0
    sim_s = tb.duration_s
    print(f"simulated {sim_s:.2f} s ({a.cycles} cycles at {a.rpm:g} rpm, {a.load:g} N m, "
          f"{len(cfg.adc.channels)} ch at {a.fs:g} S/s) in {wall:.2f} s wall "
          f"(pre-roll {cfg.dyno.preroll_s:g} s included)")
    print(f"speed: {sim_s / wall:.1f}x real time")
    print(f"baseline (numpy normal draws of {n_values:,} values): {base:.3f} s; "
          f"simulator costs {wall / base:.1f}x the baseline")


if __name__ == "__main__":
    main()
