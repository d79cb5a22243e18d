"""Tooth-wheel inputs: tooth times from the simulator's truth, ToothBlocks, sampled tooth signals."""

from __future__ import annotations

import math

import numpy as np

from crankpress.acquire.sim.ecu import ToothWheelConfig
from crankpress.recording.blocks import ToothBlock, TruthKinematics

WHEEL = ToothWheelConfig()


TIMER_HZ = 10_000_000


def wheel_pattern_deg(seed=7, rms_deg=0.05, n=58, teeth=60):
    """A wheel's tooth errors: run-out (1st harmonic), 2nd harmonic, tooth-to-tooth scatter."""
    rng = np.random.default_rng(seed)
    th = np.radians(np.arange(n) * 360.0 / teeth)
    e = 0.6 * np.sin(th + 0.4) + 0.3 * np.sin(2 * th + 1.9) + 0.5 * rng.standard_normal(n)
    e -= e.mean()
    return e * rms_deg / np.sqrt(np.mean(e**2))


def tooth_times(truth_blocks, error_deg=None, wheel=WHEEL):
    """Tooth times (s) and wheel positions from the truth grid, tooth p at nominal + error[p]."""
    blocks = [b for b in truth_blocks if isinstance(b, TruthKinematics)]
    theta = np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in blocks])
    t = np.concatenate([b.t_s for b in blocks])
    om = np.concatenate([b.omega_rad_s for b in blocks])
    pitch = 360.0 / wheel.teeth
    k = np.arange(math.ceil((theta[0] - wheel.first_tooth_deg) / pitch) + 1,
                  math.floor((theta[-1] - wheel.first_tooth_deg) / pitch))
    k = k[np.mod(k, wheel.teeth) < wheel.teeth - wheel.missing]
    pos = np.mod(k, wheel.teeth)
    ang = wheel.first_tooth_deg + pitch * k + (0.0 if error_deg is None else error_deg[pos])
    i = np.clip(np.searchsorted(theta, ang, side="right") - 1, 0, theta.size - 2)
    h = (theta[i + 1] - theta[i]) * math.pi / 180.0
    s = (ang - theta[i]) / (theta[i + 1] - theta[i])
    ts = ((2 * s**3 - 3 * s**2 + 1) * t[i] + (s**3 - 2 * s**2 + s) * h / om[i]
          + (-2 * s**3 + 3 * s**2) * t[i + 1] + (s**3 - s**2) * h / om[i + 1])
    return ts, pos.astype(np.int64)


def tooth_blocks(t_s, pos, sizes=232, *, bits=24, start=2**24 - 3_000_000, drop=(), gap=None):
    """ToothBlocks as the CAN decoder gives them: timer ticks mod 2**bits, a new block
    after lost teeth. ``sizes`` an int or a Generator (random sizes 1..300); ``drop``:
    sequence numbers lost; ``gap``: gap flags (default from ``pos``)."""
    ticks = (np.floor(np.asarray(t_s) * TIMER_HZ).astype(np.int64) + start) % (1 << bits)
    gap = (np.asarray(pos) == 0).astype(np.uint8) if gap is None else np.asarray(gap, np.uint8)
    keep = np.ones(ticks.size, bool)
    keep[list(drop)] = False
    out, a, n = [], 0, ticks.size
    while a < n:
        b = min(n, a + (sizes if isinstance(sizes, int) else int(sizes.integers(1, 300))))
        idx = np.arange(a, b)[keep[a:b]]
        for r in np.split(idx, np.nonzero(np.diff(idx) != 1)[0] + 1) if idx.size else []:
            out.append(ToothBlock("crank", float(TIMER_HZ), bits, int(r[0]), ticks[r].astype(np.uint32),
                                  gap[r].copy(), 60, 2, 0.0))
        a = b
    return out


FS = 200e3


def tooth_signal(seed, *, rpm=2000.0, revs=20, rise_samples=1.5, snr_db=40.0, teeth=60, missing=2):
    """Hall-type tooth waveform (+-1, tanh edges) on a crank with a 1.5th-order speed ripple.

    Returns samples, sample rate and the true rising-edge times of the teeth.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(revs * 60.0 / rpm * FS)) / FS
    w_deg_s, amp_deg, f_rip = rpm / 60.0 * 360.0, 3.0, 1.5 * rpm / 60.0

    def angle(x):
        return w_deg_s * x + amp_deg * np.sin(2 * np.pi * f_rip * x)

    def rate(x):
        return w_deg_s + amp_deg * 2 * np.pi * f_rip * np.cos(2 * np.pi * f_rip * x)

    pitch = 360.0 / teeth
    k = np.arange(int(angle(t[-1]) / pitch) + 1)
    k = k[np.mod(k, teeth) < teeth - missing]
    rise_deg = pitch * k + 1.0
    times = []
    for target in (rise_deg, rise_deg + pitch / 2):
        x = target / w_deg_s
        for _ in range(6):  # Newton on angle(x) = target
            x = x - (angle(x) - target) / rate(x)
        times.append(x)
    tr, tf = times
    tau = rise_samples / FS
    s = np.zeros(t.size)
    for r, f in zip(tr, tf):
        lo, hi = max(int(r * FS) - 40, 0), min(int(f * FS) + 40, t.size)
        s[lo:hi] += 0.5 * (np.tanh((t[lo:hi] - r) / tau) - np.tanh((t[lo:hi] - f) / tau))
    x = 2.0 * s - 1.0
    x = x + rng.normal(0.0, np.sqrt(np.mean(x**2)) / 10 ** (snr_db / 20), x.size)
    keep = (tr > 5 / FS) & (tr < t[-1] - 5 / FS)
    return x, tr[keep], k[keep]
