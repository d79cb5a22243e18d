"""Conventions shared by every stage of crankpress; nothing else defines them.

Crank angle
    Degrees. 0 deg is the firing TDC of cylinder 1. One engine cycle is 720 deg.
    Cylinder ``c`` (1-based) fires at ``FIRING_TDC_DEG[c - 1]`` within the cycle.
    Cycle ``k`` of cylinder ``c`` is the 720 deg window centred on that cylinder's
    firing TDC at ``720 k + FIRING_TDC_DEG[c - 1]``: intake BDC at local -180 deg,
    firing TDC at 0, expansion BDC at +180. Engine cycle ``k`` is the set of these
    windows for all cylinders (its firing TDCs at 720 k + 0, 240, 480 deg).
Cylinder-local angle
    ``theta_local_deg = wrap(theta_deg - FIRING_TDC_DEG[c])`` in ``[-360, 360)``:
    0 = that cylinder's firing TDC, -180 = its intake BDC, +180 = its expansion BDC.
TDC offset
    ``tdc_offset_deg`` (engine description, recording metadata ``engine`` section,
    ``PipelineConfig``) is where the angle reference lies: the 1 ppr index edge of an
    encoder, or the reference tooth of a crank wheel, is ``tdc_offset_deg`` crank deg
    AFTER the firing TDC of cylinder 1 (see :data:`TDC_OFFSET_CONVENTION`). Mark ``k`` of
    revolution ``r`` is then at ``360 r + tdc_offset_deg + mark_deg[k]`` (plus 0 or 360,
    the firing/gas-exchange decision). Processing a recording whose index lies at
    ``+phi`` with ``tdc_offset_deg = 0`` puts every angle ``phi`` too early (bias ``-phi``).
    ``cylinder_tdc_offset_deg[c]`` corrects one cylinder's firing TDC: it fires at
    ``FIRING_TDC_DEG[c] + cylinder_tdc_offset_deg[c]``.
Time
    Counter ticks of the 80 MHz timebase are the sample-accurate clock of a recording.
    MCAP ``log_time`` is integer nanoseconds since the recording's start trigger.
Units at the API edge
    bar, deg, rpm, Nm, rad/s, rad/s^2, s, V, J, kg m^2; each field name carries its unit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy (~0.1 s) is imported by the functions that use it: every --help reads this module
    import numpy as np

#: One engine cycle (four-stroke), deg.
CYCLE_DEG = 720.0
#: One crank revolution, deg.
REV_DEG = 360.0
#: Default number of cylinders.
N_CYLINDERS = 3
#: Firing TDC of each cylinder in the cycle, deg (firing order 1-2-3).
FIRING_TDC_DEG = (0.0, 240.0, 480.0)
#: Start of the analysis window of engine cycle 0 of the default engine, deg:
#: ``cycle_start_deg(FIRING_TDC_DEG)`` = -120 (half of the 240 deg firing interval of three
#: cylinders). It is right for three evenly firing cylinders only: any other engine takes
#: :func:`cycle_start_deg` of its own firing TDCs (-90 for four cylinders, -180 for two, -360
#: for one). Cycle ``k`` spans ``[CYCLE_START_DEG + 720 k, CYCLE_START_DEG + 720 (k + 1))``.
CYCLE_START_DEG = -120.0
#: Firing order, 1-based cylinder numbers.
FIRING_ORDER = (1, 2, 3)
#: Sign convention of ``tdc_offset_deg`` (the module docstring has the whole rule).
TDC_OFFSET_CONVENTION = ("tdc_offset_deg > 0: the index edge (or reference tooth) lies that many crank deg "
                         "after the firing TDC of cylinder 1")
#: Counter timebase of the test bed's counter card, Hz.
COUNTER_TIMEBASE_HZ = 80_000_000
#: Width of the free-running counters, bits.
COUNTER_BITS = 32
#: Marks of the fine encoder track per revolution.
ENCODER_PPR = 360
#: Pressure in Pa per bar.
PA_PER_BAR = 1.0e5
#: Nanoseconds per second (MCAP log_time unit).
NS_PER_S = 1_000_000_000


def rpm_to_rad_s(speed_rpm: float) -> float:
    """Crank speed in rad/s from rpm."""
    return speed_rpm * 2.0 * math.pi / 60.0


def rad_s_to_rpm(omega_rad_s: float | np.ndarray) -> float | np.ndarray:
    """Crank speed in rpm from rad/s (scalar or array)."""
    return omega_rad_s * 60.0 / (2.0 * math.pi)


def revolutions_per_time_rpm(angle_deg: float, time_s: float) -> float:
    """Crank speed as a test bed means it: the angle turned (deg) over the time it took (s), rpm.

    On uneven rotation (cranking, a coast-down, a stroke's torque pulses) this is below the
    mean of omega over angle samples, which weights the fast stretches more: over equal
    angle steps, revolutions per time is the harmonic mean of omega
    (:func:`speed_over_angle_rpm`).
    """
    return angle_deg / 6.0 / time_s


def speed_over_angle_rpm(omega_rad_s: np.ndarray, axis: int = -1) -> float | np.ndarray:
    """Revolutions per time, rpm, of a stretch sampled at equal crank-angle steps: the time it
    takes is the sum of ``step / omega``, so the speed is the harmonic mean of omega."""
    import numpy as np

    return rad_s_to_rpm(1.0 / np.mean(1.0 / np.asarray(omega_rad_s), axis=axis))


def wrap_local_deg(theta_deg: float | np.ndarray) -> np.ndarray:
    """Wrap an angle (deg) into the cylinder-local range [-360, 360)."""
    import numpy as np

    return np.mod(np.asarray(theta_deg) + 360.0, CYCLE_DEG) - 360.0


def cycle_of(theta_deg: float | np.ndarray, cylinder: int = 1,
             firing_tdc: Sequence[float] = FIRING_TDC_DEG) -> np.ndarray:
    """Cycle number of ``cylinder`` (1-based) whose 720 deg window holds ``theta_deg``."""
    import numpy as np

    shifted = np.asarray(theta_deg) - firing_tdc[cylinder - 1] + 360.0
    return np.floor(shifted / CYCLE_DEG).astype(np.int64)


def firing_tdc_deg(cycle: int | np.ndarray, cylinder: int,
                   firing_tdc: Sequence[float] = FIRING_TDC_DEG) -> float:
    """Crank angle (deg) of the firing TDC of ``cylinder`` (1-based) in ``cycle``."""
    return CYCLE_DEG * cycle + firing_tdc[cylinder - 1]


def cycle_start_deg(firing_tdc: Sequence[float] = FIRING_TDC_DEG) -> float:
    """Start of the analysis window of engine cycle 0, deg, for an engine with these firing TDCs.

    The firing TDC of cylinder 1 minus half the mean firing interval, ``720 / n / 2``, so
    that for evenly firing cylinders each window holds every firing TDC with the half
    interval on either side of it whole (the merged trace's owner windows).
    """
    return float(firing_tdc[0]) - 0.5 * CYCLE_DEG / len(firing_tdc)


def owner_window_deg(firing_tdc: Sequence[float] = FIRING_TDC_DEG) -> float:
    """Width of the window centred on each firing TDC that the cylinder owns in the merged trace, deg.

    The merged trace gives every angle to the cylinder whose firing TDC is nearest, so a window
    centred on a firing TDC stays in that cylinder's own pressure only up to half the firing interval
    on either side: the window is the smallest firing interval of the engine (cyclic, over 720 deg).
    ``720 / n`` for evenly firing cylinders; 270 for a V-twin firing at 0 and 270 deg (270 / 450),
    90 for a V6 at 90 / 150; 720 for one cylinder.
    """
    t = sorted(float(v) % CYCLE_DEG for v in firing_tdc)
    if len(t) < 2:
        return CYCLE_DEG
    return min(b - a for a, b in zip(t, t[1:] + [t[0] + CYCLE_DEG]))


def ns_from_s(time_s: float) -> int:
    """MCAP log_time (integer ns) from seconds since the start trigger."""
    return int(round(time_s * NS_PER_S))
