"""Pegging of the cycles stage (docs/method.md 4, step 2; docs/processing-pressure.md).

One *knot* (offset, bar) per indicated cylinder ``c`` and cycle ``k``, by the method of
:attr:`CyclesConfig.pegging_method <crankpress.process.cycle_store.CyclesConfig>`:

* ``"manifold"`` (two-BDC): at intake BDC (local -180 deg) the cylinder holds the
  manifold pressure; knot = ``mean(p_man) - mean(p_c)`` over ``+-peg_half_width_deg``;
* ``"fixed"``: the same with the manifold replaced by ``intake_bdc_bar``;
* ``"absolute"``, ``"none"``: no offset (knot 0): an absolute sensor, or a trace pegged
  before it was recorded, is kept as it is;
* ``"polytropic"``: the offset ``dp`` of the least-squares fit ``p_c + dp = C V^-n`` over
  the compression window ``polytropic_window_deg`` (``n`` fixed or fitted), knot at the
  window's middle;
* ``"two_point"``: the classic two-point polytropic method at the two ends ``theta1,
  theta2`` of that window, each the mean over ``+-peg_half_width_deg``: ``dp = (p2 - p1 r) /
  (r - 1)``, ``r = mean(V^-n at theta2) / mean(V^-n at theta1)`` (= ``(V1/V2)^n`` for points),
  ``n = polytropic_n``, knot at the window's middle;
* ``"exhaust"``: over the exhaust stroke ``exhaust_window_deg`` (local +240..+300 deg, after
  blow-down and before the valve overlap) the cylinder holds the exhaust back pressure;
  knot = ``mean(p_exh) - mean(p_c)`` there (the recorded exhaust pressure, when the
  traces carry it as their last column), else ``exhaust_bar - mean(p_c)``, at the window's
  middle (+270 deg).

The drift check (:func:`knot_departure_bar`): a cycle's knot minus the line through the
knots of the cycles before and after it.

The offset at any angle is the linear interpolation between the two knots around it,
so consecutive cycles share their knot and the pegged trace has no step; a linear
charge-amplifier drift is removed exactly. :func:`peg_batch` pegs many windows of one
cylinder in one kernel call. Pressure columns are indexed ``c`` (0-based) and belong to
engine cylinder ``state.cylinders[c]`` (1-based).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numba
import numpy as np

from ..conventions import CYCLE_DEG
from ..engine import EngineGeometry
from .cycle_store import GridBuffer, _column_mean

if TYPE_CHECKING:
    from .cycle_store import CyclesState


@numba.njit(cache=True, nogil=True)
def _first_at_or_above(x, i_abs, step, n, strict):
    """Smallest j in [0, n] with ``(i_abs + j) * step >= x`` (``> x`` if ``strict``)."""
    j = int(math.ceil(x / step)) - i_abs
    j = min(max(j, 0), n)
    while j > 0 and ((i_abs + j - 1) * step > x if strict else (i_abs + j - 1) * step >= x):
        j -= 1
    while j < n and ((i_abs + j) * step <= x if strict else (i_abs + j) * step < x):
        j += 1
    return j


@numba.njit(cache=True, nogil=True)
def _peg_segment(v, p_out, index_f, lo, hi, i_abs_f, step, slope, x0, f0):
    """``p_out[j] = v[j] + (slope * ((i_abs + j) * step - x0) + f0)`` for ``lo <= j < hi``;
    returns whether any of those ``v[j]`` is NaN.

    Unsigned indices and the float index table ``index_f[j] = j`` keep the loop free of
    negative-index wraparound and int-to-float conversions, so LLVM vectorises it; the
    arithmetic is the same (integers below 2**53 are exact in float64).
    """
    hole = False
    for j in range(np.uint64(lo), np.uint64(hi)):
        x = v[j]
        hole |= x != x
        p_out[j] = x + (slope * ((i_abs_f + index_f[j]) * step - x0) + f0)
    return hole


@numba.njit(cache=True, nogil=True)
def _peg_into(values, r0, n, i_abs, step, xp, fp, p_out, index_f):
    """Pegged window: ``p_out[j] = values[r0 + j] + interp(theta_j, xp, fp)`` at
    ``theta_j = (i_abs + j) * step`` (``np.interp`` arithmetic, ``xp`` ascending);
    ``index_f`` is ``arange(>= n)`` as float64.

    Returns the first ``j`` whose sample is NaN (a hole), or -1 when the window is
    complete (a NaN knot value is not a hole: the caller reports it).
    """
    m = xp.shape[0]
    v = values[r0:r0 + n]
    i_abs_f = float(i_abs)
    # piecewise: x <= xp[0] -> fp[0]; xp[k] <= x < xp[k+1] -> line k; x >= xp[-1] -> fp[-1]
    ja = _first_at_or_above(xp[0], i_abs, step, n, True)
    hole = _peg_segment(v, p_out, index_f, 0, ja, i_abs_f, step, 0.0, 0.0, fp[0])
    lo = ja
    for k in range(m - 1):
        hi = max(lo, _first_at_or_above(xp[k + 1], i_abs, step, n, False))
        slope = (fp[k + 1] - fp[k]) / (xp[k + 1] - xp[k])
        hole |= _peg_segment(v, p_out, index_f, lo, hi, i_abs_f, step, slope, xp[k], fp[k])
        lo = hi
    hole |= _peg_segment(v, p_out, index_f, lo, n, i_abs_f, step, 0.0, 0.0, fp[m - 1])
    if hole:  # where (rare)
        for j in range(n):
            if v[j] != v[j]:
                return j
    return -1


@numba.njit(cache=True, nogil=True)
def _peg_kernel(values, r0, n, i_abs, step, xp, fp, theta_out, p_out, theta_sub=0.0):
    """:func:`_peg_into`, and ``theta_out[j] = theta_j - theta_sub`` (e.g. local angles)."""
    for j in range(n):
        theta_out[j] = (i_abs + j) * step - theta_sub
    return _peg_into(values, r0, n, i_abs, step, xp, fp, p_out, np.arange(n) * 1.0)


@numba.njit(cache=True, nogil=True)
def _peg_windows(values, a_deg, step, shift, buf_first, buf_end, store_first, n, xp, fp, kidx, nkn,
                 out, bad, ia_out):
    """:func:`_peg_into` over many windows of one channel. Window ``w`` starts at the
    convention angle ``a_deg[w]``, i.e. at grid index ``ia = round(a_deg[w] / step) - shift``
    of the trigger frame (``ia_out[w]``); it is skipped (``bad[w] = -2``) unless rows
    ``ia .. ia + n - 1`` lie in ``[buf_first, buf_end)``, else pegged with the knots
    ``xp/fp[kidx[w]:kidx[w] + nkn]`` into ``out[w]`` and ``bad[w]`` gets :func:`_peg_into`'s
    result."""
    index_f = np.arange(n) * 1.0
    for w in range(a_deg.shape[0]):
        ia = int(np.rint(a_deg[w] / step)) - shift  # rint: half to even, as Python's round
        ia_out[w] = ia
        if ia < buf_first or ia + n > buf_end:
            bad[w] = -2
            continue
        k = kidx[w]
        bad[w] = _peg_into(values, ia - store_first, n, ia + shift, step, xp[k:k + nkn], fp[k:k + nkn],
                           out[w], index_f)


def knot_local_deg(state: CyclesState) -> float:
    """Local angle (deg) at which each cylinder cycle's offset is measured: intake BDC
    (-180) for manifold and fixed pegging, the middle of the compression window for the
    polytropic fit and the two-point method, the middle of the exhaust window (+270) for
    exhaust pegging."""
    if state.pegging in ("polytropic", "two_point"):
        a, b = state.config.polytropic_window_deg
        return 0.5 * (a + b)
    if state.pegging == "exhaust":
        a, b = state.config.exhaust_window_deg
        return 0.5 * (a + b)
    return -180.0


def knot_reach_deg(state: CyclesState) -> float:
    """How far (deg) a knot's data reach past its angle."""
    if state.pegging in ("polytropic", "two_point"):
        a, b = state.config.polytropic_window_deg
        return 0.5 * (b - a) + (state.config.peg_half_width_deg if state.pegging == "two_point" else 0.0)
    if state.pegging == "exhaust":
        a, b = state.config.exhaust_window_deg
        return 0.5 * (b - a)
    return state.config.peg_half_width_deg


def knot_departure_bar(offset_bar: np.ndarray) -> float:
    """Drift check of one cylinder cycle: its knot minus the mean of the knots of the cycles
    before and after it (``offset_bar`` of :class:`~.cycle_store.CylinderCycle`), bar.

    Knots are 720 deg apart, so the mean is the linear trend through the neighbours: 0 for
    a constant or linearly drifting offset; a step of the offset between two knots gives
    ``-+step / 2`` to the cycles on either side, a thermal shock that reaches one knot more
    than its neighbours' its difference.
    """
    return float(knot_departures_bar(np.asarray(offset_bar)[None])[0])


def knot_departures_bar(offsets_bar: np.ndarray) -> np.ndarray:
    """:func:`knot_departure_bar` of many cylinder cycles: ``offsets_bar`` (n, 3), one ``offset_bar`` a row."""
    o = np.asarray(offsets_bar, dtype=np.float64)
    return o[:, 1] - 0.5 * (o[:, 0] + o[:, 2])


def knot_deg(state: CyclesState, c: int, k: int) -> float:
    """Convention angle of the knot of pressure column ``c`` (0-based) in cycle ``k``."""
    return CYCLE_DEG * k + state.tdc_deg[c] + knot_local_deg(state)


@numba.njit(cache=True, nogil=True)
def _knot_means(man, cyl, b_deg, half_deg, step, buf_first, buf_end, store_first, out):
    """``out[i] = mean(man) - mean(cyl)`` over the grid points within ``half_deg`` of the
    trigger-frame angle ``b_deg[i]`` (:func:`_column_mean` arithmetic); NaN if the window is
    not inside ``[buf_first, buf_end)`` or holds a NaN."""
    for i in range(b_deg.shape[0]):
        ia = int(np.rint((b_deg[i] - half_deg) / step))
        ib = int(np.rint((b_deg[i] + half_deg) / step)) + 1
        if ia < buf_first or ib > buf_end:  # both means over the same window
            out[i] = np.nan
            continue
        mm = _column_mean(man, ia - store_first, ib - store_first)
        mc = _column_mean(cyl, ia - store_first, ib - store_first)
        out[i] = mm - mc


@numba.njit(cache=True, nogil=True)
def _knot_fixed(cyl, b_deg, half_deg, step, buf_first, buf_end, store_first, p_bdc_bar, out):
    """:func:`_knot_means` with the manifold mean replaced by the fixed ``p_bdc_bar``."""
    for i in range(b_deg.shape[0]):
        ia = int(np.rint((b_deg[i] - half_deg) / step))
        ib = int(np.rint((b_deg[i] + half_deg) / step)) + 1
        if ia < buf_first or ib > buf_end:
            out[i] = np.nan
            continue
        out[i] = p_bdc_bar - _column_mean(cyl, ia - store_first, ib - store_first)


@numba.njit(cache=True, nogil=True)
def _polytropic_fit(p, x):
    """Least squares ``p + dp = C x``: returns ``(dp, sum of squared residuals)``."""
    m = p.shape[0]
    xm = 0.0
    pm = 0.0
    for j in range(m):
        xm += x[j]
        pm += p[j]
    xm /= m
    pm /= m
    sxx = 0.0
    sxp = 0.0
    spp = 0.0
    for j in range(m):
        dx = x[j] - xm
        dy = p[j] - pm
        sxx += dx * dx
        sxp += dx * dy
        spp += dy * dy
    c = sxp / sxx
    return c * xm - pm, spp - c * sxp


@numba.njit(cache=True, nogil=True)
def _power_into(v_rel, n, x):
    for j in range(x.shape[0]):
        x[j] = v_rel[j] ** -n


#: Search range of a fitted polytropic exponent, and the golden-section steps (1e-10 wide at the end).
N_FIT_RANGE = (1.05, 1.6)
_GOLDEN_STEPS = 50


@numba.njit(cache=True, nogil=True)
def _knot_polytropic(cyl, ia, m, buf_first, buf_end, store_first, v_rel, n_fixed, n_lo, n_hi, out, n_out):
    """Offset ``dp`` of each compression window by the polytropic fit ``p + dp = C V^-n``.

    Window ``i`` is rows ``ia[i] .. ia[i] + m - 1`` of the trigger-frame grid; ``v_rel[i]``
    (m,) the cylinder volume over the clearance volume at those rows. ``n_fixed > 0``: that
    exponent; otherwise ``n`` minimises the residual over ``[n_lo, n_hi]`` (golden section).
    ``out[i]`` NaN (and ``n_out[i]`` NaN) when the window is not inside ``[buf_first,
    buf_end)`` or holds a NaN.
    """
    x = np.empty(m)
    g = 0.6180339887498949
    for i in range(ia.shape[0]):
        a = ia[i]
        if a < buf_first or a + m > buf_end:
            out[i] = np.nan
            n_out[i] = np.nan
            continue
        p = cyl[a - store_first:a - store_first + m]
        hole = False
        for j in range(m):
            if p[j] != p[j]:
                hole = True
                break
        if hole:
            out[i] = np.nan
            n_out[i] = np.nan
            continue
        v = v_rel[i]
        if n_fixed > 0.0:
            n = n_fixed
        else:
            lo, hi = n_lo, n_hi
            c1, c2 = hi - g * (hi - lo), lo + g * (hi - lo)
            _power_into(v, c1, x)
            f1 = _polytropic_fit(p, x)[1]
            _power_into(v, c2, x)
            f2 = _polytropic_fit(p, x)[1]
            for _ in range(_GOLDEN_STEPS):
                if f1 < f2:
                    hi, c2, f2 = c2, c1, f1
                    c1 = hi - g * (hi - lo)
                    _power_into(v, c1, x)
                    f1 = _polytropic_fit(p, x)[1]
                else:
                    lo, c1, f1 = c1, c2, f2
                    c2 = lo + g * (hi - lo)
                    _power_into(v, c2, x)
                    f2 = _polytropic_fit(p, x)[1]
            n = 0.5 * (lo + hi)
        _power_into(v, n, x)
        out[i] = _polytropic_fit(p, x)[0]
        n_out[i] = n


def _polytropic_knots(state: CyclesState, c: int, ks: Sequence[int]) -> tuple:
    """Offsets and exponents of the compression windows of column ``c`` in cycles ``ks``."""
    cfg, buf = state.config, state.fine
    s = buf.step_deg
    a_loc, b_loc = cfg.polytropic_window_deg
    tdc = np.array([CYCLE_DEG * k + state.tdc_deg[c] for k in ks])
    ia = np.rint((tdc + a_loc - state.phase_deg) / s).astype(np.int64)
    m = int(round((b_loc - a_loc) / s)) + 1
    local = (ia[:, None] + np.arange(m)[None, :]) * s + state.phase_deg - tdc[:, None]
    geo = cfg.geometry if cfg.geometry is not None else EngineGeometry()
    v_rel = geo.cylinder_volume_m3(local) / geo.clearance_volume_m3
    vals, n_out = np.empty(len(ks)), np.empty(len(ks))
    n_fixed = cfg.polytropic_n if cfg.polytropic_n is not None else 0.0
    _knot_polytropic(buf.store[c], ia, m, buf.first, buf.first + buf.length, buf.store_first, v_rel, n_fixed,
                     N_FIT_RANGE[0], N_FIT_RANGE[1], vals, n_out)
    return vals, n_out


@numba.njit(cache=True, nogil=True)
def _knot_two_point(cyl, ia1, ia2, m, buf_first, buf_end, store_first, x1, x2, out):
    """Two-point polytropic offsets: ``p_i`` the mean of rows ``ia_i .. ia_i + m - 1``
    (:func:`_column_mean`), ``x_i`` the mean of ``V^-n`` there; ``p_i + dp = C x_i`` at both
    points gives ``out = (p2 x1 - p1 x2) / (x2 - x1)``. NaN where a window is not inside
    ``[buf_first, buf_end)`` or holds a NaN."""
    for i in range(ia1.shape[0]):
        a, b = ia1[i], ia2[i]
        if a < buf_first or b < buf_first or a + m > buf_end or b + m > buf_end:
            out[i] = np.nan
            continue
        p1 = _column_mean(cyl, a - store_first, a - store_first + m)
        p2 = _column_mean(cyl, b - store_first, b - store_first + m)
        out[i] = (p2 * x1[i] - p1 * x2[i]) / (x2[i] - x1[i])


def _two_point_knots(state: CyclesState, c: int, ks: Sequence[int]) -> np.ndarray:
    """Two-point offsets of column ``c`` in cycles ``ks`` (the ends of the compression window)."""
    cfg, buf = state.config, state.fine
    s, h = buf.step_deg, cfg.peg_half_width_deg
    tdc = np.array([CYCLE_DEG * k + state.tdc_deg[c] for k in ks])
    m = int(round(2.0 * h / s)) + 1
    geo = cfg.geometry if cfg.geometry is not None else EngineGeometry()
    n = float(cfg.polytropic_n) if cfg.polytropic_n is not None else 0.0  # CyclesConfig refuses None
    ia, x = [], []
    for theta in cfg.polytropic_window_deg:
        i = np.rint((tdc + theta - h - state.phase_deg) / s).astype(np.int64)
        local = (i[:, None] + np.arange(m)[None, :]) * s + state.phase_deg - tdc[:, None]
        ia.append(i)
        x.append(np.mean((geo.cylinder_volume_m3(local) / geo.clearance_volume_m3) ** -n, axis=1))
    vals = np.empty(len(ks))
    _knot_two_point(buf.store[c], ia[0], ia[1], m, buf.first, buf.first + buf.length, buf.store_first,
                    x[0], x[1], vals)
    return vals


def _knots_into(state: CyclesState, knots: dict, c: int, ks: Sequence[int]) -> None:
    """Compute the knots (c, k) for ``ks`` (one kernel call) and cache them in ``knots``."""
    buf, cfg = state.fine, state.config
    b = np.array([knot_deg(state, c, k) for k in ks]) - state.phase_deg  # trigger frame
    vals = np.empty(len(ks))
    where = "intake BDC"
    if state.pegging == "manifold":
        _knot_means(buf.store[state.n_cylinders], buf.store[c], b, cfg.peg_half_width_deg, buf.step_deg,
                    buf.first, buf.first + buf.length, buf.store_first, vals)
    elif state.pegging in ("absolute", "none"):
        vals = np.zeros(len(ks))
    elif state.pegging == "fixed":
        _knot_fixed(buf.store[c], b, cfg.peg_half_width_deg, buf.step_deg, buf.first, buf.first + buf.length,
                    buf.store_first, float(cfg.intake_bdc_bar), vals)
    elif state.pegging == "exhaust":
        a, b_ex = cfg.exhaust_window_deg
        if cfg.exhaust_from_channel:  # the recorded exhaust pressure, the last column
            _knot_means(buf.store[state.n_cylinders], buf.store[c], b, 0.5 * (b_ex - a), buf.step_deg,
                        buf.first, buf.first + buf.length, buf.store_first, vals)
        else:
            assert cfg.exhaust_bar is not None  # CyclesConfig refuses exhaust pegging without it
            _knot_fixed(buf.store[c], b, 0.5 * (b_ex - a), buf.step_deg, buf.first, buf.first + buf.length,
                        buf.store_first, float(cfg.exhaust_bar), vals)
        where = "the exhaust stroke"
    elif state.pegging == "two_point":
        vals = _two_point_knots(state, c, ks)
        where = "the compression window"
    else:
        vals = _polytropic_knots(state, c, ks)[0]
        where = "the compression window"
    cyl = state.cylinders[c]
    for k, bk, v in zip(ks, b.tolist(), vals.tolist()):
        knots[(c, k)] = (v if v == v else
                         f"{where} of cylinder {cyl} at {bk + state.phase_deg:.1f} deg is not covered")


def knot_range(state: CyclesState, knots: dict, c: int, k_lo: int,
               k_hi: int) -> tuple[np.ndarray, np.ndarray, list]:
    """Knots ``k_lo .. k_hi`` of column ``c``: angles ``xp`` (convention frame), offsets
    ``fp`` (NaN where not covered) and the values or reason strings."""
    missing = [k for k in range(k_lo, k_hi + 1) if (c, k) not in knots]
    if missing:
        _knots_into(state, knots, c, missing)
    vals = [knots[(c, k)] for k in range(k_lo, k_hi + 1)]
    fp = np.array([np.nan if v.__class__ is str else v for v in vals])
    xp = CYCLE_DEG * np.arange(k_lo, k_hi + 1) + (state.tdc_deg[c] + knot_local_deg(state))  # = knot_deg
    if np.isnan(fp).any():
        _hold_at_record_ends(state, xp, fp)
    return xp, fp, vals


def _hold_at_record_ends(state: CyclesState, xp: np.ndarray, fp: np.ndarray) -> None:
    """A knot whose data reach past the record's start (or, once it has ended, its end) takes
    the offset of the nearest knot inside: a cycle whose window lies in the data is pegged by
    its own knot alone on that side (the offset held, not interpolated)."""
    w = knot_reach_deg(state)
    before = np.isnan(fp) & (xp - w < state.origin_deg)
    after = np.isnan(fp) & (xp + w > state.end_deg) if state.end_deg is not None else np.zeros_like(before)
    for i in np.flatnonzero(before)[::-1]:
        if i + 1 < fp.shape[0]:
            fp[i] = fp[i + 1]
    for i in np.flatnonzero(after):
        if i > 0:
            fp[i] = fp[i - 1]


def knot_span(state: CyclesState, c: int, a_deg: float, b_deg: float) -> tuple:
    """First and last knot index (cycle k of the knot) pegging column ``c`` over a..b deg."""
    x0 = state.tdc_deg[c] + knot_local_deg(state)
    return (math.floor((a_deg - x0) / CYCLE_DEG), math.floor((b_deg - x0) / CYCLE_DEG) + 1)


def peg_batch(state: CyclesState, buf: GridBuffer, c: int, a_deg: np.ndarray, n_rows: int, xp: np.ndarray,
              fp: np.ndarray, kidx: np.ndarray, nkn: int,
              out: np.ndarray | None = None) -> tuple[np.ndarray, list[int], list[int]]:
    """Pegged windows of cylinder ``c`` on ``buf``: window ``w`` covers the convention
    angles ``a_deg[w]`` and ``n_rows - 1`` steps on, with knots ``xp/fp[kidx[w]:][:nkn]``.

    ``a_deg`` is a float64 array, ``kidx`` an int64 array. Returns p (n_win, n_rows) or
    ``out``, and as lists each window's trigger-frame grid index and the kernel's ``bad``
    code (-2 outside, -1 complete, j >= 0 the first hole).
    """
    s = buf.step_deg
    assert state.phase_deg is not None  # windows are pegged only once the phase is decided
    shift = int(round(state.phase_deg / s))
    nw = a_deg.shape[0]
    p = np.empty((nw, n_rows)) if out is None else out
    bad = np.empty(nw, np.int64)
    ia = np.empty(nw, np.int64)
    _peg_windows(buf.store[c], a_deg, s, shift, buf.first, buf.first + buf.length, buf.store_first, n_rows,
                 xp, fp, kidx, nkn, p, bad, ia)
    return p, ia.tolist(), bad.tolist()


def window_reason(cylinder: int, a_deg: float, b_deg: float, bad: int, ia: int, shift: int, step: float,
                  knot_vals: Sequence[object] = ()) -> str | None:
    """Why a pegged window is unusable (``None`` if it is fine), in the order: outside,
    hole, knot not covered."""
    if bad == -2:
        return f"cylinder {cylinder} at {a_deg:.1f}..{b_deg:.1f} deg is outside the recorded range"
    if bad >= 0:
        return f"cylinder {cylinder} at {(ia + bad + shift) * step:.1f} deg is not covered (flagged revolution)"
    for v in knot_vals:
        if v.__class__ is str:
            return v
    return None


#: The plausible pegged cylinder pressure at intake BDC, bar absolute: a throttled spark-ignition engine at
#: idle holds 0.2-0.3 bar there, a turbocharged diesel at full load 3-4.5 bar. Outside 0.05-6 bar the
#: pegging's reference is in another unit or scaling (kPa read as bar reads 100 times too much) or the
#: trace's offset is wrong; set from those figures, before looking at data.
INTAKE_BDC_RANGE_BAR = (0.05, 6.0)
_INTAKE_BDC_ADVICE = {
    "manifold": "check the unit and scaling of p_man, the reference (kPa read as bar reads 100 times too much; an "
                "engine description's [sensors.p_man] unit_per_volt sets it)",
    "fixed": "check [pegging] intake_bdc_bar",
    "exhaust": "check the unit and scaling of p_exh, or [pegging] exhaust_bar",
    "polytropic": "the polytropic fit put it there: check the compression ratio and the cylinder channel's gain",
    "two_point": "the polytropic fit put it there: check the compression ratio and the cylinder channel's gain",
    "absolute": "the trace is kept as recorded: check the channel's offset (unit_offset) and that its sensor is "
                "absolute",
    "none": "the trace is kept as recorded: check the channel's offset (unit_offset)",
}


def intake_bdc_warning(blocks: Sequence, firing_tdc_deg: Sequence[float], cylinders: Sequence[int],
                       method: str) -> str | None:
    """A warning when the pegged pressure at intake BDC (local -180 deg of each indicated cylinder; the
    median over the cylinder-cycles of ``blocks``, :class:`~crankpress.recording.blocks.CylinderPressure`)
    lies outside :data:`INTAKE_BDC_RANGE_BAR`, naming what to check for the pegging ``method``; else None.
    Pmax and PMEP carry that offset (IMEP does not)."""
    values: list[float] = []
    for b in blocks:
        n_rows = b.pressure_bar.shape[0]
        for col, cyl in enumerate(cylinders):
            first = math.ceil((b.theta0_deg - (firing_tdc_deg[cyl - 1] - 180.0)) / CYCLE_DEG)
            bdc = firing_tdc_deg[cyl - 1] - 180.0 + CYCLE_DEG * first
            while bdc <= b.theta0_deg + b.step_deg * (n_rows - 1):
                i = int(round((bdc - b.theta0_deg) / b.step_deg))
                if 0 <= i < n_rows and math.isfinite(b.pressure_bar[i, col]):
                    values.append(float(b.pressure_bar[i, col]))
                bdc += CYCLE_DEG
    if not values:
        return None
    lo, hi = INTAKE_BDC_RANGE_BAR
    level = float(np.median(values))
    if lo <= level <= hi:
        return None
    advice = _INTAKE_BDC_ADVICE.get(method, "check the pegging and the channels' scaling")
    return (f"the pegged cylinder pressure at intake BDC reads {level:.3g} bar absolute (the median of "
            f"{len(values)} cylinder-cycles), where an intake holds {lo:g}-{hi:g} bar: {advice}; every Pmax and "
            "PMEP is off by that offset (IMEP is not)")
