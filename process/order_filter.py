"""Zero-phase order filter: Chebyshev type II low-pass run forward and backward.

The paper low-passes crank velocity and acceleration with an 8-pole Chebyshev type II
filter, 30 dB stopband, cut off at the 18th engine order, run forward and backward
(Matlab ``filtfilt``). On a uniform crank-angle grid with N samples per revolution the
cut-off is the fixed normalised frequency ``18 / (N / 2)``, whatever the speed.

Offline, :func:`order_filter_offline` is ``scipy.signal.sosfiltfilt``. Streaming,
:func:`zero_phase_step` carries the forward state and computes the backward pass per
fixed segment of ``segment`` samples from ``lookahead`` samples beyond the segment's end,
starting there from the steady state. The backward pass forgets its start within
``lookahead`` samples (chosen from the filter's impulse response), so the streaming
output matches ``sosfiltfilt`` away from the record's ends to better than ``tol`` of the
signal scale; segments sit on absolute sample indices, so the output does not depend on
how the input is split into blocks. Latency: up to ``segment + lookahead`` samples.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .design_cache import design, design_array
from .iir import _backward_segments, _sosfilt_backward, _sosfilt_forward, _sosfilt_forward_pair
from .state import evolve

#: Paper's filter: poles, stopband attenuation (dB), cut-off engine order.
ORDER_FILTER_POLES, ORDER_FILTER_STOP_DB, ORDER_FILTER_CUTOFF_ORDER = 8, 30.0, 18.0


def order_filter_sos(samples_per_rev: int, cutoff_order: float = ORDER_FILTER_CUTOFF_ORDER,
                     poles: int = ORDER_FILTER_POLES, stop_db: float = ORDER_FILTER_STOP_DB) -> np.ndarray:
    """SOS coefficients of the order filter for a grid of ``samples_per_rev`` per revolution."""
    return _order_filter_sos(int(samples_per_rev), float(cutoff_order), int(poles), float(stop_db)).copy()


@functools.lru_cache(maxsize=32)
def _order_filter_sos(samples_per_rev: int, cutoff_order: float, poles: int, stop_db: float) -> np.ndarray:
    wn = cutoff_order / (samples_per_rev / 2.0)
    if not 0 < wn < 1:
        raise ValueError(f"cut-off order {cutoff_order} needs more than {2 * cutoff_order:g} samples per revolution")
    return design_array("order_filter_sos", {"poles": poles, "stop_db": stop_db, "wn": wn},
                        lambda: _cheby2_sos(poles, stop_db, wn))


def _cheby2_sos(poles: int, stop_db: float, wn: float) -> np.ndarray:
    import scipy.signal  # only on a design cache miss (.design_cache)

    return np.asarray(scipy.signal.cheby2(poles, stop_db, wn, output="sos"), dtype=np.float64)


def lookahead_for(sos: np.ndarray, tol: float = 1e-9) -> int:
    """Samples after which the filter's impulse response has decayed below ``tol`` of its peak."""
    import scipy.signal

    n = 256
    while True:
        impulse = np.zeros(n)
        impulse[0] = 1.0
        h = np.abs(scipy.signal.sosfilt(sos, impulse))
        above = np.nonzero(h > tol * h.max())[0]
        if above[-1] < n // 2:
            return int(above[-1]) + 1
        n *= 2


def order_filter_offline(x: np.ndarray, samples_per_rev: int, **kwargs: Any) -> np.ndarray:
    """Whole-record zero-phase order filter (``scipy.signal.sosfiltfilt``)."""
    import scipy.signal

    return scipy.signal.sosfiltfilt(order_filter_sos(samples_per_rev, **kwargs), x)


@dataclass(frozen=True)
class ZeroPhaseState:
    """State of the streaming zero-phase filter (pass it back in; never mutated)."""

    sos: np.ndarray
    zi_unit: np.ndarray
    lookahead: int
    segment: int
    zi_forward: np.ndarray | None = None
    # forward output not yet finished by the backward pass
    pending: np.ndarray = field(default_factory=lambda: np.zeros(0))
    emitted: int = 0  # samples output so far


def zero_phase_init(sos: np.ndarray, lookahead: int | None = None, segment: int | None = None,
                    tol: float = 1e-9) -> ZeroPhaseState:
    """A fresh streaming state; ``lookahead`` defaults to :func:`lookahead_for` (sos, tol)."""
    sos = np.ascontiguousarray(sos, dtype=np.float64)
    zi_unit, auto_lookahead = _filter_constants(sos.tobytes(), sos.shape, tol)
    lookahead = auto_lookahead if lookahead is None else int(lookahead)
    segment = lookahead if segment is None else int(segment)
    return ZeroPhaseState(sos, zi_unit, lookahead, segment)


@functools.lru_cache(maxsize=32)
def _filter_constants(sos_bytes: bytes, shape: tuple, tol: float) -> tuple:
    """(``sosfilt_zi``, :func:`lookahead_for`) of a filter, computed once per filter and kept in the
    design cache (:mod:`.design_cache`, keyed by the coefficients' bits; read-only)."""
    sos = np.frombuffer(sos_bytes, dtype=np.float64).reshape(shape).copy()
    params = {"sos": [float(v).hex() for v in sos.ravel()], "shape": list(shape), "tol": tol}
    values = design("order_filter_constants", params, lambda: _filter_constants_scipy(sos, tol),
                    ("zi_unit", "lookahead"))
    return values["zi_unit"], int(values["lookahead"])


def _filter_constants_scipy(sos: np.ndarray, tol: float) -> dict:
    import scipy.signal  # only on a design cache miss (.design_cache)

    return {"zi_unit": np.ascontiguousarray(scipy.signal.sosfilt_zi(sos), dtype=np.float64),
            "lookahead": lookahead_for(sos, tol)}


def zero_phase_step(state: ZeroPhaseState, x: np.ndarray) -> tuple[ZeroPhaseState, np.ndarray]:
    """Feed samples ``x``; return the new state and the output samples now finished.

    Outputs are consecutive: their indices continue from ``state.emitted``.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.shape[0] == 0:
        return state, np.zeros(0)
    zi = state.zi_unit * x[0] if state.zi_forward is None else state.zi_forward.copy()
    forward = np.empty_like(x)
    _sosfilt_forward(state.sos, x, zi, forward)
    return _finish_backward(state, zi, forward)


def zero_phase_step_pair(
    state_a: ZeroPhaseState, state_b: ZeroPhaseState, xa: np.ndarray, xb: np.ndarray,
) -> tuple[tuple[ZeroPhaseState, np.ndarray], tuple[ZeroPhaseState, np.ndarray]]:
    """:func:`zero_phase_step` of two signals fed in step (the same filter, the same number
    of samples so far and now), their forward passes in one kernel: the same outputs.

    Returns ``(state_a, out_a), (state_b, out_b)``.
    """
    xa = np.ascontiguousarray(xa, dtype=np.float64)
    xb = np.ascontiguousarray(xb, dtype=np.float64)
    if (xa.shape != xb.shape or state_a.emitted != state_b.emitted or state_a.sos is not state_b.sos
            or state_a.pending.shape != state_b.pending.shape or state_a.segment != state_b.segment):
        return zero_phase_step(state_a, xa), zero_phase_step(state_b, xb)
    if xa.shape[0] == 0:
        return (state_a, np.zeros(0)), (state_b, np.zeros(0))
    za = state_a.zi_unit * xa[0] if state_a.zi_forward is None else state_a.zi_forward.copy()
    zb = state_b.zi_unit * xb[0] if state_b.zi_forward is None else state_b.zi_forward.copy()
    fa, fb = np.empty_like(xa), np.empty_like(xb)
    _sosfilt_forward_pair(state_a.sos, xa, xb, za, zb, fa, fb)
    return _finish_backward(state_a, za, fa), _finish_backward(state_b, zb, fb)


def _finish_backward(state: ZeroPhaseState, zi: np.ndarray,
                     forward: np.ndarray) -> tuple[ZeroPhaseState, np.ndarray]:
    """Append the forward output; run the backward pass of every segment now complete."""
    pending = np.concatenate((state.pending, forward))
    seg, look = state.segment, state.lookahead
    n_seg = max((pending.shape[0] - look) // seg, 0)
    out = np.empty(n_seg * seg)
    _backward_segments(state.sos, pending, state.zi_unit, seg, look, n_seg, out)
    pending = pending[n_seg * seg:].copy()
    return evolve(state, zi_forward=zi, pending=pending, emitted=state.emitted + out.shape[0]), out


def zero_phase_flush(state: ZeroPhaseState) -> tuple[ZeroPhaseState, np.ndarray]:
    """End of the record: finish every pending sample (backward from the last one)."""
    n = state.pending.shape[0]
    if n == 0:
        return state, np.zeros(0)
    y = np.empty(n)
    _sosfilt_backward(state.sos, state.pending, state.zi_unit, 0, n, y)
    return evolve(state, pending=np.zeros(0), emitted=state.emitted + n), y
