"""Logic-analyser edge lists of a simulated crank wheel and cam, from the simulator's truth."""

from __future__ import annotations

import math

import numpy as np

from crankpress.acquire.sim.ecu import ToothWheelConfig
from crankpress.recording.blocks import TruthKinematics


def truth_arrays(blocks):
    """Angle (convention frame, cumulative), time and speed of the truth grid."""
    tk = [b for b in blocks if isinstance(b, TruthKinematics)]
    return (np.concatenate([b.theta0_deg + b.step_deg * np.arange(len(b)) for b in tk]),
            np.concatenate([b.t_s for b in tk]), np.concatenate([b.omega_rad_s for b in tk]))


def angle_times(truth, ang_deg):
    """Times (s) at which the crank passes ``ang_deg`` (cubic Hermite in angle, dt/dtheta = 1/omega)."""
    theta, t, om = truth
    ang = np.asarray(ang_deg, dtype=np.float64)
    i = np.clip(np.searchsorted(theta, ang, side="right") - 1, 0, theta.size - 2)
    h = (theta[i + 1] - theta[i]) * math.pi / 180.0
    s = (ang - theta[i]) / (theta[i + 1] - theta[i])
    return ((2 * s**3 - 3 * s**2 + 1) * t[i] + (s**3 - 2 * s**2 + s) * h / om[i]
            + (-2 * s**3 + 3 * s**2) * t[i + 1] + (s**3 - s**2) * h / om[i + 1])


def wheel_edges(truth, wheel: ToothWheelConfig, *, duty=0.5, late_rising_beside_gap=0.0):
    """Rising and falling edge times of a wheel's teeth (any pattern): tooth ``p`` is high from
    its angle for ``duty`` of a pitch. ``late_rising_beside_gap``: the tooth before the
    reference gap rises this many pitches late (an attenuated tooth whose rising edge crosses
    the level late)."""
    theta = truth[0]
    pitch = 360.0 / wheel.teeth
    k = np.arange(math.ceil((theta[0] - wheel.first_tooth_deg) / pitch) + 1,
                  math.floor((theta[-1] - wheel.first_tooth_deg) / pitch) - 1)
    present = wheel.present()
    k = k[np.isin(np.mod(k, wheel.teeth), present)]
    rise = wheel.first_tooth_deg + pitch * k
    rise = rise + np.where(np.mod(k, wheel.teeth) == present[-1], late_rising_beside_gap * pitch, 0.0)
    fall = wheel.first_tooth_deg + pitch * (k + duty)
    return angle_times(truth, rise), angle_times(truth, fall)


def half_moon_edges(truth, rise_deg, high_deg=360.0):
    """A cam high from ``rise_deg`` (convention frame) for ``high_deg`` of every cycle: a
    half-moon (360 deg), or a single tooth (a few deg)."""
    theta = truth[0]
    j = np.arange(math.ceil((theta[0] - rise_deg) / 720.0), math.floor((theta[-1] - rise_deg - high_deg) / 720.0) + 1)
    return angle_times(truth, rise_deg + 720.0 * j), angle_times(truth, rise_deg + high_deg + 720.0 * j)


def with_double_edges(rising, falling, *, every=50, width_s=3e-6):
    """Add a double edge (a bounce: down and up again ``width_s`` after the edge, halfway down)
    after every ``every``-th rising edge; returns the new edges and the number added."""
    at = rising[every - 1::every]
    return (np.sort(np.concatenate([rising, at + width_s])), np.sort(np.concatenate([falling, at + width_s / 2])),
            int(at.size))


def exact_stamps(t_s, epoch_s: int) -> list:
    """``epoch_s + t_s`` printed to 1 ns, exactly (integer seconds and nanoseconds: no float64
    rounding at a Unix time of 1.7e9 s)."""
    ns = np.rint(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)
    return [f"{epoch_s + int(n) // 10**9}.{int(n) % 10**9:09d}" for n in ns]


def write_logic_csv(path, channels, *, t0_s=0.0, epoch_s=None):
    """A logic analyser's export: a row at every change of any channel, its time and the 0/1
    level of every channel. ``channels``: name -> (rising times, falling times); each starts low.
    ``epoch_s``: the times printed as a Unix time, that many whole seconds on (:func:`exact_stamps`)."""
    names = list(channels)
    ev_t, ev_c, ev_l = [], [], []
    for c, name in enumerate(names):
        r, f = channels[name]
        ev_t += [r, f]
        ev_c += [np.full(r.size, c), np.full(f.size, c)]
        ev_l += [np.ones(r.size, np.int8), np.zeros(f.size, np.int8)]
    t, c, lv = np.concatenate(ev_t), np.concatenate(ev_c), np.concatenate(ev_l)
    order = np.lexsort((c, t))
    t, c, lv = t[order], c[order], lv[order]
    level = np.zeros((t.size + 1, len(names)), np.int8)
    for j in range(len(names)):  # level of channel j after each row: that of its last event so far
        last = np.maximum.accumulate(np.where(c == j, np.arange(t.size), -1))
        level[1:, j] = np.where(last >= 0, lv[np.maximum(last, 0)], 0)
    times = np.concatenate([[t0_s], t])
    with open(path, "w") as fh:
        fh.write("Time [s]," + ",".join(names) + "\n")
        stamps = [f"{x:.9f}" for x in times] if epoch_s is None else exact_stamps(times, epoch_s)
        fh.writelines(f"{x}," + ",".join(str(v) for v in row) + "\n" for x, row in zip(stamps, level))
    return path
