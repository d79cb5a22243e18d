"""Firing TDC, cycle segmentation, two-BDC pegging and the merged trace (docs/method.md 4).

Input: the trigger-frame grids of :mod:`.pressure`. Steps:

1. **Firing TDC.** The trigger TDC is the firing TDC of cylinder 1 or its gas-exchange
   TDC. For both hypotheses (convention angle = trigger angle + 0 or + 360) the mean
   relative pressure of every cylinder over 5..35 deg after its supposed firing TDC is
   compared with the same window 360 deg later (gas exchange); the sum over cylinders
   decides. It needs the first ~750 deg; a contrast below ``min_contrast_bar`` is an
   error (motored or dead channels), never a guess.
2. **Pegging.** At intake BDC of cylinder ``c`` (local -180 deg, convention angle
   ``720 k + tdc_c - 180``) the cylinder pressure equals the manifold pressure; the
   offset ``mean(p_man) - mean(p_c)`` over ``+-peg_half_width_deg`` around each intake
   BDC is a *knot*. The offset at any angle is the linear interpolation between the two
   knots around it, so within a cycle's -180..540 deg it is exactly the interpolation
   between the intake BDC of the cycle and that of the next cycle, and consecutive
   cycles share their knot: the pegged trace has no step. A linear charge-amplifier
   drift is removed exactly.
3. **Cycles.** Cylinder cycle ``(k, c)`` is its window -360..+360 deg (both ends, 720 /
   step + 1 points) around its firing TDC, on the fine grid and on the grid; it needs
   the knots at -900, -180 and +540 deg.
4. **Merged trace** per engine cycle ``k``: convention angles ``720 k - 120 .. 720 k +
   600`` (grid), each cylinder owning the 240 deg window centred on its firing TDC, plus
   every cylinder's pegged pressure over the same angles (for the synthesised
   acceleration).

A cycle whose window or knots touch an angle not covered (flagged revolution, start or
end of the recording) is reported in ``skipped`` with the reason and never produced.

Stage contract: ``cycles_step(state, PressureOut) -> (state, CyclesOut)``, pure, and
``cycles_flush(state)`` at the end of a record (reports the unfinished cycles).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numba
import numpy as np

from ..conventions import CYCLE_DEG, FIRING_TDC_DEG
from .pressure import AngleTrace, PressureOut
from .state import evolve

__all__ = ["CyclesConfig", "CylinderCycle", "EngineCycle", "SkippedCycle", "CyclesOut",
           "CyclesState", "cycles_init", "cycles_step", "cycles_flush", "FiringTdcError"]


class FiringTdcError(ValueError):
    """The firing TDC cannot be told from the pressure (no compression contrast)."""


@dataclass(frozen=True)
class CyclesConfig:
    """Settings of segmentation and pegging.

    Parameters
    ----------
    firing_tdc_deg : tuple of float
        Firing TDC of each cylinder in the cycle (ascending, the first 0), deg.
    peg_half_width_deg : float
        Half-width of the averaging window around each intake BDC, deg.
    min_contrast_bar : float
        Least mean firing-minus-gas-exchange pressure per cylinder for the TDC decision.
    phase_deg : float or None
        Force the trigger phase (0 or 360) instead of detecting it (e.g. from a cam signal).
    """

    firing_tdc_deg: tuple = FIRING_TDC_DEG
    peg_half_width_deg: float = 2.5
    min_contrast_bar: float = 1.0
    phase_deg: float | None = None


@dataclass(frozen=True)
class CylinderCycle:
    """Pegged (absolute) pressure of one cylinder over one cycle window.

    ``theta_local_deg`` / ``p_bar``: fine grid, -360..+360 deg inclusive. ``grid_*``:
    the low-passed grid over the same window. ``offset_bar``: the pegging offset at the
    intake BDCs -900, -180 and +540 deg.
    """

    cycle: int
    cylinder: int
    firing_tdc_deg: float
    t_firing_tdc_s: float
    theta_local_deg: np.ndarray
    p_bar: np.ndarray
    grid_theta_local_deg: np.ndarray
    grid_p_bar: np.ndarray
    offset_bar: np.ndarray


@dataclass(frozen=True)
class EngineCycle:
    """Merged trace of engine cycle ``cycle`` on the grid (convention frame).

    ``theta_deg`` (n,) from ``720 k + tdc_1 - w/2`` for 720 deg (w = 720 / n_cylinders);
    ``p_bar`` (n,) the merged pressure, ``owner`` (n,) its cylinder (1-based),
    ``p_cyl_bar`` (n, n_cylinders) every cylinder's pegged pressure, ``t_s`` (n,).
    """

    cycle: int
    theta_deg: np.ndarray
    t_s: np.ndarray
    p_bar: np.ndarray
    owner: np.ndarray
    p_cyl_bar: np.ndarray


@dataclass(frozen=True)
class SkippedCycle:
    """A cycle that was not produced, and why. ``cylinder`` 0 = an engine cycle."""

    cycle: int
    cylinder: int
    reason: str


@dataclass(frozen=True)
class CyclesOut:
    """Output of one step. ``fine_runs``: (index into ``cylinder_cycles``, rows) of runs
    of consecutive cycles whose fine ``p_bar`` are the consecutive ``rows`` (n, n_fine) of
    one array, so that downstream kernels can take them in one call."""

    cylinder_cycles: tuple = ()
    engine_cycles: tuple = ()
    skipped: tuple = ()
    fine_runs: tuple = ()


@dataclass(frozen=True)
class _Buf:
    """Trigger-frame samples of one grid, NaN where nothing was delivered.

    Rows ``first .. end - 1`` are columns ``first - store_first ..`` of ``store``
    (channel-major: one contiguous row per channel, so that a cycle window of one
    channel is read from contiguous memory). ``store`` is
    append-only and may be shared with earlier states: ``written[0]`` (shared with them)
    counts its rows in use, and a state appends in place only when its own data end at
    that mark, i.e. no other state has appended there (otherwise it copies). A state's
    rows are therefore never changed after it was made: the stage stays pure, and
    appending costs O(new rows) instead of a copy of the whole buffer.
    """

    step_deg: float
    first: int = 0
    length: int = 0
    store_first: int = 0
    store: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    store_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    written: np.ndarray = field(default_factory=lambda: np.zeros(1, np.int64))

    @property
    def end(self) -> int:
        return self.first + self.length

    @property
    def values(self) -> np.ndarray:
        r = self.first - self.store_first
        return self.store[:, r:r + self.length].T

    @property
    def t_s(self) -> np.ndarray:
        r = self.first - self.store_first
        return self.store_t[r:r + self.length]


def _put(buf: _Buf, tr: AngleTrace) -> _Buf:
    vals, t = tr.values_bar, tr.t_s
    n = vals.shape[0]
    if buf.length == 0:
        first, gap = tr.first_index, 0
    else:
        first, gap = buf.first, tr.first_index - buf.end
        if gap < 0:
            raise ValueError(f"pressure grid index {tr.first_index} repeats (buffer ends at {buf.end})")
    add = gap + n
    row_end = buf.end - buf.store_first  # row of store after this state's data
    if (buf.length and buf.written[0] == row_end and row_end + add <= buf.store.shape[1]
            and buf.store.shape[0] == vals.shape[1]):
        store, store_t, written, store_first = buf.store, buf.store_t, buf.written, buf.store_first
    else:  # a new store holding the live rows, with room to grow
        live = buf.length if buf.length else 0
        cap = max(2 * (live + add), 4096)
        store = np.empty((vals.shape[1], cap))
        store_t = np.empty(cap)
        if live:
            r = buf.first - buf.store_first
            store[:, :live] = buf.store[:, r:r + live]
            store_t[:live] = buf.store_t[r:r + live]
        written, store_first, row_end = np.array([live], np.int64), first, live
    _put_rows(store, store_t, row_end, gap, vals, t)
    written[0] = row_end + add
    return _Buf(buf.step_deg, first, row_end + add - (first - store_first), store_first, store, store_t, written)


@numba.njit(cache=True)
def _put_rows(store, store_t, row, gap, vals, t):
    """``gap`` NaN columns at ``row``, then ``vals`` (n, n_ch) transposed and ``t`` (n,)."""
    for g in range(gap):
        store_t[row + g] = np.nan
        for c in range(store.shape[0]):
            store[c, row + g] = np.nan
    base = row + gap
    n = vals.shape[0]
    for c in range(store.shape[0]):
        dst = store[c, base:base + n]
        for i in range(np.uint64(n)):  # unsigned: no wraparound code, the loop vectorises
            dst[i] = vals[i, c]
    dst_t = store_t[base:base + n]
    for i in range(np.uint64(n)):
        dst_t[i] = t[i]


def put_rows_reference(store, store_t, row, gap, vals, t):
    """Plain-NumPy reference of :func:`_put_rows` (in place)."""
    store[:, row:row + gap] = np.nan
    store_t[row:row + gap] = np.nan
    store[:, row + gap:row + gap + vals.shape[0]] = vals.T
    store_t[row + gap:row + gap + t.shape[0]] = t


def _adopt(buf: _Buf, fs) -> _Buf | None:
    """``buf`` extended to the end of the pressure stage's fine store ``fs`` (a
    :class:`~crankpress.process.pressure.FineStore`) by referring to it, without copying;
    ``None`` when ``fs`` does not hold all of ``buf``'s rows (then the traces are copied).

    ``fs`` and ``buf`` come from the same stream, so equal indices hold equal values; the
    store has no holes inside ``[fs.first, fs.end)`` (it starts afresh at one)."""
    first = max(buf.first, fs.first)
    if buf.length and (buf.first < fs.first or buf.end > fs.end):
        return None
    if fs.end < first:
        return None
    return _Buf(buf.step_deg, first, fs.end - first, fs.store_first, fs.store, fs.store_t, fs.written)


def _trim(buf: _Buf, first: int) -> _Buf:
    k = min(max(first - buf.first, 0), buf.length)
    return evolve(buf, first=buf.first + k, length=buf.length - k)


@dataclass(frozen=True)
class CyclesState:
    """What the stage carries: buffers, phase, knot cache, next cycles to produce."""

    config: CyclesConfig
    n_cylinders: int
    fine: _Buf
    grid: _Buf
    phase_deg: float | None = None
    origin_deg: float = 0.0  # convention angle of the first fine sample
    knots: dict = field(default_factory=dict)  # (cyl 0-based, k) -> offset bar or reason str
    next_k: tuple = ()  # per cylinder
    next_engine: int = 0


def cycles_init(config: CyclesConfig | None = None, fine_step_deg: float = 0.1,
                grid_step_deg: float = 1.0) -> CyclesState:
    """Initial state for grids of the given steps (as in :class:`.PressureConfig`)."""
    cfg = config if config is not None else CyclesConfig()
    tdc = cfg.firing_tdc_deg
    if list(tdc) != sorted(tdc) or tdc[0] != 0.0:
        raise ValueError(f"firing_tdc_deg must be ascending from 0, got {tdc}")
    return CyclesState(cfg, len(tdc), _Buf(fine_step_deg), _Buf(grid_step_deg),
                       phase_deg=cfg.phase_deg)


# ---- kernels ----------------------------------------------------------------------------
@numba.njit(cache=True)
def _column_mean(x, i0, i1):
    """Mean of ``x[i0:i1]``; NaN if any sample is NaN (plain loop sum / n)."""
    acc = 0.0
    for i in range(i0, i1):
        v = x[i]
        if v != v:
            return np.nan
        acc += v
    return acc / (i1 - i0)


def column_mean_reference(x, i0, i1):
    """Plain-NumPy reference of :func:`_column_mean`."""
    v = x[i0:i1]
    return np.nan if np.isnan(v).any() else float(v.mean())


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


def peg_reference(values, r0, n, i_abs, step, xp, fp, theta_sub=0.0):
    """Plain-NumPy reference of :func:`_peg_kernel`: (theta, p) or the first NaN index."""
    raw = values[r0:r0 + n]
    if np.isnan(raw).any():
        return int(np.argmax(np.isnan(raw)))
    theta = (i_abs + np.arange(n)) * step
    return theta - theta_sub, raw + np.interp(theta, xp, fp)


# ---- firing TDC ------------------------------------------------------------------------
def _window_mean(buf: _Buf, col: int, a_deg: float, b_deg: float):
    ia, ib = int(round(a_deg / buf.step_deg)), int(round(b_deg / buf.step_deg)) + 1
    if ia < buf.first or ib > buf.end:
        return None
    m = _column_mean(buf.store[col], ia - buf.store_first, ib - buf.store_first)
    return None if m != m else float(m)


def _detect_phase(state: CyclesState):
    """(phase_deg, None) when decided, (None, None) while waiting; raises if ambiguous."""
    cfg, buf = state.config, state.fine
    tdc = cfg.firing_tdc_deg
    start = buf.first * buf.step_deg
    for j in range(int(start // CYCLE_DEG), int(start // CYCLE_DEG) + 4):
        diffs, need = [], 0.0
        for c in range(state.n_cylinders):
            f0 = CYCLE_DEG * j + tdc[c] % CYCLE_DEG
            f1 = CYCLE_DEG * j + (tdc[c] + 360.0) % CYCLE_DEG
            need = max(need, f0 + 35.0, f1 + 35.0)
            m0 = _window_mean(buf, c, f0 + 5.0, f0 + 35.0)
            m1 = _window_mean(buf, c, f1 + 5.0, f1 + 35.0)
            diffs.append(None if m0 is None or m1 is None else m0 - m1)
        if buf.end * buf.step_deg <= need + 1.0:
            return None
        if any(d is None for d in diffs):
            continue  # a hole: try the next cycle
        contrast = float(np.mean(diffs))
        if abs(contrast) < cfg.min_contrast_bar:
            raise FiringTdcError(
                f"cannot tell the firing TDC: mean firing - gas-exchange pressure contrast "
                f"{contrast:.3f} bar per cylinder (per channel: "
                f"{', '.join(f'{d:.2f}' for d in diffs)}) is below {cfg.min_contrast_bar} bar")
        return 0.0 if contrast > 0 else 360.0
    raise FiringTdcError("no hole-free 720 deg stretch in the first cycles to find the firing TDC")


# ---- pegging ---------------------------------------------------------------------------
def _bdc_deg(state: CyclesState, c: int, k: int) -> float:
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
    b = np.array([_bdc_deg(state, c, k) for k in ks]) - state.phase_deg  # trigger frame
    vals = np.empty(len(ks))
    _knot_means(buf.store[state.n_cylinders], buf.store[c], b, state.config.peg_half_width_deg, buf.step_deg,
                buf.first, buf.first + buf.length, buf.store_first, vals)
    for k, bk, v in zip(ks, b.tolist(), vals.tolist()):
        knots[(c, k)] = (v if v == v else
                         f"intake BDC of cylinder {c + 1} at {bk + state.phase_deg:.1f} deg is not covered")


def _knot_range(state: CyclesState, knots: dict, c: int, k_lo: int, k_hi: int):
    """Intake-BDC knots ``k_lo .. k_hi`` of cylinder ``c``: angles ``xp`` (convention
    frame), offsets ``fp`` (NaN where not covered) and the values or reason strings."""
    tdc_c = state.config.firing_tdc_deg[c]
    missing = [k for k in range(k_lo, k_hi + 1) if (c, k) not in knots]
    if missing:
        _knots_into(state, knots, c, missing)
    vals = [knots[(c, k)] for k in range(k_lo, k_hi + 1)]
    fp = np.array([np.nan if v.__class__ is str else v for v in vals])
    xp = CYCLE_DEG * np.arange(k_lo, k_hi + 1) + (tdc_c - 180.0)  # = _bdc_deg
    return xp, fp, vals


def _knot_span(state: CyclesState, c: int, a_deg: float, b_deg: float) -> tuple:
    """First and last knot index (cycle k of the intake BDC) pegging cylinder ``c`` over a..b deg."""
    tdc_c = state.config.firing_tdc_deg[c]
    return (math.floor((a_deg - (tdc_c - 180.0)) / CYCLE_DEG),
            math.floor((b_deg - (tdc_c - 180.0)) / CYCLE_DEG) + 1)


def _peg_batch(state: CyclesState, buf: _Buf, c: int, a_deg: list, n_rows: int, xp, fp, kidx, nkn: int,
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


def _window_reason(c: int, a_deg: float, b_deg: float, bad: int, ia: int, shift: int, step: float,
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


@functools.lru_cache(maxsize=8)
def _local_grid(step_deg: float, n: int) -> np.ndarray:
    """Local angles of a cylinder cycle window, -360 .. 360 deg (shared, read-only)."""
    th = (np.arange(n) - (n - 1) // 2) * step_deg
    th.setflags(write=False)
    return th


def _cylinder_cycles(state: CyclesState, knots: dict, c: int, ks: list):
    """Cylinder cycles ``ks`` (consecutive) of cylinder ``c``.

    Returns a list of :class:`CylinderCycle` or reason strings (one per cycle), and the
    runs of consecutive produced cycles, whose fine pressures are consecutive rows of one
    array: (index of the first in the list, rows) - for batch kernels downstream.
    """
    tdc_c = state.config.firing_tdc_deg[c]
    fine, grid = state.fine, state.grid
    xp, fp, vals = _knot_range(state, knots, c, ks[0] - 1, ks[-1] + 1)
    kidx = np.arange(len(ks))  # window k: knots k-1, k, k+1 (-900, -180, +540 deg)
    a = CYCLE_DEG * np.arange(ks[0], ks[-1] + 1) + (tdc_c - 360.0)
    nf, ng = int(round(CYCLE_DEG / fine.step_deg)) + 1, int(round(CYCLE_DEG / grid.step_deg)) + 1
    pf, iaf, badf = _peg_batch(state, fine, c, a, nf, xp, fp, kidx, 3)
    pg, iag, badg = _peg_batch(state, grid, c, a, ng, xp, fp, kidx, 3)
    fpl, al = fp.tolist(), a.tolist()
    th_f, th_g = _local_grid(fine.step_deg, nf), _local_grid(grid.step_deg, ng)
    i_tdc = (nf - 1) // 2 - fine.store_first
    res, runs, run0 = [], [], None
    for w, k in enumerate(ks):
        f0, f1, f2 = fpl[w:w + 3]
        if badf[w] == -1 and badg[w] == -1 and f0 == f0 and f1 == f1 and f2 == f2:  # (NaN: knot missing)
            if run0 is None:
                run0 = w
            res.append(CylinderCycle(k, c + 1, al[w] + 360.0, float(fine.store_t[iaf[w] + i_tdc]), th_f, pf[w],
                                     th_g, pg[w], fp[w:w + 3].copy()))
            continue
        if run0 is not None:
            runs.append((run0, pf[run0:w]))
            run0 = None
        aw, bw = al[w], al[w] + CYCLE_DEG
        shift_f, shift_g = int(round(state.phase_deg / fine.step_deg)), int(round(state.phase_deg / grid.step_deg))
        r = _window_reason(c, aw, bw, badf[w], iaf[w], shift_f, fine.step_deg, vals[w:w + 3])
        if r is None:
            r = _window_reason(c, aw, bw, badg[w], iag[w], shift_g, grid.step_deg)
        res.append(r)
    if run0 is not None:
        runs.append((run0, pf[run0:]))
    return res, runs


@numba.njit(cache=True)
def _mod720(x):
    """``x % 720.0`` (Python's float modulo, the same value bit for bit) without the
    division for ``-720 < x < 1440``: there the result is ``x``, ``x - 720`` (exact) or
    ``x + 720`` (the addition the modulo itself does)."""
    if 0.0 < x < 720.0:
        return x
    if x == 0.0:
        return 0.0
    if 720.0 <= x < 1440.0:
        return x - 720.0
    if -720.0 < x < 0.0:
        return x + 720.0
    return x % 720.0


@numba.njit(cache=True)
def _merge_owner(theta, base, tdc, half, p_cyl, owner, p_out):
    """Owner (0-based) of each angle: the cylinder whose firing TDC is within ``half``
    (local angle ``mod(theta - base - tdc + 360, 720) - 360`` in [-half, half)), and its
    pressure. No owner -> cylinder 0 (as ``argmax`` of all-False)."""
    for j in range(theta.shape[0]):
        o = 0
        for c in range(tdc.shape[0]):
            local = _mod720((theta[j] - base) - tdc[c] + 360.0) - 360.0
            if local >= -half and local < half:
                o = c
                break
        owner[j] = o
        p_out[j] = p_cyl[j, o]


@numba.njit(cache=True)
def _merge_owner_rows(theta, base, tdc, half, p_cyl, owner, p_out):
    """:func:`_merge_owner` of every row: ``theta`` (n_win, n), ``base`` (n_win,),
    ``p_cyl`` (n_win, n, n_cyl)."""
    for w in range(theta.shape[0]):
        _merge_owner(theta[w], base[w], tdc, half, p_cyl[w], owner[w], p_out[w])


def merge_owner_reference(theta, base, tdc, half, p_cyl):
    """Plain-NumPy reference of :func:`_merge_owner`: (owner, p)."""
    local = np.mod(theta[:, None] - base - tdc[None, :] + 360.0, CYCLE_DEG) - 360.0
    owner = np.argmax((local >= -half) & (local < half), axis=1)
    return owner, p_cyl[np.arange(theta.shape[0]), owner]


def _engine_cycles(state: CyclesState, knots: dict, ks: list):
    """Merged traces of engine cycles ``ks`` (consecutive): :class:`EngineCycle` or reason strings."""
    cfg, n, grid = state.config, state.n_cylinders, state.grid
    s = grid.step_deg
    half = 0.5 * CYCLE_DEG / n
    a = CYCLE_DEG * np.arange(ks[0], ks[-1] + 1) + (cfg.firing_tdc_deg[0] - half)
    al = a.tolist()
    rows = int(round((al[0] + CYCLE_DEG - s) / s)) - int(round(al[0] / s)) + 1
    p_cyl = np.empty((len(ks), rows, n))
    reasons = [None] * len(ks)
    shift = int(round(state.phase_deg / s))
    for c in range(n):
        lo0, hi0 = _knot_span(state, c, al[0], al[0] + CYCLE_DEG - s)
        nkn = hi0 - lo0 + 1  # the same for every cycle: the knots repeat every cycle
        kidx = np.arange(len(ks))
        xp, fp, vals = _knot_range(state, knots, c, lo0, hi0 + len(ks) - 1)
        _, ia, bad = _peg_batch(state, grid, c, a, rows, xp, fp, kidx, nkn, out=p_cyl[:, :, c])
        # window w uses knots w .. w + nkn - 1: does any of them lack a value (NaN)?
        knot_missing = (np.convolve(np.isnan(fp), np.ones(nkn), "valid") > 0).tolist()
        for w in range(len(ks)):
            if reasons[w] is None and (bad[w] != -1 or knot_missing[w]):
                reasons[w] = _window_reason(c, al[w], al[w] + CYCLE_DEG - s, bad[w], ia[w], shift, s,
                                            vals[w:w + nkn])
    tdc = np.asarray(cfg.firing_tdc_deg, dtype=np.float64)
    good = [w for w in range(len(ks)) if reasons[w] is None]
    if not good:
        return reasons
    # all produced cycles at once: (the same grid index for every cylinder)
    theta = (np.array([ia[w] for w in good])[:, None] + shift + np.arange(rows)[None, :]) * s
    base = CYCLE_DEG * np.array([ks[w] for w in good], dtype=np.float64)
    sel = p_cyl[good] if len(good) < len(ks) else p_cyl
    owner = np.empty(theta.shape, np.int64)
    p = np.empty(theta.shape)
    _merge_owner_rows(theta, base, tdc, half, sel, owner, p)
    owner += 1
    res = list(reasons)
    for i, w in enumerate(good):
        r0 = ia[w] - grid.store_first
        res[w] = EngineCycle(ks[w], theta[i], grid.store_t[r0:r0 + rows], p[i], owner[i], sel[i])
    return res


def _covered_to(state: CyclesState) -> float:
    """Convention angle up to which both grids have been delivered."""
    return min(state.fine.end * state.fine.step_deg, state.grid.end * state.grid.step_deg) \
        + state.phase_deg - 1.0


def _advance(state: CyclesState, final: bool):
    cfg, n = state.config, state.n_cylinders
    knots = dict(state.knots)
    covered = _covered_to(state)
    data_end = state.fine.end * state.fine.step_deg + state.phase_deg
    w = cfg.peg_half_width_deg

    def ready(need, start):
        return start < data_end if final else need <= covered

    ccs, ecs, skipped, fine_runs = [], [], [], []
    next_k = list(state.next_k)
    for c in range(n):
        ks = []
        k = next_k[c]
        while ready(_bdc_deg(state, c, k + 1) + w, CYCLE_DEG * k + cfg.firing_tdc_deg[c] - 360.0):
            ks.append(k)
            k += 1
        if ks:
            res, runs = _cylinder_cycles(state, knots, c, ks)
            base = len(ccs)
            for k, r in zip(ks, res):
                (skipped.append(SkippedCycle(k, c + 1, r)) if isinstance(r, str) else ccs.append(r))
            # run start: its index among this cylinder's produced cycles -> index in ccs
            n_before = [0]
            for r in res:
                n_before.append(n_before[-1] + (not isinstance(r, str)))
            fine_runs.extend((base + n_before[i], rows) for i, rows in runs)
            next_k[c] = ks[-1] + 1
    half = 0.5 * CYCLE_DEG / n
    k = state.next_engine
    ks = []
    while True:
        end = CYCLE_DEG * k + cfg.firing_tdc_deg[0] - half + CYCLE_DEG
        need = max(_bdc_deg(state, c, math.floor((end - (cfg.firing_tdc_deg[c] - 180.0))
                                                  / CYCLE_DEG) + 1) for c in range(n)) + w
        if not ready(need, end - CYCLE_DEG):
            break
        ks.append(k)
        k += 1
    if ks:
        for ke, r in zip(ks, _engine_cycles(state, knots, ks)):
            (skipped.append(SkippedCycle(ke, 0, r)) if isinstance(r, str) else ecs.append(r))
    # drop data and knots no pending cycle can need
    oldest = min([CYCLE_DEG * (next_k[c] - 1) + cfg.firing_tdc_deg[c] - 360.0 for c in range(n)]
                 + [CYCLE_DEG * (k - 1) - half])
    lo = oldest - 10.0 - state.phase_deg
    knots = {key: v for key, v in knots.items() if _bdc_deg(state, *key) >= oldest - 10.0}
    state = evolve(state, knots=knots, next_k=tuple(next_k), next_engine=k,
                    fine=_trim(state.fine, int(math.floor(lo / state.fine.step_deg))),
                    grid=_trim(state.grid, int(math.floor(lo / state.grid.step_deg))))
    return state, CyclesOut(tuple(ccs), tuple(ecs), tuple(skipped), tuple(fine_runs))


def _start(state: CyclesState, phase: float) -> CyclesState:
    cfg, n = state.config, state.n_cylinders
    origin = state.fine.first * state.fine.step_deg + phase
    half = 0.5 * CYCLE_DEG / n
    # the first cycles whose windows end after the first sample (reported if incomplete)
    next_k = tuple(math.floor((origin - cfg.firing_tdc_deg[c] - 360.0) / CYCLE_DEG) + 1
                   for c in range(n))
    next_engine = math.floor((origin - cfg.firing_tdc_deg[0] + half - CYCLE_DEG) / CYCLE_DEG) + 1
    return evolve(state, phase_deg=phase, origin_deg=origin, next_k=next_k,
                   next_engine=next_engine)


def cycles_step(state: CyclesState, pressure: PressureOut) -> tuple[CyclesState, CyclesOut]:
    """Add grid stretches; return the cylinder and engine cycles now complete.

    Parameters
    ----------
    state : CyclesState
    pressure : PressureOut
        Output of :func:`~crankpress.process.pressure.pressure_step`.

    Returns
    -------
    state : CyclesState
    out : CyclesOut
        ``cylinder_cycles`` (:class:`CylinderCycle`), ``engine_cycles``
        (:class:`EngineCycle`) and ``skipped`` (:class:`SkippedCycle`).
    """
    fine, grid = state.fine, state.grid
    adopted = _adopt(fine, pressure.fine_store) if pressure.fine_store is not None else None
    if adopted is not None:
        fine = adopted
    else:
        for tr in pressure.fine:
            fine = _put(fine, tr)
    for tr in pressure.grid:
        grid = _put(grid, tr)
    state = evolve(state, fine=fine, grid=grid)
    if fine.length and fine.store.shape[0] != state.n_cylinders + 1:
        raise ValueError(f"pressure traces have {fine.store.shape[0]} channels, expected "
                         f"{state.n_cylinders} cylinders + manifold")
    if not state.next_k:
        if fine.length == 0:
            return state, CyclesOut()
        phase = state.phase_deg if state.phase_deg is not None else _detect_phase(state)
        if phase is None:
            return state, CyclesOut()
        state = _start(state, phase)
    return _advance(state, final=False)


def cycles_flush(state: CyclesState) -> tuple[CyclesState, CyclesOut]:
    """End of record: produce what can be, report the cycles left unfinished."""
    if not state.next_k:
        return state, CyclesOut()
    state, out = _advance(state, final=True)
    return state, out


def iter_cycle_outputs(blocks, calibration=None, pressure_config=None, cycles_config=None):
    """Offline driver: counter and analogue blocks -> the :class:`CyclesOut` of every step.

    Runs edges -> revolutions -> :func:`~crankpress.process.pressure.pressure_step` ->
    :func:`cycles_step` over ``blocks`` (other block types are ignored); the last output
    is that of :func:`cycles_flush`. The same stages, fed block by block, serve a live stream.
    """
    from ..recording.blocks import AnalogBlock, CounterBlock
    from .coalesce import AnalogRun
    from .edges import EdgeState, edges_step
    from .pressure import PressureConfig, pressure_init, pressure_step
    from .revolutions import RevolutionState, revolutions_step

    pcfg = pressure_config if pressure_config is not None else PressureConfig()
    ps = pressure_init(calibration, pcfg)
    cs = cycles_init(cycles_config, pcfg.fine_step_deg, pcfg.grid_step_deg)
    es, rs = EdgeState(), RevolutionState()
    for b in blocks:
        if isinstance(b, CounterBlock):
            es, e = edges_step(es, b)
            rs, item = revolutions_step(rs, e)
            if not len(item):
                continue
        elif isinstance(b, (AnalogBlock, AnalogRun)):
            item = b
        else:
            continue
        ps, pout = pressure_step(ps, item)
        if pout.fine:
            cs, out = cycles_step(cs, pout)
            yield out
    yield cycles_flush(cs)[1]


def process_blocks(blocks, calibration=None, pressure_config=None, cycles_config=None):
    """Offline driver: counter and analogue blocks -> (cylinder cycles, engine cycles, skipped),
    collected from :func:`iter_cycle_outputs`."""
    ccs, ecs, skipped = [], [], []
    for out in iter_cycle_outputs(blocks, calibration, pressure_config, cycles_config):
        ccs.extend(out.cylinder_cycles), ecs.extend(out.engine_cycles), skipped.extend(out.skipped)
    return ccs, ecs, skipped
