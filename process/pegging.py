"""Two-BDC pegging of the cycles stage (docs/method.md 4, step 2).

At intake BDC of cylinder ``c`` (local -180 deg, convention angle ``720 k + tdc_c - 180``)
the cylinder pressure equals the manifold pressure; the offset ``mean(p_man) - mean(p_c)``
over ``+-peg_half_width_deg`` around each intake BDC is a *knot*. The offset at any angle
is the linear interpolation between the two knots around it, so consecutive cycles share
their knot and the pegged trace has no step; a linear charge-amplifier drift is removed
exactly. :func:`peg_batch` pegs many windows of one cylinder in one kernel call.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numba
import numpy as np

from ..conventions import CYCLE_DEG
from .cycle_store import GridBuffer, _column_mean

if TYPE_CHECKING:
    from .cycle_store import CyclesState


@numba.njit(cache=True)
def _first_at_or_above(x, i_abs, step, n, strict):
    """Smallest j in [0, n] with ``(i_abs + j) * step >= x`` (``> x`` if ``strict``)."""
    j = int(math.ceil(x / step)) - i_abs
    j = min(max(j, 0), n)
    while j > 0 and ((i_abs + j - 1) * step > x if strict else (i_abs + j - 1) * step >= x):
        j -= 1
    while j < n and ((i_abs + j) * step <= x if strict else (i_abs + j) * step < x):
        j += 1
    return j


@numba.njit(cache=True)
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


@numba.njit(cache=True)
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


@numba.njit(cache=True)
def _peg_kernel(values, r0, n, i_abs, step, xp, fp, theta_out, p_out, theta_sub=0.0):
    """:func:`_peg_into`, and ``theta_out[j] = theta_j - theta_sub`` (e.g. local angles)."""
    for j in range(n):
        theta_out[j] = (i_abs + j) * step - theta_sub
    return _peg_into(values, r0, n, i_abs, step, xp, fp, p_out, np.arange(n) * 1.0)


@numba.njit(cache=True)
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


def bdc_deg(state: CyclesState, c: int, k: int) -> float:
    """Convention angle of the intake BDC of cylinder ``c`` (0-based) in cycle ``k``."""
    return CYCLE_DEG * k + state.config.firing_tdc_deg[c] - 180.0


@numba.njit(cache=True)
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


def _knots_into(state: CyclesState, knots: dict, c: int, ks) -> None:
    """Compute the knots (c, k) for ``ks`` (one kernel call) and cache them in ``knots``."""
    buf = state.fine
    b = np.array([bdc_deg(state, c, k) for k in ks]) - state.phase_deg  # trigger frame
    vals = np.empty(len(ks))
    _knot_means(buf.store[state.n_cylinders], buf.store[c], b, state.config.peg_half_width_deg, buf.step_deg,
                buf.first, buf.first + buf.length, buf.store_first, vals)
    for k, bk, v in zip(ks, b.tolist(), vals.tolist()):
        knots[(c, k)] = (v if v == v else
                         f"intake BDC of cylinder {c + 1} at {bk + state.phase_deg:.1f} deg is not covered")


def knot_range(state: CyclesState, knots: dict, c: int, k_lo: int, k_hi: int):
    """Intake-BDC knots ``k_lo .. k_hi`` of cylinder ``c``: angles ``xp`` (convention
    frame), offsets ``fp`` (NaN where not covered) and the values or reason strings."""
    tdc_c = state.config.firing_tdc_deg[c]
    missing = [k for k in range(k_lo, k_hi + 1) if (c, k) not in knots]
    if missing:
        _knots_into(state, knots, c, missing)
    vals = [knots[(c, k)] for k in range(k_lo, k_hi + 1)]
    fp = np.array([np.nan if v.__class__ is str else v for v in vals])
    xp = CYCLE_DEG * np.arange(k_lo, k_hi + 1) + (tdc_c - 180.0)  # = bdc_deg
    return xp, fp, vals


def knot_span(state: CyclesState, c: int, a_deg: float, b_deg: float) -> tuple:
    """First and last knot index (cycle k of the intake BDC) pegging cylinder ``c`` over a..b deg."""
    tdc_c = state.config.firing_tdc_deg[c]
    return (math.floor((a_deg - (tdc_c - 180.0)) / CYCLE_DEG),
            math.floor((b_deg - (tdc_c - 180.0)) / CYCLE_DEG) + 1)


def peg_batch(state: CyclesState, buf: GridBuffer, c: int, a_deg: list, n_rows: int, xp, fp, kidx, nkn: int,
               out=None):
    """Pegged windows of cylinder ``c`` on ``buf``: window ``w`` covers the convention
    angles ``a_deg[w]`` and ``n_rows - 1`` steps on, with knots ``xp/fp[kidx[w]:][:nkn]``.

    ``a_deg`` is a float64 array, ``kidx`` an int64 array. Returns p (n_win, n_rows) or
    ``out``, and as lists each window's trigger-frame grid index and the kernel's ``bad``
    code (-2 outside, -1 complete, j >= 0 the first hole).
    """
    s = buf.step_deg
    shift = int(round(state.phase_deg / s))
    nw = a_deg.shape[0]
    p = np.empty((nw, n_rows)) if out is None else out
    bad = np.empty(nw, np.int64)
    ia = np.empty(nw, np.int64)
    _peg_windows(buf.store[c], a_deg, s, shift, buf.first, buf.first + buf.length, buf.store_first, n_rows,
                 xp, fp, kidx, nkn, p, bad, ia)
    return p, ia.tolist(), bad.tolist()


def window_reason(c: int, a_deg: float, b_deg: float, bad: int, ia: int, shift: int, step: float,
                   knot_vals=()):
    """Why a pegged window is unusable (``None`` if it is fine), in the order: outside,
    hole, knot not covered."""
    if bad == -2:
        return f"cylinder {c + 1} at {a_deg:.1f}..{b_deg:.1f} deg is outside the recorded range"
    if bad >= 0:
        return f"cylinder {c + 1} at {(ia + bad + shift) * step:.1f} deg is not covered (flagged revolution)"
    for v in knot_vals:
        if v.__class__ is str:
            return v
    return None
