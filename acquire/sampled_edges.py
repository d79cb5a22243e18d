"""Edges of a time-sampled pulse or tooth signal, with hysteresis and sub-sample timing.

Many test beds sample the encoder's pulse trains or a tooth-wheel pickup (Hall or
inductive) as an ordinary analogue channel. :func:`extract_edges` finds its rising (or
falling) edges: an edge is armed once the signal has been at or below ``low`` and fires
when it reaches ``high``; its time is the last crossing of ``level`` (default midway)
before that, linearly interpolated between the two samples around it. Noise that wiggles
around ``level`` without reaching ``high`` cannot make extra edges.

:func:`find_gaps` marks the first tooth after each missing-tooth gap and
:func:`tooth_block` / :func:`counter_block` turn edge times into the same raw blocks the
counter and CAN paths produce (ticks of a stated timebase), so processing is unchanged.

The kernel carries its state between calls (``state`` in, state out), so a long
recording can be processed in chunks with the same result as in one piece.
"""

from __future__ import annotations

import numba
import numpy as np

from ..recording.blocks import CounterBlock, CounterKind, ToothBlock

__all__ = ["EdgeState", "extract_edges", "find_gaps", "tooth_block", "counter_block"]

# state vector: armed, pending crossing position (-1: none), previous sample, samples seen
_ARMED, _PENDING, _PREV, _SEEN = 0, 1, 2, 3


def EdgeState() -> np.ndarray:
    """Initial kernel state (not armed, nothing seen)."""
    return np.array([0.0, -1.0, 0.0, 0.0])


@numba.njit(cache=True)
def _rising_crossings(x, low, high, level, state, out):
    """Rising-edge positions (fractional global sample index) of ``x`` into ``out``.

    Returns the count; ``state`` is updated in place.
    """
    armed = state[_ARMED] > 0.5
    pending = state[_PENDING]
    prev = state[_PREV]
    seen = state[_SEEN]
    n_out = 0
    for i in range(x.shape[0]):
        v = x[i]
        g = seen + i
        if armed:
            if v < level:
                pending = -1.0
            elif pending < 0.0 and g > 0 and prev < level:
                pending = g - 1.0 + (level - prev) / (v - prev)
            if v >= high and pending >= 0.0:
                out[n_out] = pending
                n_out += 1
                armed = False
                pending = -1.0
        elif v <= low:
            armed = True
        prev = v
    state[_ARMED] = 1.0 if armed else 0.0
    state[_PENDING] = pending
    state[_PREV] = prev
    state[_SEEN] = seen + x.shape[0]
    return n_out


def extract_edges(x, sample_rate_hz: float, low: float, high: float, *, level=None,
                  falling: bool = False, t0_s: float = 0.0, state=None):
    """Edge times of a sampled signal.

    Parameters
    ----------
    x : array_like (n,)
        The samples (any real dtype; physical units or codes).
    sample_rate_hz : float
        Sample rate, Hz; sample ``i`` (counted over all chunks) is at ``t0_s + i / fs``.
    low, high : float
        Hysteresis thresholds (``low < high``), in the units of ``x``.
    level : float, optional
        Timing threshold, default ``(low + high) / 2``.
    falling : bool
        Falling instead of rising edges.
    t0_s : float
        Time of the first sample ever (chunk 0), s.
    state : ndarray, optional
        From the previous chunk (:func:`EdgeState` for the first); updated in place.

    Returns
    -------
    t_s : ndarray float64 (m,)
        Edge times, s.

    Examples
    --------
    A 1 kHz sine sampled at 100 kS/s rises through zero at ``(2 pi k - 0.3) / (2 pi 1e3)`` s;
    the edge times are interpolated between the samples around each crossing:

    >>> t = np.arange(1000) / 1e5
    >>> x = np.sin(2 * np.pi * 1e3 * t + 0.3)
    >>> extract_edges(x, 1e5, -0.5, 0.5)[:2]
    array([0.00095225, 0.00195225])
    """
    if not low < high:
        raise ValueError(f"hysteresis needs low < high, got low={low}, high={high}")
    if sample_rate_hz <= 0:
        raise ValueError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
    level = 0.5 * (low + high) if level is None else float(level)
    if not low <= level <= high:
        raise ValueError(f"level must lie in [low, high] = [{low}, {high}], got {level}")
    v = np.ascontiguousarray(np.asarray(x, dtype=np.float64).ravel())
    if falling:
        v, low, high, level = -v, -high, -low, -level
    if state is None:
        state = EdgeState()
    elif state.shape != (4,):
        raise ValueError(f"state must have shape (4,), got {state.shape}")
    out = np.empty(v.shape[0] // 2 + 2)
    n = _rising_crossings(v, float(low), float(high), float(level), state, out)
    return t0_s + out[:n] / float(sample_rate_hz)


def find_gaps(t_s, missing: int = 2, ratio: float | None = None) -> np.ndarray:
    """Flag the first tooth after each missing-tooth gap (uint8, 1 = after the gap).

    A tooth follows the gap when its period exceeds ``ratio`` times the previous
    period (default ``1 + missing / 2``: 2.0 for a 60-2 wheel whose gap period is 3x).
    The first tooth (no previous period) is never flagged.
    """
    t = np.asarray(t_s, dtype=np.float64)
    ratio = 1.0 + missing / 2.0 if ratio is None else ratio
    gap = np.zeros(t.shape[0], dtype=np.uint8)
    if t.shape[0] >= 3:
        p = np.diff(t)
        gap[2:] = p[1:] > ratio * p[:-1]
    return gap


def _ticks(t_s, timebase_hz, bits):
    return (np.floor(np.asarray(t_s) * timebase_hz).astype(np.int64) % (1 << bits)).astype(np.uint32)


def tooth_block(t_s, gap, *, channel="crank", teeth=60, missing=2, timer_hz=80e6, bits=32,
                first_tooth=0) -> ToothBlock:
    """A :class:`ToothBlock` from tooth edge times (s): ticks of a virtual ``timer_hz`` timer
    started at t = 0 (the resolution of the interpolated edges, not a conversion)."""
    t = np.asarray(t_s, dtype=np.float64)
    return ToothBlock(channel, float(timer_hz), int(bits), int(first_tooth),
                      _ticks(t, timer_hz, bits), np.asarray(gap, dtype=np.uint8), int(teeth),
                      int(missing), float(t[0]) if t.size else 0.0)


def counter_block(t_s, *, channel="deg", timebase_hz=80e6, bits=32, first_edge=0) -> CounterBlock:
    """An edge-timestamp :class:`CounterBlock` from encoder edge times (s)."""
    t = np.asarray(t_s, dtype=np.float64)
    return CounterBlock(channel, CounterKind.EDGE_TIMESTAMP, float(timebase_hz), int(bits),
                        int(first_edge), _ticks(t, timebase_hz, bits),
                        float(t[0]) if t.size else 0.0)
