"""Local cubic (4-point Lagrange) interpolation on non-uniform, increasing nodes.

Used both ways round: crank time at given angles (kinematics on a uniform angle grid)
and crank angle at given times (mapping ADC samples to angle). Local, so a stream can be
interpolated block by block with two nodes of look-ahead.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _stencil(x, y, i):
    """Nodes ``x[i-1 .. i+2]`` and the weights ``y_k / prod_{l != k}(x_k - x_l)`` of their cubic."""
    x0, x1, x2, x3 = x[i - 1], x[i], x[i + 1], x[i + 2]
    w0 = y[i - 1] / ((x0 - x1) * (x0 - x2) * (x0 - x3))
    w1 = y[i] / ((x1 - x0) * (x1 - x2) * (x1 - x3))
    w2 = y[i + 1] / ((x2 - x0) * (x2 - x1) * (x2 - x3))
    w3 = y[i + 2] / ((x3 - x0) * (x3 - x1) * (x3 - x2))
    return x0, x1, x2, x3, w0, w1, w2, w3


@numba.njit(cache=True, nogil=True)
def _cubic_at(v, x0, x1, x2, x3, w0, w1, w2, w3):
    """The cubic of a :func:`_stencil` at ``v`` (products only, no division)."""
    a, b, c, d = v - x0, v - x1, v - x2, v - x3
    return (b * c) * (d * w0 + a * w3) + (a * d) * (c * w1 + b * w2)


@numba.njit(cache=True, nogil=True)
def _lagrange4(x, y, q, out):
    """``out[j]`` = cubic through the 4 nodes around ``q[j]``; ``q`` sorted within
    ``[x[1], x[-2]]`` (outside it the nearest 4 nodes extrapolate).

    Per stencil the weights ``y_i / prod_{k != i}(x_i - x_k)`` are computed once (many
    queries share a stencil), so a query costs products only, no division.
    """
    n = x.shape[0]
    i = 1
    cached = -1
    x0 = x1 = x2 = x3 = w0 = w1 = w2 = w3 = 0.0
    for j in range(q.shape[0]):
        v = q[j]
        while i < n - 3 and x[i + 1] <= v:
            i += 1
        if i != cached:
            x0, x1, x2, x3, w0, w1, w2, w3 = _stencil(x, y, i)
            cached = i
        out[j] = _cubic_at(v, x0, x1, x2, x3, w0, w1, w2, w3)


@numba.njit(cache=True, nogil=True)
def _lagrange4_grid(x, y, j0, step, out):
    """:func:`_lagrange4` at the uniform grid ``q_j = (j0 + j) * step``, ``j < out.shape[0]``
    (the queries computed in the loop instead of read from an array; the same values)."""
    n = x.shape[0]
    i = 1
    cached = -1
    x0 = x1 = x2 = x3 = w0 = w1 = w2 = w3 = 0.0
    for j in range(out.shape[0]):
        v = (j0 + j) * step
        while i < n - 3 and x[i + 1] <= v:
            i += 1
        if i != cached:
            x0, x1, x2, x3, w0, w1, w2, w3 = _stencil(x, y, i)
            cached = i
        out[j] = _cubic_at(v, x0, x1, x2, x3, w0, w1, w2, w3)


def lagrange4(x: np.ndarray, y: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Interpolate ``y(x)`` at sorted ``q`` with local cubics (needs >= 4 nodes)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64)
    if x.shape[0] < 4:
        raise ValueError(f"lagrange4 needs at least 4 nodes, got {x.shape[0]}")
    out = np.empty(q.shape[0])
    _lagrange4(x, y, q, out)
    return out
