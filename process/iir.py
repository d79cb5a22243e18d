"""Numba kernels for second-order-section IIR filtering (forward and backward).

The same arithmetic as ``scipy.signal.sosfilt`` (transposed direct form II), so a
forward pass matches scipy to rounding and is bit-exact across any split of the input
when the state is carried over.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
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


@numba.njit(cache=True, nogil=True)
def _sosfilt_forward_pair(sos, x1, x2, zi1, zi2, y1, y2):
    """:func:`_sosfilt_forward` of two signals of equal length through the same filter at
    once (two independent recursions: one alone is bound by its latency); the same
    arithmetic per signal."""
    n_sections = sos.shape[0]
    for i in range(x1.shape[0]):
        v, u = x1[i], x2[i]
        for s in range(n_sections):
            b0, b1, b2 = sos[s, 0], sos[s, 1], sos[s, 2]
            a1, a2 = sos[s, 4], sos[s, 5]
            out_v = b0 * v + zi1[s, 0]
            out_u = b0 * u + zi2[s, 0]
            zi1[s, 0] = b1 * v - a1 * out_v + zi1[s, 1]
            zi2[s, 0] = b1 * u - a1 * out_u + zi2[s, 1]
            zi1[s, 1] = b2 * v - a2 * out_v
            zi2[s, 1] = b2 * u - a2 * out_u
            v, u = out_v, out_u
        y1[i] = v
        y2[i] = u


@numba.njit(cache=True, nogil=True)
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


@numba.njit(cache=True, nogil=True)
def _backward_segments(sos, x, zi_unit, segment, lookahead, n_segments, out):
    """Backward pass of ``n_segments`` consecutive segments of ``x``, each started
    ``lookahead`` samples past its end; segment ``j`` fills ``out[j*segment:(j+1)*segment]``.

    The segments are independent: four at a time run in lockstep (four independent
    recursions fill the pipeline where one is bound by its latency), each with exactly
    the arithmetic of :func:`_sosfilt_backward`.
    """
    n_sections = sos.shape[0]
    span = segment + lookahead
    z = np.empty((n_sections, 2, 4))
    j = 0
    while j + 4 <= n_segments:
        s0, s1, s2, s3 = j * segment, (j + 1) * segment, (j + 2) * segment, (j + 3) * segment
        for lane, start in enumerate((s0, s1, s2, s3)):
            last = x[start + span - 1]
            for s in range(n_sections):
                z[s, 0, lane] = zi_unit[s, 0] * last
                z[s, 1, lane] = zi_unit[s, 1] * last
        for i in range(span - 1, -1, -1):
            v0, v1, v2, v3 = x[s0 + i], x[s1 + i], x[s2 + i], x[s3 + i]
            for s in range(n_sections):
                b0, b1, b2 = sos[s, 0], sos[s, 1], sos[s, 2]
                a1, a2 = sos[s, 4], sos[s, 5]
                o0 = b0 * v0 + z[s, 0, 0]
                o1 = b0 * v1 + z[s, 0, 1]
                o2 = b0 * v2 + z[s, 0, 2]
                o3 = b0 * v3 + z[s, 0, 3]
                z[s, 0, 0] = b1 * v0 - a1 * o0 + z[s, 1, 0]
                z[s, 0, 1] = b1 * v1 - a1 * o1 + z[s, 1, 1]
                z[s, 0, 2] = b1 * v2 - a1 * o2 + z[s, 1, 2]
                z[s, 0, 3] = b1 * v3 - a1 * o3 + z[s, 1, 3]
                z[s, 1, 0] = b2 * v0 - a2 * o0
                z[s, 1, 1] = b2 * v1 - a2 * o1
                z[s, 1, 2] = b2 * v2 - a2 * o2
                z[s, 1, 3] = b2 * v3 - a2 * o3
                v0, v1, v2, v3 = o0, o1, o2, o3
            if i < segment:
                out[s0 + i] = v0
                out[s1 + i] = v1
                out[s2 + i] = v2
                out[s3 + i] = v3
        j += 4
    scratch = np.empty(span)
    for k in range(j, n_segments):  # the last few, one at a time
        start = k * segment
        _sosfilt_backward(sos, x, zi_unit, start, start + span, scratch)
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
