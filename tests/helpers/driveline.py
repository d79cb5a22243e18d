"""Crank kinematics for the driveline tests: a mode between the trained speeds, random records."""

from __future__ import annotations

import numpy as np

#: Samples a cycle (1 deg grid).
SPC = 720
#: A mode between the firing frequencies of a three-cylinder at 1000 and 2000 rpm (25-50 Hz, seen
#: on the crank as 17 Hz with the crank held, the dynamometer 3.5 times the engine's inertia).
MODE = {"driveline_hz": 17.0, "driveline_zeta": 0.03, "driveline_inertia_ratio": 3.5}


def kinematic_record(n_cycles: int, rng: np.random.Generator, speed_rad_s: float) -> np.ndarray:
    """Random smooth acceleration and a speed ripple around ``speed_rad_s``, (n, SPC, 2)."""
    n = n_cycles * SPC
    a = np.convolve(rng.standard_normal(n + 40), np.ones(8) / 8, mode="same")[20:20 + n] * 3000.0
    w = speed_rad_s + np.cumsum(rng.standard_normal(n)) * 0.05
    return np.stack([a, w], axis=1).reshape(n_cycles, SPC, 2)
