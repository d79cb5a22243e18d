"""Crank kinematics on a uniform crank-angle grid, calibrated and order-filtered.

Each fine-track edge sits at its calibrated angle ``360 r + mark_deg[k]``; a local
cubic through these (angle, time) nodes gives the time at every grid angle. Velocity is
the central difference ``2 step / (T[j+1] - T[j-1])`` and acceleration the central
difference of the half-step velocities, both then low-passed by the zero-phase order
filter (Chebyshev II, 8 poles, 30 dB, 18th order).

A run of consecutive valid revolutions forms a *segment*. A flagged revolution ends
the segment: its grid points are never produced, and the filter starts afresh after it.

Stage contract: ``kinematics_step(state, revolutions) -> (state, [CrankGrid, ...])`` and
``kinematics_flush(state)`` at the end of a record; pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from .calibration import EncoderCalibration
from .interp import _lagrange4_grid
from .order_filter import (
    ZeroPhaseState,
    order_filter_sos,
    zero_phase_flush,
    zero_phase_init,
    zero_phase_step_pair,
)
from .revolutions import Revolutions
from .state import evolve


@dataclass(frozen=True)
class CrankGrid:
    """Kinematics of one stretch of the uniform grid (trigger frame angles).

    Sample ``i`` is at crank angle ``(first_index + i) * step_deg`` counted from the
    start trigger. ``omega_rad_s`` / ``alpha_rad_s2`` are order-filtered; the ``_raw``
    arrays are the unfiltered finite differences.
    """

    segment: int
    first_index: int
    step_deg: float
    t_s: np.ndarray
    omega_rad_s: np.ndarray
    alpha_rad_s2: np.ndarray
    omega_raw_rad_s: np.ndarray
    alpha_raw_rad_s2: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def theta_deg(self) -> np.ndarray:
        return (self.first_index + np.arange(len(self))) * self.step_deg


def _empty():
    return np.zeros(0)


@dataclass(frozen=True)
class KinematicsState:
    """Everything the stage carries between revolutions."""

    mark_deg: np.ndarray
    step_deg: float
    timebase_hz: float
    filter_proto: ZeroPhaseState
    segment: int = -1
    last_rev: int = -2
    node_theta: np.ndarray = field(default_factory=_empty)
    node_t: np.ndarray = field(default_factory=_empty)
    next_grid: int = 0  # next grid index whose time is to be computed
    tail_t: np.ndarray = field(default_factory=_empty)  # last grid times (for the differences)
    tail_first: int = 0  # grid index of tail_t[0]
    zp_omega: ZeroPhaseState | None = None
    zp_alpha: ZeroPhaseState | None = None
    pending_t: np.ndarray = field(default_factory=_empty)  # grid times awaiting filtered values
    pending_raw_w: np.ndarray = field(default_factory=_empty)
    pending_raw_a: np.ndarray = field(default_factory=_empty)
    pending_first: int = 0
    excluded: tuple = ()


def kinematics_init(calibration: EncoderCalibration | None = None, *, ppr: int = 360, step_deg: float = 1.0,
                    timebase_hz: float = 80e6) -> KinematicsState:
    """Fresh state; ``calibration`` None means nominal (uncalibrated) mark angles."""
    cal = calibration or EncoderCalibration.nominal(ppr)
    per_rev = 360.0 / step_deg
    if abs(per_rev - round(per_rev)) > 1e-9:
        raise ValueError(f"step_deg must divide 360, got {step_deg}")
    sos = order_filter_sos(int(round(per_rev)))
    return KinematicsState(np.asarray(cal.mark_deg, dtype=np.float64), float(step_deg), float(timebase_hz),
                           zero_phase_init(sos))


def _differences(tail_t: np.ndarray, step_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration at the interior points of a run of grid times (the NumPy
    reference of :func:`_grid_times_and_differences`)."""
    dt_half = np.diff(tail_t)
    w_half = step_rad / dt_half
    omega = 2.0 * step_rad / (tail_t[2:] - tail_t[:-2])
    alpha = np.diff(w_half) / (0.5 * (tail_t[2:] - tail_t[:-2]))
    return omega, alpha


@numba.njit(cache=True, nogil=True)
def _grid_times_and_differences(node_th, node_t, first_grid, n_new, step, step_rad, tail_in, tail, omega, alpha):
    """Grid times of ``first_grid .. first_grid + n_new - 1`` appended to ``tail_in`` into
    ``tail``, and the raw velocity and acceleration at its interior points: the
    arithmetic of :func:`_lagrange4_grid` and :func:`_differences`."""
    n_tail = tail_in.shape[0]
    for i in range(n_tail):
        tail[i] = tail_in[i]
    _lagrange4_grid(node_th, node_t, first_grid, step, tail[n_tail:])
    for i in range(omega.shape[0]):
        span = tail[i + 2] - tail[i]
        omega[i] = 2.0 * step_rad / span
        alpha[i] = (step_rad / (tail[i + 2] - tail[i + 1]) - step_rad / (tail[i + 1] - tail[i])) / (0.5 * span)


def _filter_and_emit(state: KinematicsState, t: np.ndarray, w_raw: np.ndarray, a_raw: np.ndarray, first: int,
                     flush: bool = False) -> tuple[KinematicsState, CrankGrid | None]:
    """Push raw samples through both filters; return new state and a CrankGrid (or None)."""
    pend_t = np.concatenate((state.pending_t, t))
    pend_w = np.concatenate((state.pending_raw_w, w_raw))
    pend_a = np.concatenate((state.pending_raw_a, a_raw))
    assert state.zp_omega is not None and state.zp_alpha is not None  # set when a segment starts
    (zp_w, w), (zp_a, a) = zero_phase_step_pair(state.zp_omega, state.zp_alpha, w_raw, a_raw)
    if flush:
        zp_w, w2 = zero_phase_flush(zp_w)
        zp_a, a2 = zero_phase_flush(zp_a)
        w, a = np.concatenate((w, w2)), np.concatenate((a, a2))
    n = w.shape[0]
    grid = None
    if n:
        grid = CrankGrid(state.segment, state.pending_first, state.step_deg, pend_t[:n], w, a, pend_w[:n], pend_a[:n])
    state = evolve(state, zp_omega=zp_w, zp_alpha=zp_a, pending_t=pend_t[n:], pending_raw_w=pend_w[n:],
                    pending_raw_a=pend_a[n:], pending_first=state.pending_first + n)
    return state, grid


def _end_segment(state: KinematicsState, outputs: list) -> KinematicsState:
    if state.segment < 0 or state.zp_omega is None:
        return state
    state, grid = _filter_and_emit(state, _empty(), _empty(), _empty(), 0, flush=True)
    if grid is not None:
        outputs.append(grid)
    return state


def kinematics_step(state: KinematicsState, revs: Revolutions) -> tuple[KinematicsState, list]:
    """Add completed revolutions; return the new state and the CrankGrid pieces finished.

    Each run of consecutive valid revolutions is handled in one go (the grid times and
    the filters do not depend on how the nodes arrive, so this equals one revolution at
    a time).
    """
    outputs: list = []
    step = state.step_deg
    step_rad = math.radians(step)
    for r, last_r, theta, t in revs.runs(state.mark_deg, state.timebase_hz):
        if theta is None:  # a flagged revolution
            state = _end_segment(state, outputs)
            state = evolve(state, last_rev=-2, excluded=state.excluded + ((r, revs.reasons_for(r)),))
            continue
        assert t is not None  # None together with theta
        if r != state.last_rev + 1 or state.last_rev == -2:  # start a new segment (-2: none yet, or flagged)
            state = _end_segment(state, outputs)
            first_grid = int(math.ceil(theta[1] / step))
            state = evolve(state, segment=state.segment + 1, node_theta=theta, node_t=t, next_grid=first_grid,
                            tail_t=_empty(), tail_first=first_grid, pending_first=first_grid + 1,
                            pending_t=_empty(), pending_raw_w=_empty(), pending_raw_a=_empty(),
                            zp_omega=state.filter_proto, zp_alpha=state.filter_proto, last_rev=last_r)
        else:
            state = evolve(state, node_theta=np.concatenate((state.node_theta, theta)),
                            node_t=np.concatenate((state.node_t, t)), last_rev=last_r)
        nodes_th, nodes_t = state.node_theta, state.node_t
        last_grid = int(math.floor(nodes_th[-2] / step - 1e-9))  # strictly below the 2nd-last node
        if last_grid < state.next_grid:
            continue
        n_new = last_grid + 1 - state.next_grid
        n_tail = state.tail_t.shape[0]
        tail = np.empty(n_tail + n_new)
        n_diff = max(n_tail + n_new - 2, 0)
        w_raw, a_raw = np.empty(n_diff), np.empty(n_diff)
        _grid_times_and_differences(nodes_th, nodes_t, state.next_grid, n_new, step, step_rad, state.tail_t,
                                    tail, w_raw, a_raw)
        keep = max(int(np.searchsorted(nodes_th, last_grid * step)) - 2, 0)
        if n_diff:
            state = evolve(state, tail_t=tail[-2:], tail_first=state.tail_first + n_diff,
                           node_theta=nodes_th[keep:], node_t=nodes_t[keep:], next_grid=last_grid + 1)
            state, grid = _filter_and_emit(state, tail[1:-1], w_raw, a_raw, 0)
            if grid is not None:
                outputs.append(grid)
        else:
            state = evolve(state, tail_t=tail, node_theta=nodes_th[keep:], node_t=nodes_t[keep:],
                           next_grid=last_grid + 1)
    return state, outputs


def kinematics_flush(state: KinematicsState) -> tuple[KinematicsState, list]:
    """End of record: finish the filters of the open segment."""
    outputs: list = []
    state = _end_segment(state, outputs)
    return evolve(state, segment=state.segment, zp_omega=None, zp_alpha=None), outputs
