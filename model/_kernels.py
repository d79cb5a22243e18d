"""Numba kernels of the trainers: one RTRL/RAGD step and the presentation loop.

Arrays only, no Python objects. The public wrappers live in :mod:`crankpress.model.ragd`
and :mod:`crankpress.model.baselines`. Notation (method.md section 7): ``x`` regressor,
``h`` hidden activations, ``hp = h (1 - h)`` their slopes, ``c_k = sum_j V_j hp_j
W[j, fb + k - 1]`` the sensitivity of ``y(t)`` to ``y(t-k)``; ``DV``, ``DW`` ring buffers
of the last ``l`` total derivatives ``dy/dV``, ``dy/dW``; ``pos`` the ring slot of
``y(t-1)``.
"""

from __future__ import annotations

import math

import numpy as np

from crankpress.model._jit import njit
from crankpress.model.narx import _forward, _push_inputs, _push_output

# indices into the float hyperparameter vector ``hyp``
H_ALPHA_V, H_ALPHA_W, H_MU_V, H_MU_W, H_EPS_SWITCH, H_DEAD_ZONE, H_JAC_CLIP = range(7)
N_HYP = 7
# indices into the per-presentation statistics vector ``stats``
S_SSE, S_N_UPDATES, S_N_RTRL_V, S_N_RTRL_W, S_MAX_JAC, S_N_CLIPPED = range(6)
N_STATS = 6


@njit
def _feedback_sensitivity(W, V, hp, fb, l_out, c):
    """``c[k-1] = dy(t)/dy(t-k)`` at fixed weights."""
    m = W.shape[0]
    for k in range(l_out):
        s = 0.0
        for j in range(m):
            s += V[j + 1] * hp[j] * W[j, fb + k]
        c[k] = s


@njit
def _rtrl_total(W, V, x, h, hp, c, DV, DW, pos, l_out, gV_dir, tV, gW_dir, tW):
    """Direct (BP) and total (RTRL) derivatives of ``y(t)`` w.r.t. V and W.

    Fills ``gV_dir``, ``tV`` (m + 1,) and ``gW_dir``, ``tW`` (m, n). The ring buffers are
    read, not written.
    """
    m, n = W.shape
    gV_dir[0] = 1.0
    for j in range(m):
        gV_dir[j + 1] = h[j]
    for i in range(m + 1):
        tV[i] = gV_dir[i]
    for j in range(m):
        a = V[j + 1] * hp[j]
        for q in range(n):
            gW_dir[j, q] = a * x[q]
            tW[j, q] = gW_dir[j, q]
    for k in range(l_out):
        slot = (pos - k) % l_out
        ck = c[k]
        for i in range(m + 1):
            tV[i] += ck * DV[slot, i]
        for j in range(m):
            for q in range(n):
                tW[j, q] += ck * DW[slot, j, q]


@njit
def _store_total(DV, DW, pos, l_out, tV, tW, clip):
    """Write the newest total derivatives into the ring; returns (new pos, norm, clipped)."""
    m, n = tW.shape
    ss = 0.0
    for i in range(tV.shape[0]):
        ss += tV[i] * tV[i]
    for j in range(m):
        for q in range(n):
            ss += tW[j, q] * tW[j, q]
    norm = math.sqrt(ss)
    f = 1.0
    if clip > 0.0 and norm > clip:
        f = clip / norm
    new = (pos + 1) % l_out
    for i in range(tV.shape[0]):
        DV[new, i] = f * tV[i]
    for j in range(m):
        for q in range(n):
            DW[new, j, q] = f * tW[j, q]
    return new, norm, f < 1.0


@njit
def _switch_rate(g_dir, g_tot, eps):
    """Hybrid switch (beta = 1 keeps RTRL) and ``|g|^2`` of the chosen gradient."""
    dd = 0.0
    dt = 0.0
    tt = 0.0
    for i in range(g_dir.size):
        dd += g_dir[i] * g_dir[i]
        dt += g_dir[i] * g_tot[i]
        tt += g_tot[i] * g_tot[i]
    if dt >= eps * dd:
        return True, tt
    return False, dd


@njit
def _ragd_presentation(W, V, us, ds, x, DV, DW, pos_arr, hyp, teacher_forced,
                       W_sum, V_sum, stats):
    """Present one block (T samples) once, updating weights sample by sample.

    ``x``, ``DV``, ``DW``, ``pos_arr[0]``, ``W``, ``V`` carry over between calls.
    ``W_sum``/``V_sum`` accumulate the weights after every step (for the epoch's
    time average). With ``teacher_forced`` the measured target is fed back and only
    the direct (BP) gradient is used (series-parallel training).
    """
    m, n = W.shape
    n_inputs = us.shape[1]
    l_out = DV.shape[0]
    fb = n - l_out
    d = (fb - 1) // n_inputs - 1
    h = np.empty(m)
    hp = np.empty(m)
    c = np.empty(l_out)
    gV_dir = np.empty(m + 1)
    tV = np.empty(m + 1)
    gW_dir = np.empty((m, n))
    tW = np.empty((m, n))
    alpha_v, alpha_w = hyp[H_ALPHA_V], hyp[H_ALPHA_W]
    mu_v, mu_w = hyp[H_MU_V], hyp[H_MU_W]
    eps, dz, clip = hyp[H_EPS_SWITCH], hyp[H_DEAD_ZONE], hyp[H_JAC_CLIP]
    pos = pos_arr[0]
    for t in range(us.shape[0]):
        _push_inputs(x, us[t], n_inputs, d)
        y = _forward(W, V, x, h)
        for j in range(m):
            hp[j] = h[j] * (1.0 - h[j])
        e = ds[t] - y
        stats[S_SSE] += e * e
        if teacher_forced:
            for k in range(l_out):
                c[k] = 0.0
        else:
            _feedback_sensitivity(W, V, hp, fb, l_out, c)
        _rtrl_total(W, V, x, h, hp, c, DV, DW, pos, l_out, gV_dir, tV, gW_dir, tW)
        if not teacher_forced:
            pos, norm, clipped = _store_total(DV, DW, pos, l_out, tV, tW, clip)
            if norm > stats[S_MAX_JAC]:
                stats[S_MAX_JAC] = norm
            if clipped:
                stats[S_N_CLIPPED] += 1.0
        if abs(e) > dz:
            stats[S_N_UPDATES] += 1.0
            rtrl_v, gv2 = _switch_rate(gV_dir, tV, eps)
            rtrl_w, gw2 = _switch_rate(gW_dir.reshape(m * n), tW.reshape(m * n), eps)
            gv = tV if rtrl_v else gV_dir
            gw = tW if rtrl_w else gW_dir
            stats[S_N_RTRL_V] += 1.0 if rtrl_v else 0.0
            stats[S_N_RTRL_W] += 1.0 if rtrl_w else 0.0
            kv = alpha_v * e / max(mu_v * gv2, 1.0)
            kw = alpha_w * e / max(mu_w * gw2, 1.0)
            for i in range(m + 1):
                V[i] += kv * gv[i]
            for j in range(m):
                for q in range(n):
                    W[j, q] += kw * gw[j, q]
        for i in range(m + 1):
            V_sum[i] += V[i]
        for j in range(m):
            for q in range(n):
                W_sum[j, q] += W[j, q]
        _push_output(x, ds[t] if teacher_forced else y, fb, l_out)
    pos_arr[0] = pos


@njit
def _closed_loop_derivatives(W, V, us, x, DV, DW, y_out, dV_out, dW_out):
    """Fixed-weight closed loop with RTRL total derivatives of every output.

    ``dV_out[t] = dy(t)/dV`` (T, m + 1) and ``dW_out[t] = dy(t)/dW`` (T, m, n).
    """
    m, n = W.shape
    n_inputs = us.shape[1]
    l_out = DV.shape[0]
    fb = n - l_out
    d = (fb - 1) // n_inputs - 1
    h = np.empty(m)
    hp = np.empty(m)
    c = np.empty(l_out)
    gV_dir = np.empty(m + 1)
    gW_dir = np.empty((m, n))
    pos = l_out - 1
    for t in range(us.shape[0]):
        _push_inputs(x, us[t], n_inputs, d)
        y = _forward(W, V, x, h)
        for j in range(m):
            hp[j] = h[j] * (1.0 - h[j])
        _feedback_sensitivity(W, V, hp, fb, l_out, c)
        _rtrl_total(W, V, x, h, hp, c, DV, DW, pos, l_out, gV_dir, dV_out[t], gW_dir, dW_out[t])
        pos, _, _ = _store_total(DV, DW, pos, l_out, dV_out[t], dW_out[t], 0.0)
        y_out[t] = y
        _push_output(x, y, fb, l_out)
