"""Firing TDC, cycle segmentation, two-BDC pegging and the merged trace (docs/method.md 4).

Input: the trigger-frame grids of :mod:`.pressure`. Steps:

1. **Firing TDC.** The trigger TDC is the firing TDC of cylinder 1 or its gas-exchange
   TDC. For both hypotheses (convention angle = trigger angle + 0 or + 360) the mean
   relative pressure of every cylinder over 5..35 deg after its supposed firing TDC is
   compared with the same window 360 deg later (gas exchange); the sum over cylinders
   decides. It needs the first ~750 deg; a contrast below ``min_contrast_bar`` is an
   error (motored or dead channels), never a guess.
2. **Pegging** (:mod:`.pegging`). A *knot* (offset) per cylinder and cycle: two-BDC on
   the manifold pressure (at intake BDC, local -180 deg, the cylinder holds it), a
   polytropic fit on compression, or a fixed pressure at intake BDC
   (``CyclesConfig.pegging_method``; "auto" = manifold when the traces carry it). The
   offset at any angle is the linear interpolation between the two knots around it, so
   consecutive cycles share their knot: the pegged trace has no step, and a linear
   charge-amplifier drift is removed exactly.
3. **Cycles.** Cylinder cycle ``(k, c)`` is its window -360..+360 deg (both ends, 720 /
   step + 1 points) around its firing TDC, on the fine grid and on the grid; it needs
   the knots of cycles k - 1, k and k + 1.
4. **Merged trace** per engine cycle ``k``: convention angles from ``720 k +
   cycle_start_deg(firing TDCs)`` over 720 deg (grid; -120 .. 600 for three cylinders),
   each angle owned by the indicated cylinder whose firing TDC is nearest, plus every
   indicated cylinder's pegged pressure over the same angles (for the synthesised
   acceleration).

The pressure columns are any subset of the engine's cylinders (``CyclesConfig.cylinders``,
the others absent); the manifold column, when recorded, comes last.

A cycle whose window or knots touch an angle not covered (flagged revolution, start or
end of the recording) is reported in ``skipped`` with the reason and never produced.

Stage contract: ``cycles_step(state, PressureOut) -> (state, CyclesOut)``, pure, and
``cycles_flush(state)`` at the end of a record (reports the unfinished cycles).

This module is the stage itself (segmentation into cylinder cycles and the order of
production); its parts: :mod:`.cycle_store` (settings, state, cycle records, sample
buffers), :mod:`.phase` (step 1), :mod:`.pegging` (step 2), :mod:`.merging` (step 4).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..conventions import CYCLE_DEG, cycle_start_deg
from .cycle_store import (
    CyclesConfig,
    CyclesOut,
    CyclesState,
    CylinderCycle,
    EngineCycle,
    GridBuffer,
    SkippedCycle,
    adopt_fine_store,
    put_trace,
    trim_before,
)
from .merging import engine_cycles
from .pegging import knot_deg, knot_local_deg, knot_range, knot_reach_deg, peg_batch, window_reason
from .phase import FiringTdcError, detect_phase
from .pressure import PressureOut
from .state import evolve

__all__ = ["CyclesConfig", "CylinderCycle", "EngineCycle", "SkippedCycle", "CyclesOut",
           "CyclesState", "cycles_init", "cycles_step", "cycles_flush", "FiringTdcError"]


def cycles_init(config: CyclesConfig | None = None, fine_step_deg: float = 0.1,
                grid_step_deg: float = 1.0) -> CyclesState:
    """Initial state for grids of the given steps (as in :class:`.PressureConfig`)."""
    cfg = config if config is not None else CyclesConfig()
    tdc = cfg.firing_tdc_deg
    if tdc[0] != 0.0 or len(set(tdc)) != len(tdc) or not all(0.0 <= t < CYCLE_DEG for t in tdc):
        raise ValueError(f"firing_tdc_deg must be distinct angles in [0, 720) deg, cylinder 1 at 0, got {tdc}")
    cyls = cfg.indicated
    return CyclesState(cfg, len(cyls), GridBuffer(fine_step_deg), GridBuffer(grid_step_deg),
                       phase_deg=cfg.phase_deg, cylinders=cyls, tdc_deg=tuple(float(tdc[c - 1]) for c in cyls),
                       pegging=cfg.pegging_method)


@functools.lru_cache(maxsize=32)
def _local_grid(step_deg: float, n: int, offset_deg: float = 0.0) -> np.ndarray:
    """Local angles of a cylinder cycle window, -360 .. 360 deg, plus ``offset_deg`` (the grid
    point nearest a firing TDC that is not on the grid lies ``offset_deg`` from it); shared, read-only."""
    th = (np.arange(n) - (n - 1) // 2) * step_deg
    if offset_deg:
        th = th + offset_deg
    th.setflags(write=False)
    return th


def _grid_offset_deg(tdc_deg: float, step_deg: float) -> float:
    """Local angle of the grid point nearest the firing TDC ``tdc_deg``: 0 on the grid, else
    within half a step (what the cycle window, cut on the grid, is shifted by)."""
    x = (tdc_deg - 360.0) / step_deg
    off = (round(x) - x) * step_deg
    return 0.0 if abs(off) < 1e-9 else float(off)


def _time_at(t: np.ndarray, i: int, frac: float) -> float:
    """Time at fractional grid index ``i + frac`` (linear between grid points)."""
    if frac == 0.0:
        return float(t[i])
    i0 = i + int(np.floor(frac))
    return float(t[i0] + (i + frac - i0) * (t[i0 + 1] - t[i0]))


def _cylinder_cycles(state: CyclesState, knots: dict, c: int, ks: list) -> tuple[list, list]:
    """Cylinder cycles ``ks`` (consecutive) of cylinder ``c``.

    Returns a list of :class:`CylinderCycle` or reason strings (one per cycle), and the
    runs of consecutive produced cycles, whose fine pressures are consecutive rows of one
    array: (index of the first in the list, rows) - for batch kernels downstream.
    """
    tdc_c = state.tdc_deg[c]
    fine, grid = state.fine, state.grid
    xp, fp, vals = knot_range(state, knots, c, ks[0] - 1, ks[-1] + 1)
    kidx = np.arange(len(ks))  # window k: knots k-1, k, k+1 (-900, -180, +540 deg)
    a = CYCLE_DEG * np.arange(ks[0], ks[-1] + 1) + (tdc_c - 360.0)
    nf, ng = int(round(CYCLE_DEG / fine.step_deg)) + 1, int(round(CYCLE_DEG / grid.step_deg)) + 1
    pf, iaf, badf = peg_batch(state, fine, c, a, nf, xp, fp, kidx, 3)
    pg, iag, badg = peg_batch(state, grid, c, a, ng, xp, fp, kidx, 3)
    fpl, al = fp.tolist(), a.tolist()
    off_f, off_g = _grid_offset_deg(tdc_c, fine.step_deg), _grid_offset_deg(tdc_c, grid.step_deg)
    th_f, th_g = _local_grid(fine.step_deg, nf, off_f), _local_grid(grid.step_deg, ng, off_g)
    i_tdc = (nf - 1) // 2 - fine.store_first
    frac_tdc = -off_f / fine.step_deg
    res: list[CylinderCycle | str | None] = []
    runs: list[tuple[int, np.ndarray]] = []
    run0 = None
    for w, k in enumerate(ks):
        f0, f1, f2 = fpl[w:w + 3]
        if badf[w] == -1 and badg[w] == -1 and f0 == f0 and f1 == f1 and f2 == f2:  # (NaN: knot missing)
            if run0 is None:
                run0 = w
            t_tdc = _time_at(fine.store_t, iaf[w] + i_tdc, frac_tdc)
            i_start = iaf[w] - fine.store_first
            res.append(CylinderCycle(k, state.cylinders[c], al[w] + 360.0, t_tdc, th_f, pf[w], th_g, pg[w],
                                     fp[w:w + 3].copy(), float(fine.store_t[i_start]),
                                     float(fine.store_t[i_start + nf - 1])))
            continue
        if run0 is not None:
            runs.append((run0, pf[run0:w]))
            run0 = None
        aw, bw = al[w], al[w] + CYCLE_DEG
        assert state.phase_deg is not None  # cycles are cut only once the phase is decided
        shift_f, shift_g = int(round(state.phase_deg / fine.step_deg)), int(round(state.phase_deg / grid.step_deg))
        cyl = state.cylinders[c]
        r = window_reason(cyl, aw, bw, badf[w], iaf[w], shift_f, fine.step_deg, vals[w:w + 3])
        if r is None:
            r = window_reason(cyl, aw, bw, badg[w], iag[w], shift_g, grid.step_deg)
        res.append(r)
    if run0 is not None:
        runs.append((run0, pf[run0:]))
    return res, runs


def _covered_to(state: CyclesState) -> float:
    """Convention angle up to which both grids have been delivered."""
    assert state.phase_deg is not None  # asked only once the phase is decided
    return min(state.fine.end * state.fine.step_deg, state.grid.end * state.grid.step_deg) \
        + state.phase_deg - 1.0


def _advance(state: CyclesState, final: bool) -> tuple[CyclesState, CyclesOut]:
    cfg, n = state.config, state.n_cylinders
    knots = dict(state.knots)
    covered = _covered_to(state)
    assert state.phase_deg is not None  # as _covered_to
    data_end = state.fine.end * state.fine.step_deg + state.phase_deg
    w = knot_reach_deg(state)

    def ready(need: float, start: float) -> bool:
        return start < data_end if final else need <= covered

    ccs: list = []
    ecs: list = []
    skipped: list = []
    fine_runs: list = []
    next_k = list(state.next_k)
    for c in range(n):
        ks = []
        k = next_k[c]
        while ready(knot_deg(state, c, k + 1) + w, CYCLE_DEG * k + state.tdc_deg[c] - 360.0):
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
    start = cycle_start_deg(cfg.firing_tdc_deg)
    x0 = knot_local_deg(state)
    k = state.next_engine
    ks = []
    while True:
        end = CYCLE_DEG * k + start + CYCLE_DEG
        need = max(knot_deg(state, c, math.floor((end - (state.tdc_deg[c] + x0)) / CYCLE_DEG) + 1)
                   for c in range(n)) + w
        if not ready(need, end - CYCLE_DEG):
            break
        ks.append(k)
        k += 1
    if ks:
        for ke, r in zip(ks, engine_cycles(state, knots, ks)):
            (skipped.append(SkippedCycle(ke, 0, r)) if isinstance(r, str) else ecs.append(r))
    # drop data and knots no pending cycle can need
    oldest = min([CYCLE_DEG * (next_k[c] - 1) + state.tdc_deg[c] - 360.0 for c in range(n)]
                 + [CYCLE_DEG * (k - 1) + start])
    lo = oldest - max(10.0, w + 5.0) - state.phase_deg  # a knot's data reach w before it
    knots = {key: v for key, v in knots.items() if knot_deg(state, *key) >= oldest - 10.0}
    state = evolve(state, knots=knots, next_k=tuple(next_k), next_engine=k,
                    fine=trim_before(state.fine, int(math.floor(lo / state.fine.step_deg))),
                    grid=trim_before(state.grid, int(math.floor(lo / state.grid.step_deg))))
    return state, CyclesOut(tuple(ccs), tuple(ecs), tuple(skipped), tuple(fine_runs))


def _start(state: CyclesState, phase: float) -> CyclesState:
    cfg, n = state.config, state.n_cylinders
    origin = state.fine.first * state.fine.step_deg + phase
    start = cycle_start_deg(cfg.firing_tdc_deg)
    # the first cycles whose windows end after the first sample (reported if incomplete)
    next_k = tuple(math.floor((origin - state.tdc_deg[c] - 360.0) / CYCLE_DEG) + 1
                   for c in range(n))
    next_engine = math.floor((origin - start - CYCLE_DEG) / CYCLE_DEG) + 1
    return evolve(state, phase_deg=phase, origin_deg=origin, next_k=next_k,
                   next_engine=next_engine)


def _resolve_pegging(state: CyclesState, n_channels: int) -> CyclesState:
    """Check the traces' channel count; resolve ``pegging_method = "auto"``."""
    n = state.n_cylinders
    if n_channels not in (n, n + 1):
        raise ValueError(f"pressure traces have {n_channels} channels, expected the {n} indicated cylinders "
                         f"{list(state.cylinders)} (+ the manifold)")
    has_manifold = n_channels == n + 1
    method = state.pegging
    if method == "auto":
        return evolve(state, pegging="manifold" if has_manifold else "polytropic")
    if method == "exhaust" and state.config.exhaust_from_channel and not has_manifold:
        raise ValueError("exhaust pegging on the recorded exhaust pressure: the traces have no p_exh column")
    if method == "manifold" and not has_manifold:
        raise ValueError("pegging_method 'manifold' needs the manifold pressure (p_man), which is not recorded; "
                         "use 'polytropic' (a fit on compression) or 'fixed' (intake_bdc_bar at intake BDC)")
    return state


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
    adopted = (adopt_fine_store(fine, pressure.fine_store, pressure.fine) if pressure.fine_store is not None
               else None)
    if adopted is not None:
        fine = adopted
    else:
        for tr in pressure.fine:
            fine = put_trace(fine, tr)
    for tr in pressure.grid:
        grid = put_trace(grid, tr)
    state = evolve(state, fine=fine, grid=grid)
    if fine.length:
        state = _resolve_pegging(state, fine.store.shape[0])
    if not state.next_k:
        if fine.length == 0:
            return state, CyclesOut()
        phase = state.phase_deg
        if phase is None and state.config.phase_from == "pressure":
            phase = detect_phase(state)
        if phase is None:
            return state, CyclesOut()
        state = _start(state, phase)
    return _advance(state, final=False)


def cycles_flush(state: CyclesState) -> tuple[CyclesState, CyclesOut]:
    """End of record: produce what can be, report the cycles left unfinished."""
    if not state.next_k:
        return state, CyclesOut()
    assert state.phase_deg is not None  # next_k is set once the phase is decided
    state = evolve(state, end_deg=state.fine.end * state.fine.step_deg + state.phase_deg)
    state, out = _advance(state, final=True)
    return state, out
