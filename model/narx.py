"""The NARX network of docs/method.md section 6 and its closed-loop prediction.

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
block and gives bit for bit the same output as the whole record. The numba kernels
(forward pass, closed loop) live in :mod:`crankpress.model.kernels`, beside the
trainers'; the estimator wrapping a trained network is
:class:`crankpress.model.ragd.RagdEstimator`.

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

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from crankpress.model.kernels import CL_CONSTS, closed_loop_kernel, padded_weights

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

    def __post_init__(self) -> None:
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

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return {
            "n_inputs": self.n_inputs,
            "input_delay": self.input_delay,
            "output_delay": self.output_delay,
            "n_hidden": self.n_hidden,
            "input_names": list(self.input_names),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> NarxConfig:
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
    def fit(cls, u: np.ndarray, d_bar: np.ndarray) -> Scaling:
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

    def scale_inputs(self, u: np.ndarray) -> np.ndarray:
        """Scaled inputs, float64 C-contiguous, shape ``(n_samples, n_inputs)``."""
        u2 = flatten_inputs(u)
        if u2.shape[1] != self.input_offset.shape[0]:
            raise ValueError(
                f"u has {u2.shape[1]} inputs, scaling expects {self.input_offset.shape[0]}"
            )
        return np.ascontiguousarray((u2 - self.input_offset) / self.input_scale)

    def scale_target(self, d_bar: np.ndarray) -> np.ndarray:
        """Scaled target, float64, flattened to ``(n_samples,)``."""
        d = np.asarray(d_bar, dtype=np.float64).ravel()
        return np.ascontiguousarray((d - self.target_offset_bar) / self.target_scale_bar)

    def unscale_target(self, y_scaled: np.ndarray) -> np.ndarray:
        """Pressure in bar from the scaled network output."""
        return np.asarray(y_scaled) * self.target_scale_bar + self.target_offset_bar

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return {
            "input_offset": [float(v) for v in self.input_offset],
            "input_scale": [float(v) for v in self.input_scale],
            "target_offset_bar": float(self.target_offset_bar),
            "target_scale_bar": float(self.target_scale_bar),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scaling:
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
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        m, n = self.config.n_hidden, self.config.n_regressors
        if self.W.shape != (m, n):
            raise ValueError(f"W must have shape {(m, n)}, got {self.W.shape}")
        if self.V.shape != (m + 1,):
            raise ValueError(f"V must have shape {(m + 1,)}, got {self.V.shape}")

    def with_weights(self, W: np.ndarray, V: np.ndarray, **info: Any) -> NarxModel:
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


def flatten_inputs(u: np.ndarray) -> np.ndarray:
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


def init_model(config: NarxConfig, scaling: Scaling, seed: int = 0, **kwargs: float) -> NarxModel:
    """A model with :func:`init_weights`."""
    W, V = init_weights(config, seed, **kwargs)
    return NarxModel(config, scaling, W, V, {"init_seed": int(seed)})


def initial_state(model_or_config: NarxModel | NarxConfig) -> NarxState:
    """Zero delay lines (scaled inputs and outputs at their means)."""
    cfg = model_or_config.config if isinstance(model_or_config, NarxModel) else model_or_config
    x = np.zeros(cfg.n_regressors)
    x[0] = 1.0
    return NarxState(x)


def predict_scaled(W: np.ndarray, V: np.ndarray, config: NarxConfig, us: np.ndarray,
                   regressor: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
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
    WT, Vp = padded_weights(W, V)
    kernel = closed_loop_kernel(config.n_inputs, config.input_delay, config.output_delay)
    kernel(WT, Vp, us, x, y, CL_CONSTS)
    return y, x


def predict_stream(model: NarxModel, state: NarxState, u_block: np.ndarray) -> tuple[NarxState, np.ndarray]:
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


def predict_closed_loop(model: NarxModel, u: np.ndarray) -> np.ndarray:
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
