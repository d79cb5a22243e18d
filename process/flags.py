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

import numba
import numpy as np

from ..recording.blocks import CycleFlag
from .pegging import knot_departures_bar

if TYPE_CHECKING:
    from .cycle_store import CylinderCycle
    from .metrics import MetricsConfig

__all__ = ["cycle_flags", "compression_rise_bar", "flag_counts", "cov_problem", "saturation_warnings",
           "no_compression_warnings", "COV_ABSURD_PERCENT"]

#: A coefficient of variation above this, %, is not a test point's spread but a mix of
#: unlike cycles (or a mean near zero): printed as a warning, not as a result.
COV_ABSURD_PERCENT = 100.0

#: "No compression seen" (``PMAX_AT_PEGGING``): a cycle whose pressure, averaged over
#: +-RISE_HALF_WIDTH_DEG, rises from intake BDC to the top of its Pmax search window by no more than
#: MIN_COMPRESSION_RISE_BAR: a dead channel (a constant, its last bit toggling, noise about a level),
#: pegged at whatever level. See docs/processing-pressure.md, "A dead channel".
RISE_HALF_WIDTH_DEG = 5.0
MIN_COMPRESSION_RISE_BAR = 0.5
#: A cycle without compression whose raw samples lie at the ADC rail for at least this share of its
#: window is a channel stuck at the rail, not a peak clipped by it.
STUCK_FRACTION = 0.5


def cycle_flags(ccs: Sequence[CylinderCycle], config: MetricsConfig, tdc_known: bool,
                peg_drift_bar: float | None = None, departures_bar: np.ndarray | None = None) -> list[int]:
    """The :class:`CycleFlag` bits of every cylinder cycle (its fine trace, -360..360 deg local).

    ``PMAX_AT_PEGGING``: no compression seen: the highest sample of the Pmax search window is at
    or below the pressure at intake BDC (-180 deg), or not above 0 bar, or the pressure averaged over
    +-:data:`RISE_HALF_WIDTH_DEG` rises from intake BDC to the top of the window by no more than
    :data:`MIN_COMPRESSION_RISE_BAR` (:func:`compression_rise_bar`: a dead channel, whose highest sample
    stands a quantum or its noise above the BDC value). ``PMAX_AT_EDGE``: that sample is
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
            n_th = th.shape[0]
            h = _rise_points(th) if n_th > 1 else 0
            a, b = max(0, w0 - h), min(n_th, w1 + h)  # the window and the h points each side its means take in
            wide = np.array([cc.p_bar[a:b] for cc in group])
            seg = wide[:, w0 - a:w1 - a]
            j = np.where(np.isnan(seg), -np.inf, seg).argmax(axis=1)  # np.nanargmax
            j[~np.isfinite(seg).any(axis=1)] = -1
            top = seg[np.arange(len(group)), j]
            p_bdc = _interp_rows(-180.0, th, group)
            rise = compression_rise_bar(th, group, wide, a, w0, w1, enough=MIN_COMPRESSION_RISE_BAR)
            with np.errstate(invalid="ignore"):
                at_pegging = ((j < 0) | ~(top > np.maximum(p_bdc, 0.0))
                              | (rise <= MIN_COMPRESSION_RISE_BAR))
            out[k:m][at_pegging] |= int(CycleFlag.PMAX_AT_PEGGING)
            out[k:m][(j == 0) | (j == w1 - w0 - 1)] |= int(CycleFlag.PMAX_AT_EDGE)
        k = m
    return out.tolist()


def compression_rise_bar(th: np.ndarray, ccs: Sequence[CylinderCycle], wide: np.ndarray, a: int, w0: int,
                         w1: int, *, enough: float = math.inf) -> np.ndarray:
    """How far each cycle of ``ccs`` (on the fine grid ``th``, local deg) rises from intake BDC to the top
    of its Pmax search window ``th[w0:w1]``, bar, as means over ``2 h + 1`` points, ``h =
    round(RISE_HALF_WIDTH_DEG / step)`` (so that a channel's noise and its last bit average out): the
    highest mean centred on a point of the window minus the mean centred on the first point at or after
    -180 deg. ``wide``: the cycles' points ``a ..`` (the window and the ``h`` points each side, where the
    grid has them). A mean that takes in a non-finite point is left out (none left, or the one at intake
    BDC: NaN, and the rule does not flag). One pass of a running sum per cycle (:func:`_rise_rows`; a
    plain-NumPy reference in ``tests/process/test_cycle_batches.py``), which stops at the first mean more
    than ``enough`` above intake BDC: the rise is then that mean's, at least ``enough`` (all the rule asks:
    a compressing cylinder passes within the first degrees of the window)."""
    n, m = len(ccs), th.shape[0]
    rise = np.full(n, np.nan)
    if m < 2 or n == 0:
        return rise
    h = _rise_points(th)
    lo, hi = max(w0, h), min(w1, m - h)
    k = int(np.searchsorted(th, -180.0 - 1e-9, "left"))
    if hi <= lo or not h <= k < m - h:
        return rise
    bdc = np.array([cc.p_bar[k - h:k + h + 1] for cc in ccs])
    _rise_rows(np.ascontiguousarray(wide, dtype=np.float64), lo - a, hi - a, bdc, h, float(enough), rise)
    return rise


def _rise_points(th: np.ndarray) -> int:
    """``h`` of :func:`compression_rise_bar`: the points of the grid ``th`` (two or more) each side of a mean."""
    return max(1, int(round(RISE_HALF_WIDTH_DEG / float(th[1] - th[0]))))


@numba.njit(cache=True, nogil=True)
def _rise_rows(win: np.ndarray, lo: int, hi: int, bdc: np.ndarray, h: int, enough: float,
               rise: np.ndarray) -> None:  # pragma: no cover
    """:func:`compression_rise_bar` of every row into ``rise``: the top of the means over ``win[r, i - h:i +
    h + 1]`` at every ``i`` of ``lo .. hi - 1`` (a running sum) less the mean of ``bdc[r]`` (``2 h + 1``
    points); a row's scan stops at the first mean more than ``enough`` above that."""
    width = 2 * h + 1
    for r in range(win.shape[0]):
        s = 0.0
        finite = True
        for j in range(width):
            v = bdc[r, j]
            if math.isfinite(v):
                s += v
            else:
                finite = False
        b = s / width if finite else math.nan
        s = 0.0
        bad = 0
        for j in range(lo - h, lo + h + 1):
            v = win[r, j]
            if math.isfinite(v):
                s += v
            else:
                bad += 1
        top = -math.inf
        seen = False
        for i in range(lo, hi):
            if i > lo:
                v_in, v_out = win[r, i + h], win[r, i - h - 1]
                if math.isfinite(v_in):
                    s += v_in
                else:
                    bad += 1
                if math.isfinite(v_out):
                    s -= v_out
                else:
                    bad -= 1
            if bad == 0:
                mean = s / width
                if mean > top:
                    top = mean
                seen = True
                if top - b > enough:
                    break
        rise[r] = top - b if seen else math.nan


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


def _stuck(flag: int, frac: float) -> bool:
    """A cycle that saw no compression and read the ADC rail over most of its window: a channel
    stuck at the rail (said by :func:`no_compression_warnings`, not as a clipped peak)."""
    return bool(flag & CycleFlag.PMAX_AT_PEGGING) and frac >= STUCK_FRACTION


def saturation_warnings(flags: Sequence[int], clipped: Sequence[tuple[int, float, float]]) -> list[str]:
    """One warning per cylinder with ``SATURATED`` cycles: how many, the pressure they were
    clipped at (the median of their highest samples: the rail or the flat top, pegged) and
    their mean share of clipped samples. ``clipped``: (cylinder, saturation fraction, highest
    sample bar) of every cycle, in the order of ``flags``. A cycle stuck at the rail (no
    compression seen, at least :data:`STUCK_FRACTION` of its samples there) is left to
    :func:`no_compression_warnings`."""
    per: dict[int, list[tuple[float, float]]] = {}
    total: dict[int, int] = {}
    for fl, (cyl, frac, top) in zip(flags, clipped):
        total[cyl] = total.get(cyl, 0) + 1
        if fl & CycleFlag.SATURATED and not _stuck(fl, frac):
            per.setdefault(cyl, []).append((frac, top))
    out = []
    for cyl in sorted(per):
        fr, top = np.array(per[cyl]).T
        at = f"at {np.nanmedian(top):.1f} bar" if np.isfinite(top).any() else "at the ADC rail"
        out.append(f"{len(fr)} of {total[cyl]} cycles of cylinder {cyl} clipped {at} (the ADC rail or a flat top; "
                   f"{100 * fr.mean():.1f} % of their samples): excluded from the statistics; lower the amplifier's "
                   "gain or widen the ADC range")
    return out


def no_compression_warnings(flags: Sequence[int], clipped: Sequence[tuple[int, float, float]],
                            pmax_bar: Sequence[float]) -> list[str]:
    """One warning per cylinder with ``PMAX_AT_PEGGING`` cycles (no compression seen): how many, their
    median Pmax, whether the channel read the ADC rail, and what to check. ``clipped``: (cylinder,
    saturation fraction, highest sample bar) of every cycle, ``pmax_bar`` its Pmax, both in the order of
    ``flags``. On some cylinders and not on others it is the channel (a dead channel: a cable, the charge
    amplifier, the gain; the TDC is the engine's); on every indicated cylinder (more than one) one warning
    names the TDC offset and the pegging first."""
    per: dict[int, list[int]] = {}
    total: dict[int, int] = {}
    for k, (fl, (cyl, _, _)) in enumerate(zip(flags, clipped)):
        total[cyl] = total.get(cyl, 0) + 1
        if fl & CycleFlag.PMAX_AT_PEGGING:
            per.setdefault(cyl, []).append(k)
    every = len(per) == len(total)
    if every and len(total) > 1:  # one cause for all: the TDC offset or the pegging, more likely than every channel
        n, n_all = sum(len(v) for v in per.values()), sum(total.values())
        return [f"{n} of {n_all} cycles of every cylinder ({', '.join(f'p_cyl{c}' for c in sorted(per))}) show no "
                f"compression (not {MIN_COMPRESSION_RISE_BAR:g} bar above intake BDC): check the TDC offset "
                "(tdc_offset_deg, `crankpress tdc`) and the pegging first, then each channel's cable, charge "
                "amplifier and gain; excluded from the statistics"]
    out = []
    for cyl in sorted(per):
        ks = per[cyl]
        p = np.array([pmax_bar[k] for k in ks], dtype=np.float64)
        level = f"Pmax {np.nanmedian(p):.2f} bar" if np.isfinite(p).any() else "no Pmax"
        stuck = sum(_stuck(flags[k], clipped[k][1]) for k in ks)
        rail = f"; {'all' if stuck == len(ks) else stuck} of them stuck at the ADC rail" if stuck else ""
        check = ("a dead channel? check its cable and connector, that its charge amplifier is in operate (not "
                 "reset), its gain and the ADC input it is wired to")
        out.append(f"{len(ks)} of {total[cyl]} cycles of cylinder {cyl} (channel p_cyl{cyl}) show no compression "
                   f"({level}, not {MIN_COMPRESSION_RISE_BAR:g} bar above intake BDC{rail}): {check}; excluded from "
                   "the statistics")
    return out
