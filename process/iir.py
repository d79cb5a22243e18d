"""Numba kernels for second-order-section IIR filtering (forward and backward).

The same arithmetic as ``scipy.signal.sosfilt`` (transposed direct form II), so a
forward pass matches scipy to rounding and is bit-exact across any split of the input
when the state is carried over.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _sosfilt_forward(sos, x, zi, y):
    """Filter ``x`` into ``y`` (same length) from state ``zi`` (n_sections, 2), updated in place."""
    n_sections = sos.shape[0]
    for i in range(x.shape[0]):
        v = x[i]
        for s in range(n_sections):
            b0, b1, b2 = sos[s, 0], sos[s, 1], sos[s, 2]
            a1, a2 = sos[s, 4], sos[s, 5]
            out = b0 * v + zi[s, 0]
            zi[s, 0] = b1 * v - a1 * out + zi[s, 1]
            zi[s, 1] = b2 * v - a2 * out
            v = out
        y[i] = v


@numba.njit(cache=True)
def _sosfilt_backward(sos, x, zi_unit, start, stop, y):
    """Filter ``x[start:stop]`` backwards (time-reversed) into ``y[0:stop-start]``.

    The state starts at ``zi_unit * x[stop - 1]`` (steady state for a constant input equal
    to the last sample), the way ``sosfiltfilt`` starts each pass.
    """
    n_sections = sos.shape[0]
    zi = zi_unit * x[stop - 1]
    for i in range(stop - 1, start - 1, -1):
        v = x[i]
        for s in range(n_sections):
            b0, b1, b2 = sos[s, 0], sos[s, 1], sos[s, 2]
            a1, a2 = sos[s, 4], sos[s, 5]
            out = b0 * v + zi[s, 0]
            zi[s, 0] = b1 * v - a1 * out + zi[s, 1]
            zi[s, 1] = b2 * v - a2 * out
            v = out
        y[i - start] = v


@numba.njit(cache=True)
def _backward_segments(sos, x, zi_unit, segment, lookahead, n_segments, out):
    """Backward pass of ``n_segments`` consecutive segments of ``x``, each started
    ``lookahead`` samples past its end; segment ``j`` fills ``out[j*segment:(j+1)*segment]``."""
    scratch = np.empty(segment + lookahead)
    for j in range(n_segments):
        start = j * segment
        _sosfilt_backward(sos, x, zi_unit, start, start + segment + lookahead, scratch)
        out[start:start + segment] = scratch[:segment]


def sosfilt(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Causal SOS filter: ``(y, zf)``, like ``scipy.signal.sosfilt(sos, x, zi=zi)``."""
    sos = np.ascontiguousarray(sos, dtype=np.float64)
    x = np.ascontiguousarray(x, dtype=np.float64)
    zf = np.array(zi, dtype=np.float64, copy=True)
    if zf.shape != (sos.shape[0], 2):
        raise ValueError(f"zi must have shape {(sos.shape[0], 2)}, got {zf.shape}")
    y = np.empty_like(x)
    _sosfilt_forward(sos, x, zf, y)
    return y, zf
