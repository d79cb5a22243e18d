"""RAGD: fully recurrent training of the NARX network (docs/method.md section 7).

Online, per sample: RTRL total derivatives of the closed-loop output (the path through
the fed-back outputs included), the hybrid BP/RTRL switch ``beta`` (separately for V and
W), the normalised rate ``alpha / rho`` with ``rho = max(mu |g|^2, 1)`` and a dead zone.
A block of cycles is presented repeatedly; weights, delay lines and RTRL Jacobians carry
over between presentations. The time average of the weights over each epoch is that
epoch's static network; every epoch's static network is run closed loop on held-out
validation cycles and the best epoch is returned.

Example
-------
A toy target (three pressure peaks per 720 deg cycle, the cycle gain varying) learnt
from its own derivative by a small network in five epochs:

>>> import numpy as np
>>> from crankpress.model.narx import NarxConfig
>>> from crankpress.model.ragd import RagdConfig, train_ragd
>>> th = np.arange(-120, 600)
>>> peak = np.exp(-0.5 * ((th % 240 + 120) % 240 - 120 - 15) ** 2 / 200)
>>> d = 1 + 10 * (1 + 0.1 * np.sin(np.arange(4))[:, None]) * peak     # (4 cycles, 720) bar
>>> u = np.gradient(d, axis=1)[..., None]                           # (4, 720, 1)
>>> result = train_ragd(u[:2], d[:2], u[2:], d[2:], RagdConfig(n_epochs=5, cycles_per_epoch=2),
...                     NarxConfig(n_hidden=3, input_delay=2, output_delay=2))
>>> result.curves["val_pmax_abs_pct"].shape, 1 <= result.best_epoch <= 5
((5,), True)
>>> bool(result.curves["val_rmse_bar"][-1] < result.curves["val_rmse_bar"][0])
True
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from crankpress.conventions import CYCLE_START_DEG, FIRING_TDC_DEG
from crankpress.model import kernels as K
from crankpress.model import narx as N
from crankpress.model.estimator import Estimator, EstimatorKind, Progress
from crankpress.model.evaluate import cycle_errors, summarise
from crankpress.model.io import FORMAT, FORMAT_PRIOR, ModelFileError, model_document, model_from_document
from crankpress.model.narx import NarxConfig, NarxModel, Scaling, init_weights, initial_state, predict_scaled

__all__ = ["RagdConfig", "TrainResult", "RagdEstimator", "train_ragd", "train_narx", "closed_loop_derivatives",
           "validation_scores"]


@dataclass(frozen=True)
class RagdConfig:
    """Hyperparameters of RAGD (and of the teacher-forced baseline).

    Parameters
    ----------
    alpha_v, alpha_w : float
        Rate constants of V and W (``0 < alpha <= alpha_max``).
    mu_v, mu_w : float
        Normalisation constants: ``rho = max(mu |g|^2, 1)``; larger is slower.
    eps_switch : float
        ``eps_I`` of the hybrid switch: RTRL is used while
        ``direct . total >= eps_switch |direct|^2``.
    dead_zone_bar : float
        No update while ``|e|`` is below this bound, bar.
    jacobian_clip : float
        Upper bound on the norm of each stored total derivative (scaled units; 0 = off).
    n_epochs : int
        Epochs (presentations of a block).
    cycles_per_epoch : int
        Cycles per block.
    block_schedule : {"repeat", "rotate"}
        ``"rotate"``: epoch ``e`` presents block ``e mod n_blocks`` of the training cycles;
        ``"repeat"``: the first block every epoch. With one block of training cycles (the
        paper's 10) the two are the same.
    selection : {"pmax_theta", "mse"}
        Best-epoch criterion on the validation cycles: mean |Pmax err| % + mean |theta err|
        deg, or the MSE (bar^2) over the whole trace.
    init_w_range, init_v_range : float
        Initial weight ranges, see :func:`crankpress.model.narx.init_weights`.
    seed : int
        Seed of the initial weights.
    theta0_deg : float
        Crank angle of sample 0 of each cycle (for the validation metrics), deg.
    step_deg, firing_tdc_deg, window_deg
        The rest of the cycles' grid and engine for the validation metrics: angle step
        (deg), firing TDC of each scored cylinder within the cycle (deg) and each
        cylinder's window (deg), as :func:`crankpress.model.evaluate.cycle_errors` takes
        them. :func:`crankpress.model.workflow.train_bundle` sets all four from the data.
    """

    alpha_v: float = 0.9
    alpha_w: float = 0.9
    mu_v: float = 10.0
    mu_w: float = 10.0
    eps_switch: float = 0.01
    dead_zone_bar: float = 0.0
    jacobian_clip: float = 1.0e3
    n_epochs: int = 1000
    cycles_per_epoch: int = 10
    block_schedule: str = "rotate"
    selection: str = "pmax_theta"
    init_w_range: float = 0.5
    init_v_range: float = 0.1
    seed: int = 0
    theta0_deg: float = CYCLE_START_DEG
    step_deg: float = 1.0
    firing_tdc_deg: tuple = FIRING_TDC_DEG
    window_deg: float = 240.0

    def __post_init__(self) -> None:
        if self.block_schedule not in ("repeat", "rotate"):
            raise ValueError(f"block_schedule must be 'repeat' or 'rotate', "
                             f"got {self.block_schedule!r}")
        if self.selection not in ("pmax_theta", "mse"):
            raise ValueError(f"selection must be 'pmax_theta' or 'mse', got {self.selection!r}")
        if not (self.alpha_v > 0 and self.alpha_w > 0 and self.mu_v >= 0 and self.mu_w >= 0):
            raise ValueError("need alpha > 0 and mu >= 0")
        if self.n_epochs < 1 or self.cycles_per_epoch < 1:
            raise ValueError("need n_epochs >= 1 and cycles_per_epoch >= 1")


@dataclass(eq=False)
class TrainResult:
    """Outcome of a training run.

    Attributes
    ----------
    model : NarxModel
        Static weights of the best epoch.
    best_epoch : int
        1-based epoch of ``model``.
    curves : dict of ndarray
        Per epoch: ``train_rmse_bar`` (online, during the presentation),
        ``val_rmse_bar``, ``val_pmax_abs_pct``, ``val_theta_abs_deg`` (static weights,
        closed loop), ``rtrl_fraction_v``, ``rtrl_fraction_w``, ``update_fraction``,
        ``max_jacobian_norm``, ``clipped_fraction``.
    final_W, final_V : ndarray
        Online weights at the end of training.
    """

    model: NarxModel
    best_epoch: int
    curves: dict[str, np.ndarray] = field(default_factory=dict)
    final_W: np.ndarray | None = None
    final_V: np.ndarray | None = None


def _as_cycles(u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = np.asarray(u, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    if u.ndim == 2:
        u = u[..., None]
    if u.ndim != 3 or d.ndim != 2 or u.shape[:2] != d.shape:
        raise ValueError(f"need u (n_cycles, spc, n_inputs) and d (n_cycles, spc), "
                         f"got {u.shape} and {d.shape}")
    return u, d


def validation_scores(W: np.ndarray, V: np.ndarray, config: NarxConfig, scaling: Scaling, us_val: np.ndarray,
                      d_val: np.ndarray, theta0_deg: float = CYCLE_START_DEG, step_deg: float = 1.0,
                      firing_tdc_deg: tuple[float, ...] = FIRING_TDC_DEG, window_deg: float = 240.0,
                      base_val: np.ndarray | None = None) -> dict[str, float]:
    """Closed-loop figures of static weights on validation cycles (from zero state); the
    grid and engine arguments as :func:`crankpress.model.evaluate.cycle_errors`.
    ``base_val`` (bar, shape of ``d_val``): a prior's pressure the network's output is added
    to (the network then models the residual ``d - base``)."""
    y, _ = predict_scaled(W, V, config, us_val)
    p = scaling.unscale_target(y).reshape(d_val.shape)
    if base_val is not None:
        p = p + base_val
    if not np.all(np.isfinite(p)):
        return {"rmse_bar": np.inf, "pmax_abs_pct": np.inf, "theta_abs_deg": np.inf}
    s = summarise(cycle_errors(p, d_val, theta0_deg, step_deg, firing_tdc_deg, window_deg))
    return {"rmse_bar": float(np.sqrt(np.mean((p - d_val) ** 2))),
            "pmax_abs_pct": s["pmax_err_pct"]["mean_abs"],
            "theta_abs_deg": s["theta_err_deg"]["mean_abs"]}


def train_narx(u_train: np.ndarray, d_train: np.ndarray, u_val: np.ndarray, d_val: np.ndarray,
               narx_config: NarxConfig | None = None, config: RagdConfig | None = None, *,
               teacher_forced: bool = False, scaling: Scaling | None = None, base_train: np.ndarray | None = None,
               base_val: np.ndarray | None = None, progress: Progress | None = None) -> TrainResult:
    """Train a NARX network online, epoch by epoch, with best-epoch selection.

    Parameters
    ----------
    u_train, u_val : array_like, shape (n_cycles, samples_per_cycle, n_inputs)
        Exogenous inputs (raw units) of the training and validation cycles.
    d_train, d_val : array_like, shape (n_cycles, samples_per_cycle)
        Merged target pressure, bar.
    narx_config : NarxConfig, optional
        Architecture (default 24 hidden, 6/6 delays, inputs from ``u_train``).
    config : RagdConfig, optional
    teacher_forced : bool
        Feed back the measured target and use only the direct gradient (baseline a).
    scaling : Scaling, optional
        Default: fitted on the training cycles (on the residual when ``base_train`` is given).
    base_train, base_val : array_like, shape of ``d_train`` / ``d_val``, optional
        A prior's pressure, bar: the network learns the residual ``d - base`` and the
        epoch is chosen on ``base_val`` + its output against ``d_val``.
    progress : callable, optional
        ``progress(epoch, train_rmse_bar, val_rmse_bar)`` after every epoch.

    Returns
    -------
    TrainResult
    """
    cfg = config or RagdConfig()
    u_train, d_train = _as_cycles(u_train, d_train)
    u_val, d_val = _as_cycles(u_val, d_val)
    n_in = u_train.shape[2]
    if narx_config is None:
        names = ("alpha_rad_s2",) if n_in == 1 else tuple(f"input_{i}" for i in range(n_in))
        narx_config = NarxConfig(n_inputs=n_in, input_names=names)
    if narx_config.n_inputs != n_in:
        raise ValueError(f"narx_config has {narx_config.n_inputs} inputs, u has {n_in}")
    if (base_train is None) != (base_val is None):
        raise ValueError("give both base_train and base_val (a prior's pressure) or neither")
    if base_train is not None:
        base_train, base_val = np.asarray(base_train, dtype=np.float64), np.asarray(base_val, dtype=np.float64)
        if base_train.shape != d_train.shape or base_val.shape != d_val.shape:
            raise ValueError(f"base_train {base_train.shape} / base_val {base_val.shape} must have the shapes of "
                             f"d_train {d_train.shape} / d_val {d_val.shape}")
        d_train = d_train - base_train
    scaling = scaling or Scaling.fit(u_train, d_train)
    spc = d_train.shape[1]
    n_blocks = max(1, d_train.shape[0] // cfg.cycles_per_epoch)
    blocks = []
    for b in range(n_blocks if cfg.block_schedule == "rotate" else 1):
        sl = slice(b * cfg.cycles_per_epoch, (b + 1) * cfg.cycles_per_epoch)
        blocks.append((scaling.scale_inputs(u_train[sl]), scaling.scale_target(d_train[sl])))
    us_val = scaling.scale_inputs(u_val)

    W, V = init_weights(narx_config, cfg.seed, w_range=cfg.init_w_range,
                        v_range=cfg.init_v_range)
    m, n, l_out = narx_config.n_hidden, narx_config.n_regressors, narx_config.output_delay
    x = initial_state(narx_config).regressor
    WT = np.ascontiguousarray(W.T)
    DV, DW = np.zeros((l_out + 1, m + 1)), np.zeros((l_out + 1, n, m))
    pos = np.zeros(1, dtype=np.int64)
    hyp = np.zeros(K.N_HYP)
    hyp[K.H_ALPHA_V], hyp[K.H_ALPHA_W] = cfg.alpha_v, cfg.alpha_w
    hyp[K.H_MU_V], hyp[K.H_MU_W] = cfg.mu_v, cfg.mu_w
    hyp[K.H_EPS_SWITCH] = cfg.eps_switch
    hyp[K.H_DEAD_ZONE] = cfg.dead_zone_bar / scaling.target_scale_bar
    hyp[K.H_JAC_CLIP] = cfg.jacobian_clip

    names = ("train_rmse_bar", "val_rmse_bar", "val_pmax_abs_pct", "val_theta_abs_deg",
             "rtrl_fraction_v", "rtrl_fraction_w", "update_fraction", "max_jacobian_norm",
             "clipped_fraction")
    curves = {k: np.full(cfg.n_epochs, np.nan) for k in names}
    best = (np.inf, 0, W.copy(), V.copy())
    for epoch in range(cfg.n_epochs):
        us, ds = blocks[epoch % len(blocks)]
        WT_sum, V_sum, stats = np.zeros_like(WT), np.zeros_like(V), np.zeros(K.N_STATS)
        K.ragd_presentation(WT, V, us, ds, x, DV, DW, pos, hyp, teacher_forced,
                             WT_sum, V_sum, stats)
        T = us.shape[0]
        W_avg, V_avg = np.ascontiguousarray(WT_sum.T) / T, V_sum / T
        sc = validation_scores(W_avg, V_avg, narx_config, scaling, us_val, d_val, cfg.theta0_deg, cfg.step_deg,
                               cfg.firing_tdc_deg, cfg.window_deg, base_val)
        row = {"train_rmse_bar": np.sqrt(stats[K.S_SSE] / T) * scaling.target_scale_bar,
               "val_rmse_bar": sc["rmse_bar"], "val_pmax_abs_pct": sc["pmax_abs_pct"],
               "val_theta_abs_deg": sc["theta_abs_deg"],
               "rtrl_fraction_v": stats[K.S_N_RTRL_V] / max(stats[K.S_N_UPDATES], 1.0),
               "rtrl_fraction_w": stats[K.S_N_RTRL_W] / max(stats[K.S_N_UPDATES], 1.0),
               "update_fraction": stats[K.S_N_UPDATES] / T,
               "max_jacobian_norm": stats[K.S_MAX_JAC],
               "clipped_fraction": stats[K.S_N_CLIPPED] / T}
        for k, v in row.items():
            curves[k][epoch] = v
        score = (sc["rmse_bar"] ** 2 if cfg.selection == "mse"
                 else sc["pmax_abs_pct"] + sc["theta_abs_deg"])
        if np.isfinite(score) and score < best[0]:
            best = (score, epoch + 1, W_avg, V_avg)
        if progress is not None:
            progress(epoch + 1, row["train_rmse_bar"], row["val_rmse_bar"])
        if not (np.all(np.isfinite(WT)) and np.all(np.isfinite(V))):
            break
    info = {"trainer": "teacher_forced" if teacher_forced else "ragd",
            "best_epoch": int(best[1]), "ragd_config": asdict(cfg),
            "n_train_cycles": int(d_train.shape[0]), "n_val_cycles": int(d_val.shape[0]),
            "samples_per_cycle": int(spc)}
    model = NarxModel(narx_config, scaling, np.array(best[2]), np.array(best[3]), info)
    return TrainResult(model, int(best[1]), curves, np.ascontiguousarray(WT.T), V.copy())


def train_ragd(u_train: np.ndarray, d_train: np.ndarray, u_val: np.ndarray, d_val: np.ndarray,
               config: RagdConfig | None = None, narx_config: NarxConfig | None = None, *,
               scaling: Scaling | None = None, progress: Progress | None = None) -> TrainResult:
    """RAGD (closed-loop, fully recurrent) training; see :func:`train_narx`."""
    return train_narx(u_train, d_train, u_val, d_val, narx_config, config,
                      teacher_forced=False, scaling=scaling, progress=progress)


@dataclass(frozen=True, eq=False)
class PriorState:
    """Streaming state of a network on a prior: the prior's state and the network's."""

    prior: Any
    network: N.NarxState


@dataclass(eq=False)
class RagdEstimator:
    """The NARX network trained by RAGD, run closed loop: the model stage's estimator.

    Follows :class:`crankpress.model.estimator.Estimator`. Before :meth:`fit` it holds the
    training settings; after it (or :meth:`from_dict`) the network of the best epoch.

    With a ``prior`` (an estimator, e.g. :class:`crankpress.model.baselines.LaggedInverse`)
    the prior is fitted first on the same cycles and the network learns what it misses:
    the reconstruction is ``prior + network``, the epoch is chosen on that sum.

    Parameters
    ----------
    narx : NarxConfig, optional
        Architecture (see :func:`train_narx`).
    config : RagdConfig, optional
        Trainer settings.
    scaling : Scaling, optional
        Input/target scaling (default: fitted on the training cycles). With a prior, only
        its input part is used; the target's is fitted on the residual.
    model : NarxModel, optional
        The trained network (set by :meth:`fit`).
    prior : estimator, optional
        Fitted by :meth:`fit` (or loaded with the network).
    debias : bool
        With an inverse-model prior, after training: take the sum's mean error at each cycle
        position over the training cycles off the prior's constant terms (:meth:`fit`).

    Attributes
    ----------
    result : TrainResult or None
        The last :meth:`fit` (curves, best epoch, final online weights); ``None`` when loaded.
    debias_rms_bar : float or None
        The RMS over the cycle of the offset :meth:`fit` took off (None: none taken).
    """

    kind: ClassVar[str] = EstimatorKind.RAGD.value
    #: Feed back the measured target during training (the teacher-forced baseline).
    teacher_forced: ClassVar[bool] = False

    narx: NarxConfig | None = None
    config: RagdConfig | None = None
    scaling: Scaling | None = None
    model: NarxModel | None = None
    result: TrainResult | None = field(default=None, repr=False)
    prior: Estimator | None = None
    debias: bool = True
    debias_rms_bar: float | None = field(default=None, repr=False)

    def fit(self, u_train: np.ndarray, d_train: np.ndarray, u_val: np.ndarray | None = None,
            d_val: np.ndarray | None = None, *, progress: Progress | None = None,
            chains: Sequence[np.ndarray] | None = None) -> RagdEstimator:
        """Train by :func:`train_narx`; the validation cycles choose the epoch (required). ``chains``: the
        runs of consecutive cycles among the training then validation cycles, for an inverse-model
        prior (:meth:`crankpress.model.baselines.InverseModel.fit`); the network ignores them.

        With an inverse-model prior and :attr:`debias`, the reconstruction's mean error at each cycle
        position over the training cycles (the network of the chosen epoch closed loop over them, on
        its prior's pressure) is then taken off the prior's constant terms
        (:meth:`~crankpress.model.baselines.InverseModel.shift`): the residual the network learns has
        zero mean at every position, but its closed-loop output does not, and an offset of a tenth of
        a bar over the stroke moves the net IMEP by several per cent while the pressure MSE that
        trains the network barely sees it (docs/model.md, *RAGD on a prior*)."""
        from crankpress.model.baselines import InverseModel

        if u_val is None or d_val is None:
            raise ValueError(f"{type(self).__name__} chooses its epoch on validation cycles: give u_val and d_val")
        scaling, base = self.scaling, {}
        if isinstance(self.prior, InverseModel) and chains is not None:
            self.prior.fit(u_train, d_train, u_val, d_val, chains=chains)
            both = self.prior.predict_chained(np.concatenate([u_train, u_val]), chains)
            base = {"base_train": both[:len(u_train)], "base_val": both[len(u_train):]}
        elif self.prior is not None:
            self.prior.fit(u_train, d_train, u_val, d_val)
            base = {"base_train": self.prior.predict(u_train), "base_val": self.prior.predict(u_val)}
        if self.prior is not None and scaling is not None:
            resid = Scaling.fit(u_train, np.asarray(d_train, dtype=np.float64) - base["base_train"])
            scaling = replace(scaling, target_offset_bar=resid.target_offset_bar,
                              target_scale_bar=resid.target_scale_bar)
        self.result = train_narx(u_train, d_train, u_val, d_val, self.narx, self.config,
                                 teacher_forced=self.teacher_forced, scaling=scaling, progress=progress, **base)
        self.model = self.result.model
        self.debias_rms_bar = None
        if self.debias and isinstance(self.prior, InverseModel) and base:
            err = base["base_train"] + N.predict_closed_loop(self.model, u_train) - np.asarray(d_train, np.float64)
            offset = err.mean(axis=0)
            self.prior.shift(offset)
            self.debias_rms_bar = float(np.sqrt(np.mean(offset ** 2)))
        return self

    def _trained(self) -> NarxModel:
        if self.model is None:
            raise ValueError(f"{type(self).__name__} is not trained: call fit() or from_dict() first")
        return self.model

    def predict(self, u: np.ndarray) -> np.ndarray:
        """Closed loop from zero delay lines, :func:`crankpress.model.narx.predict_closed_loop`
        (plus the prior's pressure, if any)."""
        p = N.predict_closed_loop(self._trained(), u)
        return p if self.prior is None else self.prior.predict(u) + p

    def initial_state(self) -> N.NarxState | PriorState:
        """Zero delay lines (with a prior: :class:`PriorState` of both starts)."""
        state = N.initial_state(self._trained())
        return state if self.prior is None else PriorState(self.prior.initial_state(), state)

    def predict_stream(self, state: Any, u_block: np.ndarray) -> tuple[Any, np.ndarray]:
        """One block, :func:`crankpress.model.narx.predict_stream` (bit-exact for any cut)."""
        if self.prior is None:
            return N.predict_stream(self._trained(), state, u_block)
        ps, p0 = self.prior.predict_stream(state.prior, u_block)
        ns, p1 = N.predict_stream(self._trained(), state.network, u_block)
        return PriorState(ps, ns), p0 + p1

    def to_dict(self) -> dict[str, Any]:
        """The network's document (format ``crankpress.narx/1``, weights ``W``, ``V`` as arrays);
        with a prior, format ``crankpress.narx/2`` and the prior's document under ``prior``
        (``{"kind": ..., **to_dict()}``)."""
        doc = model_document(self._trained())
        if self.prior is not None:
            doc["format"] = FORMAT_PRIOR
            prior = self.prior.to_dict()  # nested: its arrays as lists (JSON floats round-trip exactly)
            doc["prior"] = {"kind": self.prior.kind,
                            **{k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in prior.items()}}
        return doc

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RagdEstimator:
        """Inverse of :meth:`to_dict` (a model file's content)."""
        prior = None
        if data.get("format") == FORMAT_PRIOR:
            from crankpress.model.estimator import estimator_kinds

            doc = data.get("prior")
            kinds = estimator_kinds()
            if not isinstance(doc, dict) or doc.get("kind") not in kinds or doc["kind"] in ("ragd", "teacher_forced"):
                got = doc.get("kind") if isinstance(doc, dict) else doc
                raise ModelFileError(f"{cls.kind}: format {FORMAT_PRIOR} needs its prior (an object with the kind "
                                     f"of a fitted baseline), got {got!r}")
            prior = kinds[doc["kind"]].from_dict({k: v for k, v in doc.items() if k != "kind"})
            data = {**{k: v for k, v in data.items() if k != "prior"}, "format": FORMAT}
        model = model_from_document(data, cls.kind)
        return cls(model.config, scaling=model.scaling, model=model, prior=prior)


def closed_loop_derivatives(W: np.ndarray, V: np.ndarray, config: NarxConfig,
                            us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-loop outputs and their RTRL total derivatives at fixed weights.

    Parameters
    ----------
    W, V : ndarray
        Weights, shapes (m, n) and (m + 1,).
    config : NarxConfig
    us : ndarray, shape (T, n_inputs)
        Scaled inputs; the run starts from zero delay lines.

    Returns
    -------
    y : ndarray, shape (T,)
    dy_dV : ndarray, shape (T, m + 1)
    dy_dW : ndarray, shape (T, m, n)
    """
    W = np.ascontiguousarray(W, dtype=np.float64)
    V = np.ascontiguousarray(V, dtype=np.float64)
    us = np.ascontiguousarray(us, dtype=np.float64).reshape(len(us), -1)
    m, n, l_out = W.shape[0], W.shape[1], config.output_delay
    T = us.shape[0]
    y, dV, dWT = np.empty(T), np.empty((T, m + 1)), np.empty((T, n, m))
    K.closed_loop_derivatives_kernel(np.ascontiguousarray(W.T), V, us,
                               initial_state(config).regressor, np.zeros((l_out + 1, m + 1)),
                               np.zeros((l_out + 1, n, m)), y, dV, dWT)
    return y, dV, np.ascontiguousarray(dWT.transpose(0, 2, 1))
