"""Numba kernels of the model stage: the NARX forward pass, the closed loop, the trainers.

Arrays only, no Python objects; one module, so the forward maths the trainers run and the
closed loop the estimators run sit side by side (and numba's on-disk cache is keyed on this
one file). The public wrappers live in :mod:`crankpress.model.narx` (prediction) and
:mod:`crankpress.model.ragd` (training). Notation (docs/method.md sections 6 and 7): ``x``
regressor, ``WT`` the hidden weights transposed, shape (n, m), ``h`` hidden activations,
``hp = h (1 - h)`` their slopes, ``c_k = sum_j V_j hp_j W[j, fb + k - 1]`` the sensitivity
of ``y(t)`` to ``y(t-k)``; ``DV``, ``DW`` ring buffers of the last ``l`` total derivatives
``dy/dV``, ``dy/dW``; ``pos`` the ring slot of ``y(t-1)``. Internally the W ring is used
flattened, ``DW2 = DW.reshape(l + 1, n m)``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from crankpress.model._jit import njit, njit_inline

__all__ = ["push_inputs", "push_output", "forward", "closed_loop_kernel", "padded_weights", "CL_BLOCK",
           "CL_CONSTS", "ragd_presentation", "closed_loop_derivatives_kernel", "N_HYP", "N_STATS"]


# ---- forward pass ------------------------------------------------------------------

@njit_inline
def push_inputs(x: np.ndarray, u_t: np.ndarray, n_inputs: int, d: int) -> None:
    """Shift each input's delay line by one and insert ``u(t)``."""
    for i in range(n_inputs):
        base = 1 + i * (d + 1)
        for k in range(d, 0, -1):
            x[base + k] = x[base + k - 1]
        x[base] = u_t[i]


@njit_inline
def push_output(x: np.ndarray, y_t: float, fb: int, l_out: int) -> None:
    """Shift the output delay line by one and insert ``y(t)``."""
    for k in range(l_out - 1, 0, -1):
        x[fb + k] = x[fb + k - 1]
    x[fb] = y_t


# Vectorisable logistic. ``math.exp`` is a scalar libm call (no SVML here), which keeps
# LLVM from vectorising the neuron loops; this exp is plain arithmetic: Cody-Waite range
# reduction ``z = k ln2 + r`` (|r| <= ln2/2), a degree-12 Taylor polynomial in Estrin form
# (short dependency chain: the closed loop is latency-bound) and ``2^k`` built from its
# exponent bits. Relative error vs ``np.exp`` < 1e-14 over the clamped range (measured:
# 6e-16 for |s| < 5, 2e-14 at |s| ~ 700); ``s`` is clamped to +-708 (the logistic is then
# 0 or 1 to within 1e-307). NaN propagates.

_LOG2E = 1.4426950408889634
_LN2_HI = 0.6931471803691238       # 0x3fe62e42fee00000: k * _LN2_HI exact for |k| < 2^11
_LN2_LO = 1.9082149292705877e-10   # ln 2 - _LN2_HI
_SHIFT = 6755399441055744.0        # 1.5 * 2^52: low mantissa bits of k + _SHIFT hold k


@intrinsic
def _bits_to_f64(typingctx, v):
    """Reinterpret an int64 as float64 (LLVM bitcast, vectorisable)."""
    if v != types.int64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@intrinsic
def _f64_to_bits(typingctx, v):
    """Reinterpret a float64 as int64 (LLVM bitcast, vectorisable)."""
    if v != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@njit_inline
def _exp_reduced(z):
    """``exp(z)`` for ``|z| <= 708`` (branch-free, vectorisable)."""
    kf = np.floor(z * _LOG2E + 0.5)
    r = (z - kf * _LN2_HI) - kf * _LN2_LO
    r2 = r * r
    r4 = r2 * r2
    q0 = (1.0 + r) + r2 * (0.5 + r * (1.0 / 6.0))
    q1 = (1.0 / 24.0 + r * (1.0 / 120.0)) + r2 * (1.0 / 720.0 + r * (1.0 / 5040.0))
    q2 = (1.0 / 40320.0 + r * (1.0 / 362880.0)) + r2 * (1.0 / 3628800.0 + r * (1.0 / 39916800.0))
    p = (q0 + r4 * q1) + (r4 * r4) * (q2 + r4 * (1.0 / 479001600.0))
    return p * _bits_to_f64((_f64_to_bits(kf + _SHIFT) + 1023) << 52)


@njit_inline
def _logistic(s):
    """``1 / (1 + exp(-s))`` (lambda = 1), vectorisable; see :func:`_exp_reduced`."""
    z = -s
    z = 708.0 if z > 708.0 else z      # written so that NaN passes through
    z = -708.0 if z < -708.0 else z
    return 1.0 / (1.0 + _exp_reduced(z))


_U1, _U2, _U3 = np.uint64(1), np.uint64(2), np.uint64(3)
_U4, _U5, _U6, _U7 = np.uint64(4), np.uint64(5), np.uint64(6), np.uint64(7)


@njit_inline
def _acc8(WT, x, q0, q1, ub, s):
    """``s[ub:ub+8] += sum_{q0 <= q < q1} WT[q, ub:ub+8] x[q]`` in registers.

    ``ub`` is unsigned so numba emits no negative-index wraparound (which would stop LLVM
    from treating the eight columns as adjacent).
    """
    a0 = s[ub]
    a1 = s[ub + _U1]
    a2 = s[ub + _U2]
    a3 = s[ub + _U3]
    a4 = s[ub + _U4]
    a5 = s[ub + _U5]
    a6 = s[ub + _U6]
    a7 = s[ub + _U7]
    for q in range(q0, q1):
        xq = x[q]
        a0 += WT[q, ub] * xq
        a1 += WT[q, ub + _U1] * xq
        a2 += WT[q, ub + _U2] * xq
        a3 += WT[q, ub + _U3] * xq
        a4 += WT[q, ub + _U4] * xq
        a5 += WT[q, ub + _U5] * xq
        a6 += WT[q, ub + _U6] * xq
        a7 += WT[q, ub + _U7] * xq
    s[ub] = a0
    s[ub + _U1] = a1
    s[ub + _U2] = a2
    s[ub + _U3] = a3
    s[ub + _U4] = a4
    s[ub + _U5] = a5
    s[ub + _U6] = a6
    s[ub + _U7] = a7


@njit_inline
def _matvec_add(WT, x, q0, q1, s):
    """``s += WT[q0:q1].T @ x[q0:q1]``: blocks of 8 neurons in registers, then the rest."""
    m = WT.shape[1]
    m8 = m - m % 8
    for jb in range(0, m8, 8):
        _acc8(WT, x, q0, q1, np.uint64(jb), s)
    if m8 < m:
        for q in range(q0, q1):
            xq = x[q]
            for j in range(m8, m):
                s[j] += WT[q, j] * xq


@njit_inline
def forward(WT: np.ndarray, V: np.ndarray, x: np.ndarray, s: np.ndarray, h: np.ndarray) -> float:
    """Hidden activations into ``h`` and the output ``y = V . [1, h]``.

    ``WT`` is the transposed hidden weight matrix, shape (n, m), so the inner loops run
    over the neurons; ``s`` is scratch of shape (m,).
    """
    n, m = WT.shape
    for j in range(m):
        s[j] = WT[0, j]
    _matvec_add(WT, x, 1, n, s)
    for j in range(m):
        h[j] = _logistic(s[j])
    y = V[0]
    for j in range(m):
        y += V[j + 1] * h[j]
    return y


# ---- closed-loop kernel ------------------------------------------------------------
#
# The closed loop is throughput-bound (breaking the y(t-1) dependency does not make it
# faster), so the kernel is built for few instructions and short independent chains:
#
# * one kernel per regressor layout (n_inputs, d, l): with constant tap counts the tap
#   loops unroll and each pre-activation is one vectorised pass over the neurons with the
#   accumulator in a register (with run-time counts LLVM accumulates through memory or
#   vectorises the tap loop as a reduction);
# * the exogenous part of ``W x`` of the next block is computed between the steps of the
#   current one (independent work for the out-of-order core);
# * the logistic runs as two passes, range reduction, then polynomial and divide, with the
#   output weight folded into the divide (``v / (1 + e)``), so ``y`` is a plain sum;
# * the constants come in as a tuple argument: as literals, numba's large code model
#   reloads each one (``movabs`` + broadcast) in every loop iteration.
#
# ``exp(-s) = 2^k p(r)`` with ``k = rint(-s / ln 2)``, ``r = -s - k ln 2`` (Cody-Waite) and
# ``p`` the degree-10 minimax (Remez) polynomial of ``exp`` on [-ln2/2, ln2/2] (relative
# error 2.1e-16; two terms shorter than the Taylor polynomial of ``_exp_reduced``, which the
# trainer keeps). ``-r`` is what is computed, so the odd coefficients are stored negated.
# ``s`` is clamped to +-708 with min/max, which pass NaN through. Logistic relative error
# (measured): 6e-16 for |s| < 5, 2e-15 for |s| < 40, 2.4e-14 at |s| ~ 700, as
# :func:`_logistic`. Every sample goes through the same code wherever the block
# boundaries fall (one call site per pass), so block-by-block streaming is bit-exact.

#: Samples per block of the closed-loop kernel's exogenous pre-pass.
CL_BLOCK = 64

#: ``c_0 .. c_10`` of the minimax polynomial ``p(r) = sum_k c_k r^k``.
_EXP_MINIMAX = (1.0, 1.0000000000000064, 0.49999999999997286, 0.16666666666557742,
                0.04166666666842604, 0.00833333338466586, 0.0013888888499132617,
                0.00019841171384145565, 2.4801917693499152e-05, 2.763976828264541e-06,
                2.748844159545267e-07)

#: Run-time constants of the closed loop: -1/ln2, ln2 (hi, lo), 2^52 shifter, clamp, and
#: the polynomial in the negated argument.
CL_CONSTS = ((-_LOG2E, _LN2_HI, _LN2_LO, _SHIFT, 708.0, -708.0),
              tuple(c if k % 2 == 0 else -c for k, c in enumerate(_EXP_MINIMAX)))


@njit_inline
def _cl_reduce(s, C):
    """Range reduction of ``exp(-s)``: ``k`` and ``-r`` (see the section comment)."""
    s = max(min(s, C[4]), C[5])
    kf = np.rint(s * C[0])
    return kf, (s + kf * C[1]) + kf * C[2]


@njit_inline
def _cl_weighted_logistic(kf, rn, v, C, P):
    """``v / (1 + exp(-s))`` from :func:`_cl_reduce`'s ``k`` and ``-r`` (Estrin form)."""
    r2 = rn * rn
    r4 = r2 * r2
    a = (P[0] + rn * P[1]) + r2 * (P[2] + rn * P[3])
    b = (P[4] + rn * P[5]) + r2 * (P[6] + rn * P[7])
    c = (P[8] + rn * P[9]) + r2 * P[10]
    p = (a + r4 * b) + (r4 * r4) * c
    return v / (1.0 + p * _bits_to_f64((_f64_to_bits(kf + C[3]) + 1023) << 52))


@njit_inline
def _cl_exogenous_row(WT, H, off, n_inputs, d, e):
    """``e = WT[:fb].T @ [1, taps]`` for the sample whose ``u(t)`` is ``H[:, off]``."""
    m = WT.shape[1]
    for j in range(m):
        acc = WT[0, j]
        for c in range(n_inputs):
            for k in range(d + 1):
                acc += WT[1 + c * (d + 1) + k, j] * H[c, off - k]
        e[j] = acc


@njit_inline
def _cl_step(WT, V, e, yd, y1, fb, l_out, s, g, consts):
    """One closed-loop output from the exogenous row ``e`` and the delay line ``yd``.

    The older feedback taps come first, ``y(t-1) = y1`` enters last (the critical path).
    ``s``, ``g`` are scratch of shape (m,); between the logistic passes they hold ``-r``
    and ``k``.
    """
    m = WT.shape[1]
    C, P = consts
    for j in range(m):
        acc = e[j]
        for k in range(1, l_out):
            acc += WT[fb + k, j] * yd[k]
        s[j] = acc
    for j in range(m):
        kf, rn = _cl_reduce(s[j] + WT[fb, j] * y1, C)
        s[j] = rn
        g[j] = kf
    for j in range(m):
        g[j] = _cl_weighted_logistic(g[j], s[j], V[j + 1], C, P)
    y = V[0]
    for j in range(m):
        y += g[j]
    return y


@functools.cache
def closed_loop_kernel(n_inputs: int, d: int, l_out: int) -> Callable[..., None]:
    """The closed-loop kernel compiled for one regressor layout (on-disk cache per layout).

    ``kernel(WT, V, us, x, y_out, consts)`` runs over ``us`` (scaled, (T, n_inputs)) from
    the delay lines ``x`` (updated in place), with the weights of :func:`padded_weights`
    and ``consts = CL_CONSTS``. The tap counts are closure variables, i.e. constants.
    """
    n_inputs, d, l_out = int(n_inputs), int(d), int(l_out)
    fb = 1 + n_inputs * (d + 1)
    B = CL_BLOCK
    h0 = d + 1                          # H[:, h0 + i] = u(block start + i)

    @njit
    def kernel(WT, V, us, x, y_out, consts):
        m = WT.shape[1]
        T = us.shape[0]
        H = np.empty((n_inputs, h0 + B))        # d + 1 past inputs, then one block
        E = np.empty((2, B, m))                 # exogenous rows: block b and block b - 1
        s = np.empty(m)
        g = np.empty(m)
        yd = np.empty(l_out)
        for k in range(l_out):
            yd[k] = x[fb + k]
        for c in range(n_inputs):
            for k in range(d + 1):
                H[c, d - k] = x[1 + c * (d + 1) + k]
        y1 = yd[0]
        n_blocks = -(-T // B)
        # pass b: exogenous rows of block b, interleaved with the steps of block b - 1
        for b in range(n_blocks + 1):
            n_pre = min(B, T - b * B) if b < n_blocks else 0
            n_seq = min(B, T - (b - 1) * B) if b > 0 else 0
            for c in range(n_inputs):
                for i in range(n_pre):
                    H[c, h0 + i] = us[b * B + i, c]
            E_pre = E[b % 2]
            E_seq = E[(b + 1) % 2]
            for i in range(max(n_pre, n_seq)):
                if i < n_seq:
                    y = _cl_step(WT, V, E_seq[i], yd, y1, fb, l_out, s, g, consts)
                    y_out[(b - 1) * B + i] = y
                    for k in range(l_out - 1, 0, -1):
                        yd[k] = yd[k - 1]
                    yd[0] = y
                    y1 = y
                if i < n_pre:
                    _cl_exogenous_row(WT, H, h0 + i, n_inputs, d, E_pre[i])
            for c in range(n_inputs):
                for k in range(h0):
                    H[c, k] = H[c, k + n_pre]
        for k in range(l_out):
            x[fb + k] = yd[k]
        for c in range(n_inputs):
            for k in range(d + 1):
                x[1 + c * (d + 1) + k] = H[c, d - k]

    return kernel


def padded_weights(W: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``W.T`` and ``V`` with zero neurons appended up to a multiple of 8 (exact: a zero
    neuron has ``h = 1/2`` and output weight 0)."""
    W = np.asarray(W, dtype=np.float64)
    m, n = W.shape
    mp = -(-m // 8) * 8
    WT = np.zeros((n, mp))
    WT[:, :m] = W.T
    Vp = np.zeros(mp + 1)
    Vp[: m + 1] = V
    return WT, Vp


# ---- trainer kernels ---------------------------------------------------------------

# indices into the float hyperparameter vector ``hyp``
H_ALPHA_V, H_ALPHA_W, H_MU_V, H_MU_W, H_EPS_SWITCH, H_DEAD_ZONE, H_JAC_CLIP = range(7)
N_HYP = 7
# indices into the per-presentation statistics vector ``stats``
S_SSE, S_N_UPDATES, S_N_RTRL_V, S_N_RTRL_W, S_MAX_JAC, S_N_CLIPPED = range(6)
N_STATS = 6


@njit_inline
def _layout(WT, us, DV):
    """``(n, m, n_inputs, l_out, fb, d)`` of the regressor layout, from the kernels' arrays."""
    n, m = WT.shape
    n_inputs = us.shape[1]
    l_out = DV.shape[0] - 1
    fb = n - l_out
    return n, m, n_inputs, l_out, fb, (fb - 1) // n_inputs - 1


@njit_inline
def _scratch(n, m):
    """Per-sample scratch of the trainers: ``s``, ``h``, ``hp``, ``a`` (m,) and ``G`` (n m,)."""
    return np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(n * m)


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
def ragd_presentation(WT: np.ndarray, V: np.ndarray, us: np.ndarray, ds: np.ndarray, x: np.ndarray,
                      DV: np.ndarray, DW: np.ndarray, pos_arr: np.ndarray, hyp: np.ndarray, teacher_forced: bool,
                      WT_sum: np.ndarray, V_sum: np.ndarray, stats: np.ndarray) -> None:
    """Present one block (T samples) once, updating weights sample by sample.

    ``WT`` is the transposed hidden weight matrix (n, m). ``x``, ``DV``, ``DW``,
    ``pos_arr[0]``, ``WT``, ``V`` carry over between calls. ``WT_sum``/``V_sum``
    accumulate the weights after every step (for the epoch's time average). With
    ``teacher_forced`` the measured target is fed back and only the direct (BP)
    gradient is used (series-parallel training).
    """
    n, m, n_inputs, l_out, fb, d = _layout(WT, us, DV)
    l_fb = 0 if teacher_forced else l_out
    s, h, hp, a, G = _scratch(n, m)
    c = np.zeros(l_out)
    DW2 = DW.reshape(DW.shape[0], n * m)
    WT2 = WT.reshape(n * m)
    WT_sum2 = WT_sum.reshape(n * m)
    alpha_v, alpha_w = hyp[H_ALPHA_V], hyp[H_ALPHA_W]
    mu_v, mu_w = hyp[H_MU_V], hyp[H_MU_W]
    eps, dz, clip = hyp[H_EPS_SWITCH], hyp[H_DEAD_ZONE], hyp[H_JAC_CLIP]
    pos = pos_arr[0]
    for t in range(us.shape[0]):
        push_inputs(x, us[t], n_inputs, d)
        y = forward(WT, V, x, s, h)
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
        push_output(x, ds[t] if teacher_forced else y, fb, l_out)
    pos_arr[0] = pos


@njit
def closed_loop_derivatives_kernel(WT: np.ndarray, V: np.ndarray, us: np.ndarray, x: np.ndarray, DV: np.ndarray,
                                   DW: np.ndarray, y_out: np.ndarray, dV_out: np.ndarray,
                                   dWT_out: np.ndarray) -> None:
    """Fixed-weight closed loop with RTRL total derivatives of every output.

    ``dV_out[t] = dy(t)/dV`` (T, m + 1) and ``dWT_out[t] = dy(t)/dW^T`` (T, n, m).
    """
    n, m, n_inputs, l_out, fb, d = _layout(WT, us, DV)
    s, h, hp, a, G = _scratch(n, m)
    c = np.empty(l_out)
    DW2 = DW.reshape(DW.shape[0], n * m)
    pos = 0
    for t in range(us.shape[0]):
        push_inputs(x, us[t], n_inputs, d)
        y = forward(WT, V, x, s, h)
        for j in range(m):
            hp[j] = h[j] * (1.0 - h[j])
        _feedback_sensitivity(WT, V, hp, a, fb, l_out, c)
        pos = _rtrl_step(WT, x, h, a, c, l_out, DV, DW2, pos, 0.0, G)[0]
        dV_out[t] = DV[pos]
        dWT_out[t] = DW[pos]
        y_out[t] = y
        push_output(x, y, fb, l_out)
