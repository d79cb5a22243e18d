"""The NARX network of docs/method.md section 6 and its closed-loop prediction kernel.

Regressor at step ``t`` for ``n_inputs`` exogenous inputs, input delay ``d`` and
output delay ``l``::

    x(t) = [1, u_1(t) .. u_1(t-d), ..., u_k(t) .. u_k(t-d), y(t-1) .. y(t-l)]

so ``n = 1 + n_inputs (d + 1) + l``. Hidden layer ``h = logistic(W x)`` with ``W``
of shape ``(m, n)`` (bias in column 0), linear output ``y = V . [1, h]`` with ``V`` of
shape ``(m + 1,)``. The fed-back ``y`` are the network's own previous outputs. All of
this runs on *scaled* signals; :class:`Scaling` (stored with the model) maps the
inputs and the target (bar) to O(1) ranges.

Prediction is "state in, state out": the state is the regressor vector (the delay
lines of every input and of the output), so a live stream can be processed block by
block and gives bit for bit the same output as the whole record.

Example
-------
>>> import numpy as np
>>> from crankpress.model.narx import NarxConfig, Scaling, init_model, predict_closed_loop
>>> cfg = NarxConfig(n_inputs=1, input_delay=2, output_delay=2, n_hidden=3)
>>> u = np.sin(np.linspace(0, 20, 200))[:, None]
>>> model = init_model(cfg, Scaling.fit(u, np.cos(np.linspace(0, 20, 200))), seed=0)
>>> predict_closed_loop(model, u).shape
(200,)
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from crankpress.model._jit import njit, njit_inline

__all__ = [
    "NarxConfig",
    "Scaling",
    "NarxModel",
    "NarxState",
    "init_model",
    "init_weights",
    "initial_state",
    "predict_closed_loop",
    "predict_stream",
    "predict_scaled",
    "flatten_inputs",
]


@dataclass(frozen=True)
class NarxConfig:
    """Architecture of a NARX network (hyperparameters only, no learned state).

    Parameters
    ----------
    n_inputs : int
        Number of exogenous input signals.
    input_delay : int
        ``d``: each input enters with ``u(t) .. u(t-d)`` (d + 1 taps).
    output_delay : int
        ``l``: fed-back outputs ``y(t-1) .. y(t-l)``.
    n_hidden : int
        ``m``: logistic hidden neurons.
    input_names : tuple of str
        Names (with units) of the inputs, e.g. ``("alpha_rad_s2", "omega_rad_s")``.
    """

    n_inputs: int = 1
    input_delay: int = 6
    output_delay: int = 6
    n_hidden: int = 24
    input_names: tuple = ("alpha_rad_s2",)

    def __post_init__(self):
        if self.n_inputs < 1 or self.input_delay < 0 or self.output_delay < 1:
            raise ValueError("need n_inputs >= 1, input_delay >= 0, output_delay >= 1")
        if self.n_hidden < 1:
            raise ValueError("need n_hidden >= 1")
        if len(self.input_names) != self.n_inputs:
            raise ValueError(
                f"input_names has {len(self.input_names)} entries, n_inputs is {self.n_inputs}"
            )

    @property
    def n_regressors(self) -> int:
        """Length ``n`` of the regressor ``x`` (bias included)."""
        return 1 + self.n_inputs * (self.input_delay + 1) + self.output_delay

    @property
    def feedback_index(self) -> int:
        """Index in ``x`` of ``y(t-1)``; ``y(t-k)`` sits at ``feedback_index + k - 1``."""
        return 1 + self.n_inputs * (self.input_delay + 1)

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {
            "n_inputs": self.n_inputs,
            "input_delay": self.input_delay,
            "output_delay": self.output_delay,
            "n_hidden": self.n_hidden,
            "input_names": list(self.input_names),
        }

    @classmethod
    def from_dict(cls, data: dict) -> NarxConfig:
        """Inverse of :meth:`to_dict`."""
        return cls(
            n_inputs=int(data["n_inputs"]),
            input_delay=int(data["input_delay"]),
            output_delay=int(data["output_delay"]),
            n_hidden=int(data["n_hidden"]),
            input_names=tuple(data["input_names"]),
        )


@dataclass(frozen=True)
class Scaling:
    """Affine scaling of inputs and target: ``scaled = (raw - offset) / scale``.

    Parameters
    ----------
    input_offset, input_scale : ndarray, shape (n_inputs,)
        Per input, in the input's unit.
    target_offset_bar, target_scale_bar : float
        Target (pressure) offset and scale, bar.
    """

    input_offset: np.ndarray
    input_scale: np.ndarray
    target_offset_bar: float
    target_scale_bar: float

    @classmethod
    def fit(cls, u, d_bar) -> Scaling:
        """Zero mean, unit standard deviation of each input and of the target.

        Parameters
        ----------
        u : array_like, shape (..., n_inputs)
            Exogenous inputs.
        d_bar : array_like
            Target pressure, bar.
        """
        u2 = flatten_inputs(u)
        d = np.asarray(d_bar, dtype=np.float64).ravel()
        scale = u2.std(axis=0)
        scale[scale == 0.0] = 1.0
        d_scale = float(d.std()) or 1.0
        return cls(u2.mean(axis=0), scale, float(d.mean()), d_scale)

    def scale_inputs(self, u) -> np.ndarray:
        """Scaled inputs, float64 C-contiguous, shape ``(n_samples, n_inputs)``."""
        u2 = flatten_inputs(u)
        if u2.shape[1] != self.input_offset.shape[0]:
            raise ValueError(
                f"u has {u2.shape[1]} inputs, scaling expects {self.input_offset.shape[0]}"
            )
        return np.ascontiguousarray((u2 - self.input_offset) / self.input_scale)

    def scale_target(self, d_bar) -> np.ndarray:
        """Scaled target, float64, flattened to ``(n_samples,)``."""
        d = np.asarray(d_bar, dtype=np.float64).ravel()
        return np.ascontiguousarray((d - self.target_offset_bar) / self.target_scale_bar)

    def unscale_target(self, y_scaled) -> np.ndarray:
        """Pressure in bar from the scaled network output."""
        return np.asarray(y_scaled) * self.target_scale_bar + self.target_offset_bar

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {
            "input_offset": [float(v) for v in self.input_offset],
            "input_scale": [float(v) for v in self.input_scale],
            "target_offset_bar": float(self.target_offset_bar),
            "target_scale_bar": float(self.target_scale_bar),
        }

    @classmethod
    def from_dict(cls, data: dict) -> Scaling:
        """Inverse of :meth:`to_dict`."""
        return cls(
            np.asarray(data["input_offset"], dtype=np.float64),
            np.asarray(data["input_scale"], dtype=np.float64),
            float(data["target_offset_bar"]),
            float(data["target_scale_bar"]),
        )


@dataclass(frozen=True, eq=False)
class NarxModel:
    """A NARX network: configuration, scaling and weights.

    Attributes
    ----------
    config : NarxConfig
    scaling : Scaling
    W : ndarray, shape (n_hidden, n_regressors)
        Hidden weights, bias in column 0.
    V : ndarray, shape (n_hidden + 1,)
        Output weights, bias first.
    info : dict
        Free-form plain-data description (trainer, chosen epoch, provenance).
    """

    config: NarxConfig
    scaling: Scaling
    W: np.ndarray
    V: np.ndarray
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        m, n = self.config.n_hidden, self.config.n_regressors
        if self.W.shape != (m, n):
            raise ValueError(f"W must have shape {(m, n)}, got {self.W.shape}")
        if self.V.shape != (m + 1,):
            raise ValueError(f"V must have shape {(m + 1,)}, got {self.V.shape}")

    def with_weights(self, W, V, **info) -> NarxModel:
        """Copy with other weights (and ``info`` entries added)."""
        return replace(self, W=np.array(W, dtype=np.float64), V=np.array(V, dtype=np.float64),
                       info={**self.info, **info})


@dataclass(frozen=True, eq=False)
class NarxState:
    """Delay lines of a running network: the regressor vector after the last step.

    ``regressor[0]`` is the bias (1); the input slots hold ``u(t-1) .. u(t-1-d)``
    and the feedback slots ``y(t-1) .. y(t-l)`` (scaled units).
    """

    regressor: np.ndarray


def flatten_inputs(u) -> np.ndarray:
    """Inputs as float64 ``(n_samples, n_inputs)``; accepts (n_cycles, spc, k), (n, k), (n,)."""
    a = np.asarray(u, dtype=np.float64)
    if a.ndim == 1:
        return a[:, None]
    if a.ndim == 2:
        return a
    if a.ndim == 3:
        return a.reshape(-1, a.shape[2])
    raise ValueError(f"u must have 1, 2 or 3 dimensions, got shape {a.shape}")


def init_weights(config: NarxConfig, seed: int = 0, *, w_range: float = 0.5,
                 v_range: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Small random weights.

    ``W`` uniform in ``+-w_range / sqrt(n)``, ``V`` uniform in ``+-v_range`` (so the
    closed loop starts stable and near the target mean).

    Returns
    -------
    W : ndarray, shape (m, n)
    V : ndarray, shape (m + 1,)
    """
    rng = np.random.default_rng(seed)
    m, n = config.n_hidden, config.n_regressors
    W = rng.uniform(-1.0, 1.0, (m, n)) * (w_range / math.sqrt(n))
    V = rng.uniform(-1.0, 1.0, m + 1) * v_range
    return W, V


def init_model(config: NarxConfig, scaling: Scaling, seed: int = 0, **kwargs) -> NarxModel:
    """A model with :func:`init_weights`."""
    W, V = init_weights(config, seed, **kwargs)
    return NarxModel(config, scaling, W, V, {"init_seed": int(seed)})


def initial_state(model_or_config) -> NarxState:
    """Zero delay lines (scaled inputs and outputs at their means)."""
    cfg = model_or_config.config if isinstance(model_or_config, NarxModel) else model_or_config
    x = np.zeros(cfg.n_regressors)
    x[0] = 1.0
    return NarxState(x)


# ---- kernels ----------------------------------------------------------------------

@njit_inline
def _push_inputs(x, u_t, n_inputs, d):
    """Shift each input's delay line by one and insert ``u(t)``."""
    for i in range(n_inputs):
        base = 1 + i * (d + 1)
        for k in range(d, 0, -1):
            x[base + k] = x[base + k - 1]
        x[base] = u_t[i]


@njit_inline
def _push_output(x, y_t, fb, l_out):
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
def _forward(WT, V, x, s, h):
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
_CL_BLOCK = 64

#: ``c_0 .. c_10`` of the minimax polynomial ``p(r) = sum_k c_k r^k``.
_EXP_MINIMAX = (1.0, 1.0000000000000064, 0.49999999999997286, 0.16666666666557742,
                0.04166666666842604, 0.00833333338466586, 0.0013888888499132617,
                0.00019841171384145565, 2.4801917693499152e-05, 2.763976828264541e-06,
                2.748844159545267e-07)

#: Run-time constants of the closed loop: -1/ln2, ln2 (hi, lo), 2^52 shifter, clamp, and
#: the polynomial in the negated argument.
_CL_CONSTS = ((-_LOG2E, _LN2_HI, _LN2_LO, _SHIFT, 708.0, -708.0),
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
def _closed_loop_kernel(n_inputs: int, d: int, l_out: int):
    """The closed-loop kernel compiled for one regressor layout (on-disk cache per layout).

    ``kernel(WT, V, us, x, y_out, consts)`` runs over ``us`` (scaled, (T, n_inputs)) from
    the delay lines ``x`` (updated in place), with the weights of :func:`_padded_weights`
    and ``consts = _CL_CONSTS``. The tap counts are closure variables, i.e. constants.
    """
    n_inputs, d, l_out = int(n_inputs), int(d), int(l_out)
    fb = 1 + n_inputs * (d + 1)
    B = _CL_BLOCK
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


def _padded_weights(W, V):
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


def predict_scaled(W, V, config: NarxConfig, us, regressor=None):
    """Closed-loop output in scaled units (the trainers' validation path).

    Parameters
    ----------
    W, V : ndarray
        Weights.
    config : NarxConfig
    us : ndarray, shape (T, n_inputs)
        Scaled inputs.
    regressor : ndarray, optional
        Initial delay lines (default: zeros); not modified.

    Returns
    -------
    y : ndarray, shape (T,)
    regressor : ndarray
        Final delay lines.
    """
    us = np.ascontiguousarray(us, dtype=np.float64)
    x = (np.array(regressor, dtype=np.float64) if regressor is not None
         else initial_state(config).regressor)
    y = np.empty(us.shape[0])
    WT, Vp = _padded_weights(W, V)
    kernel = _closed_loop_kernel(config.n_inputs, config.input_delay, config.output_delay)
    kernel(WT, Vp, us, x, y, _CL_CONSTS)
    return y, x


def predict_stream(model: NarxModel, state: NarxState, u_block) -> tuple[NarxState, np.ndarray]:
    """Process one block of a live stream: ``(state, block) -> (state, pressure)``.

    Parameters
    ----------
    model : NarxModel
    state : NarxState
        From :func:`initial_state` or the previous call (not modified).
    u_block : array_like, shape (n_samples, n_inputs) or (n_samples,)
        Raw (unscaled) inputs of this block.

    Returns
    -------
    state : NarxState
    p_bar : ndarray, shape (n_samples,)
        Reconstructed pressure, bar.
    """
    cfg = model.config
    if state.regressor.shape != (cfg.n_regressors,):
        raise ValueError(
            f"state.regressor must have shape {(cfg.n_regressors,)}, got {state.regressor.shape}"
        )
    y, x = predict_scaled(model.W, model.V, cfg, model.scaling.scale_inputs(u_block),
                          state.regressor)
    return NarxState(x), model.scaling.unscale_target(y)


def predict_closed_loop(model: NarxModel, u) -> np.ndarray:
    """Closed-loop reconstruction of a whole record from zero delay lines.

    Parameters
    ----------
    model : NarxModel
    u : array_like, shape (n_cycles, samples_per_cycle, n_inputs) or (n_samples, n_inputs)
        Raw inputs; consecutive cycles are run as one continuous record.

    Returns
    -------
    ndarray
        Pressure in bar, shape ``u.shape[:-1]`` (``(n_samples,)`` for 1-D ``u``).
    """
    a = np.asarray(u)
    _, p = predict_stream(model, initial_state(model), a)
    return p.reshape(a.shape[:-1]) if a.ndim >= 2 else p
