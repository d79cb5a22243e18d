"""Accuracy of processed crank acceleration against the simulator's truth, with and
without the coast-down encoder calibration (the figures in docs/processing.md).

    python bench/accuracy_kinematics.py [--cycles 400] [--rpm 1000] [--load 10]
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.signal

from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.calibration import calibrate_from_blocks
from crankpress.process.order_filter import order_filter_sos
from crankpress.process.pipeline import PipelineConfig, run
from crankpress.recording.blocks import CounterBlock, Kinematics, TruthKinematics


def grids_of(blocks, cal) -> list:
    """The chain's Kinematics blocks without pressure (trigger frame: offset 0)."""
    return [d for d in run(blocks, PipelineConfig(calibration=cal, with_pressure=False)) if isinstance(d, Kinematics)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=400)
    ap.add_argument("--rpm", type=float, default=1000.0)
    ap.add_argument("--load", type=float, default=10.0)
    a = ap.parse_args()
    coast = [b for b in SimTestBed(mode="coast_down").blocks() if isinstance(b, CounterBlock)]
    cal = calibrate_from_blocks(coast)
    bed = SimTestBed(speed_rpm=a.rpm, load_nm=a.load, cycles=a.cycles, seed=0)
    blocks = list(bed.blocks())
    tk = [b for b in blocks if isinstance(b, TruthKinematics)]
    th0 = tk[0].theta0_deg
    sos = order_filter_sos(360)
    ref_a = scipy.signal.sosfiltfilt(sos, np.concatenate([b.alpha_rad_s2 for b in tk]))
    ref_w = scipy.signal.sosfiltfilt(sos, np.concatenate([b.omega_rad_s for b in tk]))
    print(f"{a.rpm:g} rpm {a.load:g} Nm, {a.cycles} cycles; "
          f"calibration from {cal.revolutions_used} coast-down revolutions")
    print("| encoder table | acceleration correlation | acceleration RMS error (% of RMS) | speed RMS error (rad/s) |")
    print("|---|---|---|---|")
    for name, c in (("calibrated (coast-down)", cal), ("nominal 1 deg (uncalibrated)", None)):
        g = grids_of(blocks, c)
        theta = np.concatenate([(x.first_index + np.arange(len(x))) * x.step_deg for x in g])
        alpha = np.concatenate([x.alpha_rad_s2 for x in g])
        omega = np.concatenate([x.omega_rad_s for x in g])
        idx = np.round(theta + bed.metadata()["trigger_angle_deg"] - th0).astype(int)
        keep = (theta > 1000) & (theta < theta[-1] - 1000)
        r = ref_a[idx[keep]]
        e = alpha[keep] - r
        ew = omega[keep] - ref_w[idx[keep]]
        print(f"| {name} | {np.corrcoef(alpha[keep], r)[0, 1]:.4f} | "
              f"{100 * np.sqrt(np.mean(e**2)) / np.sqrt(np.mean(r**2)):.2f} | {np.sqrt(np.mean(ew**2)):.4f} |")


if __name__ == "__main__":
    main()
