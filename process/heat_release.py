"""Single-zone apparent heat release and mass-fraction-burned angles.

First law for a closed single zone with a polytropic exponent ``n`` standing in for the
ratio of specific heats (wall heat loss folded in, hence *apparent*)::

    dQ = n / (n - 1) p dV + 1 / (n - 1) V dp

integrated with the trapezoidal rule (midpoint p and V of each step) over a window from
before the start of combustion to before exhaust valve opening. The mass fraction burned
is ``Q(theta) / Q(end)``; MFBx is the angle where it first reaches x (linear in each
step). With the exact polytropic exponent of the compression/expansion, the apparent heat
release equals the released heat (this is how the simulator builds its closed phase).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..conventions import PA_PER_BAR
from ..engine import EngineGeometry

__all__ = ["apparent_heat_release_j", "mfb_angles_deg"]


def apparent_heat_release_j(theta_local_deg: ArrayLike, p_bar: ArrayLike, geometry: EngineGeometry,
                            polytropic_n: float = 1.30) -> np.ndarray:
    """Cumulative apparent heat release from the first angle, J.

    Parameters
    ----------
    theta_local_deg : ndarray (n,)
        Cylinder-local crank angle, deg, increasing.
    p_bar : ndarray (n,)
        Absolute cylinder pressure, bar.
    geometry : EngineGeometry
    polytropic_n : float
        Polytropic exponent (> 1).

    Returns
    -------
    ndarray (n,)
        ``Q[0] = 0``, J.
    """
    if not polytropic_n > 1.0:
        raise ValueError(f"polytropic_n must be > 1, got {polytropic_n}")
    th = np.asarray(theta_local_deg, dtype=np.float64)
    p = np.asarray(p_bar, dtype=np.float64) * PA_PER_BAR
    v = geometry.cylinder_volume_m3(th)
    pm, vm = 0.5 * (p[1:] + p[:-1]), 0.5 * (v[1:] + v[:-1])
    dq = (polytropic_n * pm * np.diff(v) + vm * np.diff(p)) / (polytropic_n - 1.0)
    return np.concatenate(([0.0], np.cumsum(dq)))


def mfb_angles_deg(theta_local_deg: ArrayLike, q_j: ArrayLike,
                   fractions: Sequence[float] = (0.1, 0.5, 0.9)) -> np.ndarray:
    """Angles (deg) where ``q / q[-1]`` first reaches each fraction (NaN if never)."""
    th = np.asarray(theta_local_deg, dtype=np.float64)
    x = np.asarray(q_j, dtype=np.float64)
    total = x[-1]
    out = np.full(len(fractions), np.nan)
    if not total > 0:
        return out
    x = x / total
    for j, f in enumerate(fractions):
        i = int(np.argmax(x >= f))
        if x[i] < f or i == 0:
            continue
        out[j] = th[i - 1] + (f - x[i - 1]) / (x[i] - x[i - 1]) * (th[i] - th[i - 1])
    return out
