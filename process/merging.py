"""The merged trace of the cycles stage (docs/method.md 4, step 4).

Per engine cycle ``k``: convention angles ``720 k - 120 .. 720 k + 600`` (grid), each
cylinder owning the 240 deg window centred on its firing TDC, plus every cylinder's
pegged pressure over the same angles (for the synthesised acceleration).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numba
import numpy as np

from ..conventions import CYCLE_DEG, cycle_start_deg
from .cycle_store import EngineCycle
from .pegging import knot_range, knot_span, peg_batch, window_reason

if TYPE_CHECKING:
    from .cycle_store import CyclesState


@numba.njit(cache=True, nogil=True)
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


@numba.njit(cache=True, nogil=True)
def _merge_owner(theta, base, tdc, p_cyl, owner, p_out):
    """Owner (0-based column) of each angle: the indicated cylinder whose firing TDC is
    nearest (local angle ``mod(theta - base - tdc + 360, 720) - 360`` smallest in magnitude;
    of two equally near, the one before its firing TDC), and its pressure. With every
    cylinder of an evenly firing engine indicated, each owns ``[-w/2, w/2)`` around its
    firing TDC (w the firing interval)."""
    for j in range(theta.shape[0]):
        o = 0
        best = 1.0e300
        best_local = 0.0
        for c in range(tdc.shape[0]):
            local = _mod720((theta[j] - base) - tdc[c] + 360.0) - 360.0
            a = abs(local)
            if a < best or (a == best and local < best_local):
                o = c
                best = a
                best_local = local
        owner[j] = o
        p_out[j] = p_cyl[j, o]


@numba.njit(cache=True, nogil=True)
def _merge_owner_rows(theta, base, tdc, p_cyl, owner, p_out):
    """:func:`_merge_owner` of every row: ``theta`` (n_win, n), ``base`` (n_win,),
    ``p_cyl`` (n_win, n, n_cyl)."""
    for w in range(theta.shape[0]):
        _merge_owner(theta[w], base[w], tdc, p_cyl[w], owner[w], p_out[w])


def engine_cycles(state: CyclesState, knots: dict, ks: list) -> Sequence[EngineCycle | str | None]:
    """Merged traces of engine cycles ``ks`` (consecutive): :class:`EngineCycle` or reason strings."""
    cfg, n, grid = state.config, state.n_cylinders, state.grid
    s = grid.step_deg
    a = CYCLE_DEG * np.arange(ks[0], ks[-1] + 1) + cycle_start_deg(cfg.firing_tdc_deg)
    al = a.tolist()
    rows = int(round((al[0] + CYCLE_DEG - s) / s)) - int(round(al[0] / s)) + 1
    p_cyl = np.empty((len(ks), rows, n))
    reasons: list[str | None] = [None] * len(ks)
    assert state.phase_deg is not None  # cycles are cut only once the phase is decided
    shift = int(round(state.phase_deg / s))
    for c in range(n):
        lo0, hi0 = knot_span(state, c, al[0], al[0] + CYCLE_DEG - s)
        nkn = hi0 - lo0 + 1  # the same for every cycle: the knots repeat every cycle
        kidx = np.arange(len(ks))
        xp, fp, vals = knot_range(state, knots, c, lo0, hi0 + len(ks) - 1)
        _, ia, bad = peg_batch(state, grid, c, a, rows, xp, fp, kidx, nkn, out=p_cyl[:, :, c])
        # window w uses knots w .. w + nkn - 1: does any of them lack a value (NaN)?
        knot_missing = (np.convolve(np.isnan(fp), np.ones(nkn), "valid") > 0).tolist()
        for w in range(len(ks)):
            if reasons[w] is None and (bad[w] != -1 or knot_missing[w]):
                reasons[w] = window_reason(state.cylinders[c], al[w], al[w] + CYCLE_DEG - s, bad[w], ia[w], shift, s,
                                            vals[w:w + nkn])
    tdc = np.asarray(state.tdc_deg, dtype=np.float64)
    good = [w for w in range(len(ks)) if reasons[w] is None]
    if not good:
        return reasons
    # all produced cycles at once: (the same grid index for every cylinder)
    theta = (np.array([ia[w] for w in good])[:, None] + shift + np.arange(rows)[None, :]) * s
    base = CYCLE_DEG * np.array([ks[w] for w in good], dtype=np.float64)
    sel = p_cyl[good] if len(good) < len(ks) else p_cyl
    owner = np.empty(theta.shape, np.int64)
    p = np.empty(theta.shape)
    _merge_owner_rows(theta, base, tdc, sel, owner, p)
    owner = np.asarray(state.cylinders, np.int64)[owner]
    res: list[EngineCycle | str | None] = list(reasons)
    for i, w in enumerate(good):
        r0 = ia[w] - grid.store_first
        res[w] = EngineCycle(ks[w], theta[i], grid.store_t[r0:r0 + rows], p[i], owner[i], sel[i])
    return res
