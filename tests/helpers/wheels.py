"""Shared pieces of the crank-wheel tests: kinematics with a speed ripple, and its mean speed."""

from __future__ import annotations

import numpy as np

from crankpress.recording.blocks import TruthKinematics


def ripple_truth(order, rpm, amp, revs=14, theta0_deg=-3.0):
    """Kinematics on a 1 deg grid with ``omega = w0 (1 + amp sin(order theta))`` (time by
    integrating 1/omega on a 0.01 deg grid)."""
    fine = theta0_deg + np.arange(0.0, 360.0 * revs + 2.0, 0.01)
    w = np.radians(rpm * 6.0) * (1.0 + amp * np.sin(np.radians(order * fine)))
    t = np.concatenate([[0.0], np.cumsum(0.5 * (1 / w[1:] + 1 / w[:-1]) * np.radians(0.01))])
    return fine[::100], t[::100], w[::100]


def truth_blocks(theta, t, w):
    """The kinematics as one TruthKinematics block."""
    return [TruthKinematics(float(theta[0]), 1.0, t, w, np.zeros_like(w), float(t[0]))]


def truth_rpm(theta, t, starts_s, ends_s):
    """Mean speed over the revolutions [start, end) of the truth, rpm (360 deg per revolution)."""
    th = np.interp(starts_s, t, theta)
    return 60.0 * starts_s.size / float(np.sum(np.interp(th + 360.0, theta, t) - starts_s))
