"""Per-cycle flags: figures of a :class:`~crankpress.recording.blocks.CycleMetrics` that cannot be right.

:func:`cycle_flags` sets the :class:`~crankpress.recording.blocks.CycleFlag` bits of every
cylinder cycle from its pegged trace (not from the refined figures, so the rule does not
depend on how Pmax is refined); :func:`summary_warnings` turns counts of flagged cycles and
per-test-point statistics into the warnings a summary prints instead of a plain figure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..recording.blocks import CycleFlag
from .pegging import knot_departures_bar

if TYPE_CHECKING:
    from .cycle_store import CylinderCycle
    from .metrics import MetricsConfig

__all__ = ["cycle_flags", "flag_counts", "cov_problem", "saturation_warnings", "COV_ABSURD_PERCENT"]

#: A coefficient of variation above this, %, is not a test point's spread but a mix of
#: unlike cycles (or a mean near zero): printed as a warning, not as a result.
COV_ABSURD_PERCENT = 100.0


def cycle_flags(ccs: Sequence[CylinderCycle], config: MetricsConfig, tdc_known: bool,
                peg_drift_bar: float | None = None, departures_bar: np.ndarray | None = None) -> list[int]:
    """The :class:`CycleFlag` bits of every cylinder cycle (its fine trace, -360..360 deg local).

    ``PMAX_AT_PEGGING``: the highest sample of the Pmax search window is at or below the
    pressure at intake BDC (-180 deg), or not above 0 bar. ``PMAX_AT_EDGE``: that sample is
    the first or the last of the window. ``TDC_UNKNOWN``: ``tdc_known`` is False.
    ``PEGGING_DRIFT``: the cycle's knot departs from the line through its neighbours' by more
    than ``peg_drift_bar`` (:func:`~crankpress.process.pegging.knot_departure_bar`, or the cycles'
    ``departures_bar`` when given; None: not checked). Cycles that share their grid (a run of one
    cylinder's cycles) are taken together.
    """
    lo, hi = config.pmax_search_deg
    out = np.full(len(ccs), 0 if tdc_known else int(CycleFlag.TDC_UNKNOWN), dtype=np.int64)
    if not ccs:
        return []
    if peg_drift_bar is not None:
        dep = departures_bar if departures_bar is not None else knot_departures_bar(
            np.array([cc.offset_bar for cc in ccs]))
        out[np.abs(dep) > peg_drift_bar] |= int(CycleFlag.PEGGING_DRIFT)
    k = 0
    while k < len(ccs):
        th = ccs[k].theta_local_deg
        m = k + 1
        while m < len(ccs) and ccs[m].theta_local_deg is th:
            m += 1
        # the window's points (th ascending: those of th >= lo - 1e-9 and th <= hi + 1e-9)
        w0, w1 = int(np.searchsorted(th, lo - 1e-9, "left")), int(np.searchsorted(th, hi + 1e-9, "right"))
        if w1 > w0:
            group = ccs[k:m]
            seg = np.array([cc.p_bar[w0:w1] for cc in group])
            j = np.where(np.isnan(seg), -np.inf, seg).argmax(axis=1)  # np.nanargmax
            j[~np.isfinite(seg).any(axis=1)] = -1
            top = seg[np.arange(len(group)), j]
            p_bdc = _interp_rows(-180.0, th, group)
            with np.errstate(invalid="ignore"):
                at_pegging = (j < 0) | ~(top > np.maximum(p_bdc, 0.0))
            out[k:m][at_pegging] |= int(CycleFlag.PMAX_AT_PEGGING)
            out[k:m][(j == 0) | (j == w1 - w0 - 1)] |= int(CycleFlag.PMAX_AT_EDGE)
        k = m
    return out.tolist()


def _interp_rows(x: float, xp: np.ndarray, ccs: Sequence[CylinderCycle]) -> np.ndarray:
    """``np.interp(x, xp, cc.p_bar)`` of every cycle, by NumPy's own arithmetic (to the bit)."""
    n = xp.shape[0]
    if n < 2 or not xp[0] <= x < xp[-1]:
        return np.array([np.interp(x, xp, cc.p_bar) for cc in ccs])
    j = int(np.searchsorted(xp, x, side="right")) - 1
    f = np.array([cc.p_bar[j:j + 2] for cc in ccs])
    if x == xp[j]:
        return f[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (f[:, 1] - f[:, 0]) / (xp[j + 1] - xp[j])
        res = slope * (x - xp[j]) + f[:, 0]
        nan = np.isnan(res)
        if nan.any():  # NumPy tries the other end, then a flat pair
            res[nan] = slope[nan] * (x - xp[j + 1]) + f[nan, 1]
            flat = np.isnan(res) & (f[:, 0] == f[:, 1])
            res[flat] = f[flat, 0]
    return res


def flag_counts(flags: Sequence[int]) -> dict[CycleFlag, int]:
    """How many cycles carry each flag (only the flags that occur)."""
    counts = {f: sum(1 for v in flags if v & f) for f in CycleFlag}
    return {f: n for f, n in counts.items() if n}


def cov_problem(values: Sequence[float]) -> str | None:
    """Why the COV of ``values`` cannot be a test point's spread (fewer than two values, a mean at
    or below 0, or a COV above :data:`COV_ABSURD_PERCENT`), else None."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if not v.size:
        return "no finite value"
    if v.size < 2:
        return "one cycle has no spread"
    mean = float(v.mean())
    if not mean > 0.0:
        return f"mean {mean:.3g} at or below 0"
    cov = 100.0 * float(v.std()) / mean
    if not (math.isfinite(cov) and cov <= COV_ABSURD_PERCENT):
        return f"COV {cov:.0f} % above {COV_ABSURD_PERCENT:g} %"
    return None


def saturation_warnings(flags: Sequence[int], clipped: Sequence[tuple[int, float, float]]) -> list[str]:
    """One warning per cylinder with ``SATURATED`` cycles: how many, the pressure they were
    clipped at (the median of their highest samples: the rail or the flat top, pegged) and
    their mean share of clipped samples. ``clipped``: (cylinder, saturation fraction, highest
    sample bar) of every cycle, in the order of ``flags``."""
    per: dict[int, list[tuple[float, float]]] = {}
    total: dict[int, int] = {}
    for fl, (cyl, frac, top) in zip(flags, clipped):
        total[cyl] = total.get(cyl, 0) + 1
        if fl & CycleFlag.SATURATED:
            per.setdefault(cyl, []).append((frac, top))
    out = []
    for cyl in sorted(per):
        fr, top = np.array(per[cyl]).T
        at = f"at {np.nanmedian(top):.1f} bar" if np.isfinite(top).any() else "at the ADC rail"
        out.append(f"{len(fr)} of {total[cyl]} cycles of cylinder {cyl} clipped {at} (the ADC rail or a flat top; "
                   f"{100 * fr.mean():.1f} % of their samples): excluded from the statistics; lower the amplifier's "
                   "gain or widen the ADC range")
    return out
