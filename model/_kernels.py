"""Numba kernels of the trainers: one RTRL/RAGD step and the presentation loop.

Arrays only, no Python objects. The public wrappers live in :mod:`crankpress.model.ragd`
and :mod:`crankpress.model.baselines`. Notation (docs/method.md section 7): ``x`` regressor,
``h`` hidden activations, ``hp = h (1 - h)`` their slopes, ``c_k = sum_j V_j hp_j
W[j, fb + k - 1]`` the sensitivity of ``y(t)`` to ``y(t-k)``; ``DV``, ``DW`` ring buffers
of the last ``l`` total derivatives ``dy/dV``, ``dy/dW``; ``pos`` the ring slot of
``y(t-1)``. Internally the W ring is used flattened, ``DW2 = DW.reshape(l + 1, n m)``.
"""

from __future__ import annotations

import math

import numpy as np

from crankpress.model._jit import njit, njit_inline
from crankpress.model.narx import _forward, _push_inputs, _push_output

# indices into the float hyperparameter vector ``hyp``
H_ALPHA_V, H_ALPHA_W, H_MU_V, H_MU_W, H_EPS_SWITCH, H_DEAD_ZONE, H_JAC_CLIP = range(7)
N_HYP = 7
# indices into the per-presentation statistics vector ``stats``
S_SSE, S_N_UPDATES, S_N_RTRL_V, S_N_RTRL_W, S_MAX_JAC, S_N_CLIPPED = range(6)
N_STATS = 6


@njit_inline
def _feedback_sensitivity(WT, V, hp, a, fb, l_fb, c):
    """``a[j] = V_j hp_j`` and ``c[k-1] = dy(t)/dy(t-k)`` at fixed weights."""
    m = WT.shape[1]
    for j in range(m):
        a[j] = V[j + 1] * hp[j]
    for k in range(l_fb):
        acc = 0.0
        for j in range(m):
            acc += a[j] * WT[fb + k, j]
        c[k] = acc


@njit_inline
def _rtrl_step(WT, x, h, a, c, l_fb, DV, DW2, pos, clip, G):
    """Total derivatives of ``y(t)`` into the ring slot after ``pos``.

    ``dy/dtheta = direct + sum_k c_k dy(t-k)/dtheta`` with ``direct = [1, h]`` for V and
    ``a_j x_q`` for W (``WT`` layout (n, m)). Ring of ``l + 1`` slots; slot ``pos`` holds
    ``y(t-1)``. ``DW2`` is the W ring flattened to ``(l + 1, n m)`` (index ``q m + j``),
    so the recurrence runs as a few long contiguous loops: the direct part ``G = x (x) a``
    (flat scratch, kept for the BP update) plus the stored derivatives, three ring slots
    per pass (one load/store of the new slot per three products). The three dot
    products come from one more pass. Only the first ``l_fb`` sensitivities are used (0 = BP).

    Returns
    -------
    new : int
        Slot now holding ``dy(t)/dtheta``.
    dd_v, dt_v, tt_v, dd_w, dt_w, tt_w : float
        ``|direct|^2``, ``direct . total`` and ``|total|^2`` for V and W (after clipping).
    clipped : bool
    norm : float
        Norm of the total derivative before clipping.
    """
    n, m = WT.shape
    nm = n * m
    n_slots = DV.shape[0]
    new = (pos + 1) % n_slots
    # V: direct [1, h]
    DV[new, 0] = 1.0
    for j in range(m):
        DV[new, j + 1] = h[j]
    for k in range(l_fb):
        sl = (pos - k) % n_slots
        ck = c[k]
        for i in range(m + 1):
            DV[new, i] += ck * DV[sl, i]
    dd_v = 1.0
    dt_v = DV[new, 0]
    tt_v = 0.0
    for j in range(m):
        dd_v += h[j] * h[j]
        dt_v += h[j] * DV[new, j + 1]
    for i in range(m + 1):
        tt_v += DV[new, i] * DV[new, i]
    # W: direct G[q m + j] = a_j x_q
    for q in range(n):
        xq = x[q]
        for j in range(m):
            G[q * m + j] = a[j] * xq
    D = DW2[new]
    if l_fb == 0:
        for i in range(nm):
            D[i] = G[i]
    k = 0
    first = True
    while k < l_fb:
        s0 = DW2[(pos - k) % n_slots]
        c0 = c[k]
        src = G if first else D
        if k + 2 < l_fb:
            s1 = DW2[(pos - k - 1) % n_slots]
            s2 = DW2[(pos - k - 2) % n_slots]
            c1, c2 = c[k + 1], c[k + 2]
            for i in range(nm):
                D[i] = src[i] + c0 * s0[i] + c1 * s1[i] + c2 * s2[i]
            k += 3
        elif k + 1 < l_fb:
            s1 = DW2[(pos - k - 1) % n_slots]
            c1 = c[k + 1]
            for i in range(nm):
                D[i] = src[i] + c0 * s0[i] + c1 * s1[i]
            k += 2
        else:
            for i in range(nm):
                D[i] = src[i] + c0 * s0[i]
            k += 1
        first = False
    dd_w = 0.0
    dt_w = 0.0
    tt_w = 0.0
    for i in range(nm):
        g = G[i]
        tot = D[i]
        dd_w += g * g
        dt_w += g * tot
        tt_w += tot * tot
    clipped = False
    norm = math.sqrt(tt_v + tt_w)
    if clip > 0.0 and norm > clip:
        clipped = True
        f = clip / norm
        for i in range(m + 1):
            DV[new, i] *= f
        for i in range(nm):
            D[i] *= f
        dt_v *= f
        dt_w *= f
        tt_v *= f * f
        tt_w *= f * f
    return new, dd_v, dt_v, tt_v, dd_w, dt_w, tt_w, clipped, norm


@njit
def _ragd_presentation(WT, V, us, ds, x, DV, DW, pos_arr, hyp, teacher_forced,
                       WT_sum, V_sum, stats):
    """Present one block (T samples) once, updating weights sample by sample.

    ``WT`` is the transposed hidden weight matrix (n, m). ``x``, ``DV``, ``DW``,
    ``pos_arr[0]``, ``WT``, ``V`` carry over between calls. ``WT_sum``/``V_sum``
    accumulate the weights after every step (for the epoch's time average). With
    ``teacher_forced`` the measured target is fed back and only the direct (BP)
    gradient is used (series-parallel training).
    """
    n, m = WT.shape
    n_inputs = us.shape[1]
    l_out = DV.shape[0] - 1
    fb = n - l_out
    d = (fb - 1) // n_inputs - 1
    l_fb = 0 if teacher_forced else l_out
    s = np.empty(m)
    h = np.empty(m)
    hp = np.empty(m)
    a = np.empty(m)
    c = np.zeros(l_out)
    G = np.empty(n * m)
    DW2 = DW.reshape(DW.shape[0], n * m)
    WT2 = WT.reshape(n * m)
    WT_sum2 = WT_sum.reshape(n * m)
    alpha_v, alpha_w = hyp[H_ALPHA_V], hyp[H_ALPHA_W]
    mu_v, mu_w = hyp[H_MU_V], hyp[H_MU_W]
    eps, dz, clip = hyp[H_EPS_SWITCH], hyp[H_DEAD_ZONE], hyp[H_JAC_CLIP]
    pos = pos_arr[0]
    for t in range(us.shape[0]):
        _push_inputs(x, us[t], n_inputs, d)
        y = _forward(WT, V, x, s, h)
        for j in range(m):
            hp[j] = h[j] * (1.0 - h[j])
        e = ds[t] - y
        stats[S_SSE] += e * e
        _feedback_sensitivity(WT, V, hp, a, fb, l_fb, c)
        pos, dd_v, dt_v, tt_v, dd_w, dt_w, tt_w, clipped, norm = _rtrl_step(
            WT, x, h, a, c, l_fb, DV, DW2, pos, clip, G)
        if norm > stats[S_MAX_JAC]:
            stats[S_MAX_JAC] = norm
        if clipped:
            stats[S_N_CLIPPED] += 1.0
        if abs(e) > dz:
            stats[S_N_UPDATES] += 1.0
            rtrl_v = dt_v >= eps * dd_v
            rtrl_w = dt_w >= eps * dd_w
            kv = alpha_v * e / max(mu_v * (tt_v if rtrl_v else dd_v), 1.0)
            kw = alpha_w * e / max(mu_w * (tt_w if rtrl_w else dd_w), 1.0)
            if rtrl_v:
                stats[S_N_RTRL_V] += 1.0
                for i in range(m + 1):
                    V[i] += kv * DV[pos, i]
            else:
                V[0] += kv
                for j in range(m):
                    V[j + 1] += kv * h[j]
            if rtrl_w:
                stats[S_N_RTRL_W] += 1.0
            g = DW2[pos] if rtrl_w else G
            # update and running sum in one pass
            for i in range(n * m):
                w = WT2[i] + kw * g[i]
                WT2[i] = w
                WT_sum2[i] += w
        else:
            for i in range(n * m):
                WT_sum2[i] += WT2[i]
        for i in range(m + 1):
            V_sum[i] += V[i]
        _push_output(x, ds[t] if teacher_forced else y, fb, l_out)
    pos_arr[0] = pos


@njit
def _closed_loop_derivatives(WT, V, us, x, DV, DW, y_out, dV_out, dWT_out):
    """Fixed-weight closed loop with RTRL total derivatives of every output.

    ``dV_out[t] = dy(t)/dV`` (T, m + 1) and ``dWT_out[t] = dy(t)/dW^T`` (T, n, m).
    """
    n, m = WT.shape
    n_inputs = us.shape[1]
    l_out = DV.shape[0] - 1
    fb = n - l_out
    d = (fb - 1) // n_inputs - 1
    s = np.empty(m)
    h = np.empty(m)
    hp = np.empty(m)
    a = np.empty(m)
    c = np.empty(l_out)
    G = np.empty(n * m)
    DW2 = DW.reshape(DW.shape[0], n * m)
    pos = 0
    for t in range(us.shape[0]):
        _push_inputs(x, us[t], n_inputs, d)
        y = _forward(WT, V, x, s, h)
        for j in range(m):
            hp[j] = h[j] * (1.0 - h[j])
        _feedback_sensitivity(WT, V, hp, a, fb, l_out, c)
        pos = _rtrl_step(WT, x, h, a, c, l_out, DV, DW2, pos, 0.0, G)[0]
        dV_out[t] = DV[pos]
        dWT_out[t] = DW[pos]
        y_out[t] = y
        _push_output(x, y, fb, l_out)
