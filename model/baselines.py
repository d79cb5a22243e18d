"""Baselines to put beside RAGD: teacher forcing, the physical inverse, the average cycle.

Every baseline is an estimator (:class:`crankpress.model.estimator.Estimator`): fitted on
the training cycles, it predicts merged pressure (bar) of shape
``(n_cycles, samples_per_cycle)`` from inputs of shape
``(n_cycles, samples_per_cycle, n_inputs)``, whole cycles or streamed block by block, and
stores itself as plain data.

(a) :class:`TeacherForced` (:func:`train_teacher_forced`) - the same NARX network trained
    series-parallel (the measured target is fed back during training), then run closed loop.
(b) :class:`PhysicalInverse` - the slider-crank torque equation (docs/method.md section 5)
    solved for the firing cylinder's pressure, Tikhonov-regularised near TDC.
(c) :class:`AverageCycle` - the training set's average cycle, repeated.
(d) :class:`InverseModel` - a Dunne & Bennett style inverse model: pressure regressed on
    crank angle, speed, acceleration and jerk with Chebyshev bases, by least squares.
(e) :class:`LaggedInverse` - the same, first order, with accelerations a few degrees
    earlier as extra columns: RAGD's prior across operating points, scored on its own too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np

from crankpress.conventions import CYCLE_DEG, CYCLE_START_DEG, PA_PER_BAR
from crankpress.engine import EngineGeometry
from crankpress.model._jit import njit
from crankpress.model.estimator import CyclePosition, EstimatorKind, Progress
from crankpress.model.evaluate import MSE_WINDOW_DEG
from crankpress.model.narx import NarxConfig, Scaling
from crankpress.model.ragd import RagdConfig, RagdEstimator, TrainResult, train_narx

__all__ = ["TeacherForced", "train_teacher_forced", "PhysicalInverse", "AverageCycle", "InverseModel",
           "LaggedInverse", "KinematicHistory", "chebyshev_columns", "driveline_filter"]


class TeacherForced(RagdEstimator):
    """The NARX network trained series-parallel (:func:`train_teacher_forced`), used closed loop.

    Everything else as :class:`crankpress.model.ragd.RagdEstimator` (same parameters,
    trainer, rates, epochs and closed-loop epoch selection).
    """

    kind: ClassVar[str] = EstimatorKind.TEACHER_FORCED.value
    teacher_forced: ClassVar[bool] = True


def train_teacher_forced(u_train: np.ndarray, d_train: np.ndarray, u_val: np.ndarray,
                         d_val: np.ndarray, config: RagdConfig | None = None,
                         narx_config: NarxConfig | None = None, *, scaling: Scaling | None = None,
                         progress: Progress | None = None) -> TrainResult:
    """Series-parallel training of the NARX network; the model is used closed loop.

    Same trainer, rates, epochs, time averaging and closed-loop best-epoch selection as
    RAGD, but the fed-back outputs during training are the measured target, so the
    gradient is the plain back-propagation one. ``scaling``: as in :func:`train_narx`.
    """
    return train_narx(u_train, d_train, u_val, d_val, narx_config, config,
                      teacher_forced=True, scaling=scaling, progress=progress)


def grid_mismatch(what: str, trained: int, got: int) -> str:
    """The error of an estimator fitted on cycles of ``trained`` samples given cycles of ``got``
    (a recording processed with another ``--step``): both grids in deg and what to do."""
    return (f"{what} was fitted on cycles of {trained} samples ({CYCLE_DEG / trained:g} deg); these have {got} "
            f"({CYCLE_DEG / got:g} deg, another angle grid step): process the recording with the model's step "
            f"(`crankpress process --step {CYCLE_DEG / trained:g}`) or retrain the model on recordings of this step")


@dataclass
class AverageCycle:
    """The training set's average cycle, repeated for every predicted cycle."""

    kind: ClassVar[str] = EstimatorKind.AVERAGE_CYCLE.value

    mean_cycle_bar: np.ndarray | None = None

    def fit(self, u_train: np.ndarray, d_train: np.ndarray, u_val: np.ndarray | None = None,
            d_val: np.ndarray | None = None, *, progress: Progress | None = None) -> AverageCycle:
        """Average of ``d_train`` (n_cycles, spc) over cycles; the inputs are ignored."""
        self.mean_cycle_bar = np.asarray(d_train, dtype=np.float64).mean(axis=0)
        return self

    def _mean(self) -> np.ndarray:
        if self.mean_cycle_bar is None:
            raise ValueError("AverageCycle is not trained: call fit first")
        return self.mean_cycle_bar

    def predict(self, u: np.ndarray) -> np.ndarray:
        """``mean_cycle_bar`` tiled to ``u.shape[:2]``; ValueError when the cycles have another length."""
        n_cycles, spc = np.shape(u)[:2]
        mean = self._mean()
        if spc != mean.shape[0]:
            raise ValueError(grid_mismatch("the average cycle", mean.shape[0], spc))
        return np.tile(mean, (n_cycles, 1))

    def initial_state(self) -> CyclePosition:
        """At the start of a cycle."""
        return CyclePosition()

    def predict_stream(self, state: CyclePosition, u_block: np.ndarray) -> tuple[CyclePosition, np.ndarray]:
        """The average cycle's samples at the positions of this block."""
        mean = self._mean()
        state, idx = state.advance(np.shape(u_block)[0], mean.shape[0])
        return state, mean[idx]

    def to_dict(self) -> dict[str, Any]:
        """``{"mean_cycle_bar": ndarray (spc,)}``."""
        return {"mean_cycle_bar": np.asarray(self.mean_cycle_bar, dtype=np.float64)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AverageCycle:
        """Inverse of :meth:`to_dict`."""
        return cls(np.asarray(data["mean_cycle_bar"], dtype=np.float64))


@dataclass
class PhysicalInverse:
    """Inverse of the gas-torque equation for the firing cylinder, regularised at TDC.

    ``I_c alpha = (p - p_0) A dx/dtheta`` is solved for ``p`` with the Tikhonov form
    ``p = p_0 + I_c alpha s / (s^2 + eps^2)``, ``s = A dx/dtheta`` (local angle of the
    cylinder owning the merged window), and clipped to ``[p_lo, p_hi]``. ``I_c`` and
    ``p_0`` are fitted by least squares on the training cycles where ``|s|`` is large;
    ``eps`` (a fraction of ``max |s|``) is chosen on the training cycles by the pressure
    MSE over -30..+60 deg. The other cylinders' torques are ignored (their pressure is
    low while one cylinder fires).

    Parameters
    ----------
    geometry : EngineGeometry, optional
        The engine of the training recording (firing TDCs corrected); None = the built-in
        default engine. Stored with the fitted constants.
    input_index : int
        Which input column is the crank acceleration (rad/s^2).
    theta0_deg, step_deg : float
        Crank angle of sample 0 of each cycle and grid step, deg.
    eps_fractions : sequence of float
        Candidate regularisation levels.
    """

    kind: ClassVar[str] = EstimatorKind.PHYSICAL_INVERSE.value

    geometry: EngineGeometry | None = None
    input_index: int = 0
    theta0_deg: float = CYCLE_START_DEG
    step_deg: float = 1.0
    eps_fractions: tuple = (0.02, 0.05, 0.1, 0.2, 0.3, 0.5)
    inertia_kg_m2: float = np.nan
    p0_bar: float = np.nan
    eps_fraction: float = np.nan
    p_lo_bar: float = np.nan
    p_hi_bar: float = np.nan

    def _lever_m3(self, spc: int) -> tuple[np.ndarray, np.ndarray]:
        """``s(theta) = A dx/dtheta`` of the firing cylinder and the local angle, per sample."""
        geo = self.geometry or EngineGeometry()
        th = self.theta0_deg + self.step_deg * np.arange(spc)
        tdc = np.asarray(geo.firing_tdc_deg)
        local = np.mod(th[:, None] - tdc[None, :] + 0.5 * CYCLE_DEG, CYCLE_DEG) - 0.5 * CYCLE_DEG
        owner = np.argmin(np.abs(local), axis=1)
        loc = local[np.arange(spc), owner]
        return geo.piston_area_m2 * geo.dx_dtheta_m_per_rad(loc), loc

    def _alpha(self, u: np.ndarray, ndim: int = 3) -> np.ndarray:
        """The acceleration column of ``u`` (``ndim``: dimensions of ``u`` with the input axis)."""
        a = np.asarray(u, dtype=np.float64)
        return a[..., self.input_index] if a.ndim == ndim else a

    def fit(self, u_train: np.ndarray, d_train: np.ndarray, u_val: np.ndarray | None = None,
            d_val: np.ndarray | None = None, *, progress: Progress | None = None) -> PhysicalInverse:
        """Fit ``I_c``, ``p_0``, ``eps`` and the clipping range on training cycles.

        The validation cycles are not used (``eps`` is chosen on the training cycles).
        """
        alpha = self._alpha(u_train)
        d = np.asarray(d_train, dtype=np.float64)
        s, loc = self._lever_m3(d.shape[1])
        good = np.abs(s) > 0.3 * np.abs(s).max()
        # I alpha = (p - p0) s PA_PER_BAR  ->  p s = (I / PA) alpha + p0 s
        lhs = (d[:, good] * s[good]).ravel()
        A = np.stack([np.broadcast_to(alpha[:, good], d[:, good].shape).ravel() / PA_PER_BAR,
                      np.broadcast_to(s[good], d[:, good].shape).ravel()], axis=1)
        (inertia, p0), *_ = np.linalg.lstsq(A, lhs, rcond=None)
        self.inertia_kg_m2, self.p0_bar = float(inertia), float(p0)
        self.p_lo_bar, self.p_hi_bar = float(d.min()), float(1.5 * d.max())
        win = (loc >= MSE_WINDOW_DEG[0]) & (loc <= MSE_WINDOW_DEG[1])
        best = (np.inf, self.eps_fractions[0])
        for frac in self.eps_fractions:
            self.eps_fraction = float(frac)
            err = np.mean((self.predict(u_train)[:, win] - d[:, win]) ** 2)
            best = min(best, (err, float(frac)))
        self.eps_fraction = best[1]
        return self

    def _pressure_bar(self, alpha: np.ndarray, s: np.ndarray, s_max: float) -> np.ndarray:
        """The regularised inverse at levers ``s`` (``s_max``: ``max |s|`` over the cycle)."""
        eps = self.eps_fraction * s_max
        p = self.p0_bar + (self.inertia_kg_m2 * alpha / PA_PER_BAR) * s / (s**2 + eps**2)
        return np.clip(p, self.p_lo_bar, self.p_hi_bar)

    def predict(self, u: np.ndarray) -> np.ndarray:
        """Pressure (bar), shape ``(n_cycles, spc)``."""
        alpha = self._alpha(u)
        s, _ = self._lever_m3(alpha.shape[1])
        return self._pressure_bar(alpha, s, np.abs(s).max())

    def initial_state(self) -> CyclePosition:
        """At the start of a cycle (``theta0_deg``)."""
        return CyclePosition()

    def predict_stream(self, state: CyclePosition, u_block: np.ndarray) -> tuple[CyclePosition, np.ndarray]:
        """The inverse sample by sample; the cycle has ``720 / step_deg`` samples."""
        alpha = self._alpha(u_block, ndim=2)
        s, _ = self._lever_m3(int(round(CYCLE_DEG / self.step_deg)))
        state, idx = state.advance(alpha.shape[0], s.shape[0])
        return state, self._pressure_bar(alpha, s[idx], np.abs(s).max())

    def to_dict(self) -> dict[str, Any]:
        """Settings, fitted constants and the geometry (left out for the default engine, as
        older files have it)."""
        doc = {k: v for k, v in asdict(self).items() if k != "geometry"}
        doc["eps_fractions"] = [float(v) for v in doc["eps_fractions"]]
        out = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in doc.items()}
        g = self.geometry
        if g is None:
            return out
        out["geometry"] = {
            "bore_m": g.bore_m, "stroke_m": g.stroke_m, "conrod_m": g.conrod_m,
            "compression_ratio": g.compression_ratio, "n_cylinders": g.n_cylinders,
            "firing_tdc_deg": [float(t) for t in g.firing_tdc_deg]}
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PhysicalInverse:
        """Inverse of :meth:`to_dict` (files without ``geometry``: the default engine)."""
        geo = data.get("geometry")
        if geo is not None:
            geo = EngineGeometry(**{**geo, "firing_tdc_deg": tuple(geo["firing_tdc_deg"])})
        return cls(**{**data, "eps_fractions": tuple(data["eps_fractions"]), "geometry": geo})


def chebyshev_columns(x: np.ndarray, order: int) -> list[np.ndarray]:
    """``[T_1(x), ..., T_order(x)]`` by the three-term recurrence (elementwise, no BLAS)."""
    cols, t_prev, t = [], np.ones_like(x), x
    two_x = 2.0 * x
    for k in range(order):
        cols.append(t)
        if k + 1 < order:  # (the next term only when it is asked for)
            t_prev, t = t, two_x * t - t_prev
    return cols


@dataclass(frozen=True)
class KinematicHistory:
    """Streaming state of :class:`InverseModel`: position in the cycle and the last input rows.

    ``sample``: index within the cycle of the next sample; ``last_rows``: the previous
    samples' inputs (two for the inverse model, more for :class:`LaggedInverse`; oldest
    first) as tuples, ``None`` at the start of a record; ``filter_state``: the driveline
    filter's ``(z, z')`` after the last sample (:func:`driveline_filter`), ``None`` without
    one or at the start of a record (zero).
    """

    sample: int = 0
    last_rows: tuple | None = None
    filter_state: tuple | None = None


@njit
def _driveline_kernel(alpha: np.ndarray, omega: np.ndarray, step_rad: float, w_rad_s: float, zeta: float,
                      z0: float, zd0: float) -> tuple[np.ndarray, np.ndarray]:
    n = alpha.shape[0]
    z_out, zd_out = np.empty(n), np.empty(n)
    sigma = zeta * w_rad_s
    wd = w_rad_s * np.sqrt(1.0 - zeta * zeta)
    w2 = w_rad_s * w_rad_s
    z, zd = z0, zd0
    for k in range(n):
        dt = step_rad / omega[k]
        e = np.exp(-sigma * dt)
        c, s = np.cos(wd * dt), np.sin(wd * dt)
        p11 = e * (c + sigma / wd * s)
        p12 = e * s / wd
        p21 = -e * w2 / wd * s
        p22 = e * (c - sigma / wd * s)
        g1 = (1.0 - p11) / w2
        g2 = p12
        z, zd = p11 * z + p12 * zd + g1 * alpha[k], p21 * z + p22 * zd + g2 * alpha[k]
        z_out[k], zd_out[k] = z, zd
    return z_out, zd_out


def driveline_filter(alpha_rad_s2: np.ndarray, omega_rad_s: np.ndarray, step_deg: float, mode_hz: float,
                     zeta: float, state: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """The twist ``z`` and its rate ``z'`` of a driveline mode driven by the crank acceleration, in time.

    ``z'' + 2 zeta w z' + w^2 z = alpha``, ``w = 2 pi mode_hz``, stepped once per sample of the
    angle grid over ``dt_k = step / omega_k`` with the acceleration held over the step that ends
    at sample ``k`` (exact zero-order hold: ``x_k = expm(A dt_k) x_{k-1} + A^-1 (expm(A dt_k) - I)
    B alpha_k``). A mode is fixed in hertz, so this is the same filter at every speed.

    Parameters
    ----------
    alpha_rad_s2, omega_rad_s : ndarray (n,)
        Crank acceleration and speed (> 0) per sample of a record segment.
    step_deg : float
        Angle grid step, deg.
    mode_hz, zeta : float
        The mode's frequency (> 0) and damping ratio (0 <= zeta < 1).
    state : (float, float)
        ``(z, z')`` before the first sample (zero at the start of a record).

    Returns
    -------
    z, z_rate : ndarray (n,)
        After each sample (rad s^2 per rad/s^2 units: s^2 and s).
    """
    if not (mode_hz > 0.0 and 0.0 <= zeta < 1.0):
        raise ValueError(f"driveline mode {mode_hz} Hz, damping ratio {zeta}: need a frequency > 0 and "
                         "0 <= damping ratio < 1")
    a = np.ascontiguousarray(alpha_rad_s2, dtype=np.float64)
    w = np.ascontiguousarray(omega_rad_s, dtype=np.float64)
    return _driveline_kernel(a, w, float(np.deg2rad(step_deg)), 2.0 * np.pi * float(mode_hz), float(zeta),
                             float(state[0]), float(state[1]))


@dataclass
class InverseModel:
    """Dunne & Bennett style inverse model: pressure regressed on angle, speed, acceleration, jerk.

    The cycle is cut into angle windows of ``window_deg``; in window ``w``::

        p = sum_a c_wa T_a(x_theta) + sum_v sum_{b=1..K} c_wvb T_b(x_v)

    ``x_theta`` the angle within the window mapped to [-1, 1] (Chebyshev order
    ``min(angle_order, samples per window - 1)``), ``x_v`` each kinematic variable ``v`` of
    (omega, alpha, jerk) mapped to [-1, 1] by its range over the training samples of the
    window (clipped to +-``clip``). Jerk is the angle-domain backward difference of the
    acceleration, ``(alpha_k - alpha_{k-1}) / step`` (rad/s^2 per rad; the first sample of a
    record has jerk 0); without an acceleration input, ``alpha = omega (omega_k -
    omega_{k-1}) / step``; without a speed input, omega is left out. Fitted by ridge least
    squares per window (SVD of each window's design matrix); the Chebyshev order ``K`` and
    window width are chosen on the validation cycles (pressure MSE over the whole cycle),
    the ridge level per window.

    Parameters
    ----------
    omega_index, alpha_index : int or None
        Input columns of the crank speed (rad/s) and acceleration (rad/s^2); at least one.
    step_deg : float
        Grid step, deg.
    orders, window_degs, ridges : tuple
        Candidates of ``K``, of the window width (deg) and of the ridge level (relative to
        the largest squared singular value of the window).
    angle_order : int
        Chebyshev order in the angle within a window.
    clip : float
        Bound of the mapped inputs (limits extrapolation outside the trained range).
    """

    kind: ClassVar[str] = EstimatorKind.INVERSE_MODEL.value

    omega_index: int | None = 1
    alpha_index: int | None = 0
    step_deg: float = 1.0
    orders: tuple = (1, 2, 3)
    window_degs: tuple = (1.0, 6.0)
    ridges: tuple = (0.0, 1e-8, 1e-6, 1e-4, 1e-2)
    angle_order: int = 2
    clip: float = 1.5
    order: int = 0
    window_deg: float = np.nan
    samples_per_cycle: int = 0
    centre: np.ndarray | None = None  # (n_windows, n_vars) centre of each mapped variable
    half_range: np.ndarray | None = None  # (n_windows, n_vars)
    coef: np.ndarray | None = None  # (n_windows, n_features)

    def __post_init__(self) -> None:
        if self.omega_index is None and self.alpha_index is None:
            raise ValueError("InverseModel needs a speed (omega) or an acceleration (alpha) input")

    # ---- features --------------------------------------------------------------------

    def _variables(self, flat: np.ndarray, history: np.ndarray) -> np.ndarray:
        """(n, n_vars) kinematic variables of a record segment; ``history``: the 2 rows before it."""
        rows = np.concatenate([history, flat], axis=0)
        step = np.deg2rad(self.step_deg)
        if self.alpha_index is not None:
            alpha = rows[:, self.alpha_index]
        else:
            w = rows[:, self.omega_index]
            alpha = np.concatenate([w[:1] * 0.0, w[1:] * (w[1:] - w[:-1]) / step])
        jerk = (alpha[2:] - alpha[1:-1]) / step
        cols = [] if self.omega_index is None else [rows[2:, self.omega_index]]
        cols += [alpha[2:], jerk]
        return np.stack(cols, axis=1)

    def _n_window(self, window_deg: float) -> int:
        return max(1, int(round(window_deg / self.step_deg)))

    def _angle_columns(self, pos: np.ndarray, n_w: int) -> list[np.ndarray]:
        """The angle terms of a window of ``n_w`` samples at positions ``pos`` within it: the constant,
        then Chebyshev terms of the position mapped to [-1, 1]."""
        x_th = (2.0 * pos + 1.0) / n_w - 1.0
        return [np.ones(pos.shape[0])] + chebyshev_columns(x_th, min(self.angle_order, n_w - 1))

    def _features(self, v: np.ndarray, idx: np.ndarray, order: int, n_w: int, centre: np.ndarray,
                  half: np.ndarray) -> list[np.ndarray]:
        """Feature columns at cycle positions ``idx`` of variables ``v`` (n, n_vars)."""
        win = idx // n_w
        cols = self._angle_columns(idx % n_w, n_w)
        x = np.clip((v - centre[win]) / half[win], -self.clip, self.clip)
        for j in range(v.shape[1]):
            cols += chebyshev_columns(x[:, j], self._variable_order(j, order))
        return cols

    def _variable_order(self, j: int, order: int) -> int:
        """The Chebyshev order of kinematic variable ``j`` in a fit of order ``order`` (every one: ``order``)."""
        return order

    @staticmethod
    def _combine(cols: list[np.ndarray], coef: np.ndarray, win: np.ndarray) -> np.ndarray:
        """``sum_f cols[f] * coef[win, f]`` in a fixed order (the same per sample however cut): each
        feature's coefficients gathered as one contiguous column, not the rows of all at once (five
        times faster on a 400-cycle recording, the same bits)."""
        by_feature = np.ascontiguousarray(coef.T)
        p = cols[0] * by_feature[0][win]
        term = np.empty_like(p)
        for f in range(1, len(cols)):
            np.take(by_feature[f], win, out=term)
            term *= cols[f]
            p += term
        return p

    def _record_variables(self, u: np.ndarray) -> np.ndarray:
        flat = np.asarray(u, dtype=np.float64).reshape(-1, np.shape(u)[-1])
        return self._segment(flat, np.repeat(flat[:1], self._history_rows(), axis=0), None)[0]

    def _chained_variables(self, u: np.ndarray, chains: Sequence[np.ndarray] | None) -> np.ndarray:
        """:meth:`_record_variables` of the cycles ``u`` (n, spc, channels), each run of ``chains`` one record.

        ``chains``: index arrays into the cycles of ``u`` that together hold every cycle once, each a
        run of consecutive cycles of one recording in recording order (:func:`crankpress.model.multi.
        consecutive_runs`): the history and the driveline filter's state carry from cycle to cycle of
        a run wherever its cycles lie in ``u``, bit for bit as a record of the run alone. None: ``u``
        is one record.
        """
        if chains is None:
            return self._record_variables(u)
        u = np.asarray(u, dtype=np.float64)
        order = np.concatenate([np.asarray(c, dtype=np.intp) for c in chains]) if len(chains) else np.zeros(0, np.intp)
        if order.size != u.shape[0] or not np.array_equal(np.sort(order), np.arange(u.shape[0])):
            raise ValueError(f"chains hold {order.size} cycle indices; they must hold each of the {u.shape[0]} "
                             "cycles once")
        parts = [self._record_variables(u[np.asarray(c, dtype=np.intp)]) for c in chains if len(c)]
        out = np.empty((u.shape[0] * u.shape[1], parts[0].shape[1]))
        rows = (order[:, None] * u.shape[1] + np.arange(u.shape[1])[None, :]).reshape(-1)
        out[rows] = np.concatenate(parts)
        return out

    def _segment(self, flat: np.ndarray, history: np.ndarray,
                 filter_state: tuple | None) -> tuple[np.ndarray, tuple | None, np.ndarray]:
        """:meth:`_variables` of a segment, the recursive state after it (none here) and the rows
        to keep as history (the inputs)."""
        return self._variables(flat, history), None, flat

    def _history_rows(self) -> int:
        """Input rows before a segment that :meth:`_variables` needs (jerk: two)."""
        return 2

    # ---- fitting ---------------------------------------------------------------------

    def _solve(self, v: np.ndarray, d: np.ndarray, order: int,
               n_w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-window SVD of the design matrix: ``(centre, half, U^T d, s, Vt)``."""
        n_cyc, spc = d.shape
        n_win = -(-spc // n_w)
        idx = np.tile(np.arange(spc), n_cyc)
        pad = n_win * n_w - spc
        vw = np.pad(v.reshape(n_cyc, spc, -1), ((0, 0), (0, pad), (0, 0)), mode="edge")
        vw = vw.reshape(n_cyc, n_win, n_w, -1)
        lo, hi = vw.min(axis=(0, 2)), vw.max(axis=(0, 2))
        centre = 0.5 * (hi + lo)
        half = np.where(hi > lo, 0.5 * (hi - lo), 1.0)
        X = np.stack(self._features(v, idx, order, n_w, centre, half), axis=1)
        # rows of each window: (n_win, n_cyc * n_w, n_feat); the last window padded with zero rows
        Xc = np.pad(X.reshape(n_cyc, spc, -1), ((0, 0), (0, pad), (0, 0)))
        dc = np.pad(d, ((0, 0), (0, pad)))
        Xw = Xc.reshape(n_cyc, n_win, n_w, -1).transpose(1, 0, 2, 3).reshape(n_win, n_cyc * n_w, -1)
        dw = dc.reshape(n_cyc, n_win, n_w).transpose(1, 0, 2).reshape(n_win, n_cyc * n_w)
        U, s, Vt = np.linalg.svd(Xw, full_matrices=False)
        return centre, half, np.einsum("wrf,wr->wf", U, dw), s, Vt

    @staticmethod
    def _coefficients(uty: np.ndarray, s: np.ndarray, Vt: np.ndarray, ridge: float) -> np.ndarray:
        """Ridge solution ``V diag(s / (s^2 + lam)) U^T d`` per window, ``lam = ridge max(s)^2``;
        ``ridge = 0``: the minimum-norm least squares (singular values below 1e-12 max dropped)."""
        smax = s[:, :1]
        if ridge == 0.0:
            gain = np.where(s > 1e-12 * smax, 1.0 / np.where(s > 0, s, 1.0), 0.0)
        else:
            gain = s / (s**2 + ridge * smax**2)
        return np.einsum("wfg,wf->wg", Vt, gain * uty)

    def fit(self, u_train: np.ndarray, d_train: np.ndarray, u_val: np.ndarray | None = None,
            d_val: np.ndarray | None = None, *, progress: Progress | None = None,
            chains: Sequence[np.ndarray] | None = None) -> InverseModel:
        """Least squares on the training cycles; ``K``, window and ridge chosen on ``u_val``/``d_val``
        (without them on the last fifth of the training cycles, then refitted on all).

        ``chains``: the runs of consecutive cycles among the training cycles followed by the
        validation cycles (:meth:`_chained_variables`; needs validation cycles); None: the training
        cycles one record, the validation cycles another."""
        d = np.asarray(d_train, dtype=np.float64)
        u = np.asarray(u_train, dtype=np.float64)
        if chains is not None and (u_val is None or d_val is None or len(d_val) == 0):
            raise ValueError("InverseModel.fit: chains need the validation cycles they index")
        if u_val is None or d_val is None or len(d_val) == 0:
            if d.shape[0] < 2:
                raise ValueError("InverseModel needs at least 2 training cycles without validation cycles")
            k = max(1, d.shape[0] // 5)
            u, d, u_val, d_val = u[:-k], d[:-k], u[-k:], d[-k:]
            full = (np.asarray(u_train, dtype=np.float64), np.asarray(d_train, dtype=np.float64))
        else:
            full = None
        self.samples_per_cycle = d.shape[1]
        if chains is None:
            v_tr, v_val = self._record_variables(u), self._record_variables(u_val)
        else:
            v_all = self._chained_variables(np.concatenate([u, np.asarray(u_val, dtype=np.float64)]), chains)
            v_tr, v_val = v_all[:u.shape[0] * d.shape[1]], v_all[u.shape[0] * d.shape[1]:]
        d_val = np.asarray(d_val, dtype=np.float64)
        idx_val = np.tile(np.arange(d.shape[1]), d_val.shape[0])
        best = None
        for window_deg in self.window_degs:
            n_w = self._n_window(window_deg)
            win_val = idx_val // n_w
            for order in self.orders:
                centre, half, uty, s, Vt = self._solve(v_tr, d, order, n_w)
                cols = self._features(v_val, idx_val, order, n_w, centre, half)
                errs: list[np.ndarray] = []
                coefs: list[np.ndarray] = []
                for ridge in self.ridges:
                    c = self._coefficients(uty, s, Vt, ridge)
                    r2 = (self._combine(cols, c, win_val) - d_val.ravel()) ** 2
                    errs.append(np.bincount(win_val, r2, minlength=c.shape[0]))
                    coefs.append(c)
                pick = np.argmin(np.stack(errs), axis=0)  # ridge level per window
                sse = float(np.stack(errs)[pick, np.arange(pick.size)].sum())
                if best is None or sse < best[0]:
                    best = (sse, order, float(window_deg), pick)
        assert best is not None  # orders and window_degs are not empty
        _, self.order, self.window_deg, pick = best
        u, d = full if full is not None else (u, d)
        n_w = self._n_window(self.window_deg)
        v_fit = self._record_variables(u) if full is not None else v_tr
        self.centre, self.half_range, uty, s, Vt = self._solve(v_fit, d, self.order, n_w)
        per_ridge = np.stack([self._coefficients(uty, s, Vt, r) for r in self.ridges])
        self.coef = per_ridge[pick, np.arange(pick.size)]
        self.samples_per_cycle = d.shape[1]
        return self

    def shift(self, offset_bar: np.ndarray) -> InverseModel:
        """Subtract ``offset_bar`` (samples_per_cycle,), bar, from the reconstruction at each cycle
        position: in each angle window the least-squares fit of the offset by the window's angle
        columns (its constant and Chebyshev terms in the angle) comes off their coefficients, so a
        window of one sample (the lagged inverse at its own step) shifts exactly. The kinematic
        columns are untouched; streaming and chained prediction shift alike. Returns self."""
        if self.coef is None:
            raise ValueError("InverseModel is not trained: call fit first")
        off = np.asarray(offset_bar, dtype=np.float64)
        if off.shape != (self.samples_per_cycle,):
            raise ValueError(f"offset of shape {off.shape}; the model's cycle has {self.samples_per_cycle} samples")
        n_w = self._n_window(self.window_deg)
        basis = np.stack(self._angle_columns(np.arange(n_w), n_w), axis=1)
        n_angle = basis.shape[1]
        coef = np.array(self.coef, dtype=np.float64)
        for w in range(coef.shape[0]):
            part = off[w * n_w:(w + 1) * n_w]
            if part.size:
                coef[w, :n_angle] -= np.linalg.lstsq(basis[:part.size], part, rcond=None)[0]
        self.coef = coef
        return self

    # ---- prediction ------------------------------------------------------------------

    def _predict_flat(self, v: np.ndarray, idx: np.ndarray) -> np.ndarray:
        if self.coef is None or self.centre is None or self.half_range is None:
            raise ValueError("InverseModel is not trained: call fit first")
        n_w = self._n_window(self.window_deg)
        cols = self._features(v, idx, self.order, n_w, self.centre, self.half_range)
        return self._combine(cols, self.coef, idx // n_w)

    def predict(self, u: np.ndarray) -> np.ndarray:
        """Pressure (bar), ``(n_cycles, spc)``; the cycles run as one record."""
        if self.coef is None:
            raise ValueError("InverseModel is not trained: call fit first")
        n_cyc, spc = np.shape(u)[:2]
        if spc != self.samples_per_cycle:
            raise ValueError(grid_mismatch("the inverse model", self.samples_per_cycle, spc))
        idx = np.tile(np.arange(spc), n_cyc)
        return self._predict_flat(self._record_variables(u), idx).reshape(n_cyc, spc)

    def predict_chained(self, u: np.ndarray, chains: Sequence[np.ndarray] | None) -> np.ndarray:
        """:meth:`predict` of cycles ``u`` whose runs ``chains`` are each one record (:meth:`_chained_variables`)."""
        if self.coef is None:
            raise ValueError("InverseModel is not trained: call fit first")
        n_cyc, spc = np.shape(u)[:2]
        idx = np.tile(np.arange(spc), n_cyc)
        return self._predict_flat(self._chained_variables(u, chains), idx).reshape(n_cyc, spc)

    def initial_state(self) -> KinematicHistory:
        """At the start of a record (cycle position 0, no history)."""
        return KinematicHistory()

    def predict_stream(self, state: KinematicHistory, u_block: np.ndarray) -> tuple[KinematicHistory, np.ndarray]:
        """The same reconstruction block by block (the two previous rows carried in the state)."""
        flat = np.asarray(u_block, dtype=np.float64).reshape(-1, np.shape(u_block)[-1])
        if flat.shape[0] == 0:
            return state, np.zeros(0)
        n_hist = self._history_rows()
        hist = np.repeat(flat[:1], n_hist, axis=0) if state.last_rows is None else np.array(state.last_rows)
        idx = (state.sample + np.arange(flat.shape[0])) % self.samples_per_cycle
        v, carry, kept = self._segment(flat, hist, state.filter_state)
        p = self._predict_flat(v, idx)
        last = np.concatenate([hist, kept], axis=0)[-n_hist:]
        nxt = KinematicHistory(int((state.sample + flat.shape[0]) % self.samples_per_cycle),
                               tuple(tuple(float(x) for x in r) for r in last), carry)
        return nxt, p

    def to_dict(self) -> dict[str, Any]:
        """Settings, the chosen order and window, per-window input mapping and coefficients."""
        return {"omega_index": self.omega_index, "alpha_index": self.alpha_index, "step_deg": float(self.step_deg),
                "orders": [int(k) for k in self.orders], "window_degs": [float(w) for w in self.window_degs],
                "ridges": [float(r) for r in self.ridges], "angle_order": int(self.angle_order),
                "clip": float(self.clip), "order": int(self.order), "window_deg": float(self.window_deg),
                "samples_per_cycle": int(self.samples_per_cycle),
                "centre": np.asarray(self.centre, dtype=np.float64),
                "half_range": np.asarray(self.half_range, dtype=np.float64),
                "coef": np.asarray(self.coef, dtype=np.float64)}

    @classmethod
    def _n_vars(cls, data: dict) -> int:
        """Number of kinematic variables of a stored model (columns of ``centre``)."""
        return 3 - (data["omega_index"] is None)

    @classmethod
    def _extra_fields(cls, data: dict) -> dict:
        """Constructor arguments a subclass stores beyond the inverse model's."""
        return {}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> InverseModel:
        """Inverse of :meth:`to_dict` (arrays as ndarrays or nested lists); ValueError when the
        arrays do not fit each other (windows, variables, features)."""
        arrays = {k: np.asarray(data[k], dtype=np.float64) for k in ("centre", "half_range", "coef")}
        nv = cls._n_vars(data)
        for k, a in arrays.items():
            if a.ndim != 2 or (k != "coef" and a.shape[1] != nv):
                raise ValueError(f"{k} has shape {a.shape}; expected (n_windows, {nv if k != 'coef' else 'n'})")
        est = cls(omega_index=data["omega_index"], alpha_index=data["alpha_index"], step_deg=float(data["step_deg"]),
                  orders=tuple(int(k) for k in data["orders"]), window_degs=tuple(data["window_degs"]),
                  ridges=tuple(float(r) for r in data["ridges"]), angle_order=int(data["angle_order"]),
                  clip=float(data["clip"]), order=int(data["order"]), window_deg=float(data["window_deg"]),
                  samples_per_cycle=int(data["samples_per_cycle"]), **arrays, **cls._extra_fields(data))
        n_w = est._n_window(est.window_deg)
        n_win = -(-est.samples_per_cycle // n_w)
        n_feat = 1 + min(est.angle_order, n_w - 1) + sum(est._variable_order(j, est.order) for j in range(nv))
        if {a.shape[0] for a in arrays.values()} != {n_win} or arrays["coef"].shape[1] != n_feat:
            raise ValueError(f"coef {arrays['coef'].shape}, centre {arrays['centre'].shape}: expected {n_win} windows "
                             f"of {n_feat} coefficients for {est.samples_per_cycle} samples per cycle")
        return est


@dataclass
class LaggedInverse(InverseModel):
    """Linear inverse of the crank kinematics with lagged accelerations (the prior of RAGD
    across operating points).

    In each angle window (one sample at the default 1 deg)::

        p = c_0 + c_1 x_omega^2 + c_2 x_alpha + c_3 x_jerk + sum_l c_l x_alpha(theta - lag_l)

    the same mapping of each variable to [-1, 1] and the same per-window ridge least squares
    as :class:`InverseModel`, first order only. Why the lags: the measured acceleration is
    the gas torque filtered by the crank train and the driveline's torsional mode, and a
    few earlier accelerations let a linear map undo that filter. Why first order: linear
    in the speed, each coefficient is interpolated between two trained speeds, where a
    higher-order polynomial of the pooled speeds swings (docs/model.md, *One model across the map*).
    Why the square of the speed: the reciprocating masses' torque at a crank angle is
    ``m (s'^2 alpha + s' s'' omega^2)``, so at a given load the acceleration moves with
    ``omega^2``, and a line in it carries between two trained speeds where a line in ``omega``
    does not.

    Parameters
    ----------
    lags_deg : tuple of float
        Lags of the extra acceleration columns, deg (rounded to whole samples of
        ``step_deg``, at least one sample; duplicates dropped).
    speed_power : int
        The speed column is ``omega ** speed_power`` (2; a model file without the key: 1, as
        written before).
    speed_order : int
        The Chebyshev order of the speed column, at most the fit's: 1 keeps it linear while the
        acceleration columns take the orders of ``orders`` (a nonlinear driveline: ``train``'s
        :func:`~crankpress.model.workflow.prior_form`); 0: the fit's order, as every column (a model
        file without the key).
    Others as :class:`InverseModel`.
    """

    kind: ClassVar[str] = EstimatorKind.LAGGED_INVERSE.value

    orders: tuple = (1,)
    window_degs: tuple = (1.0,)
    lags_deg: tuple = (2.0, 4.0, 7.0, 10.0, 14.0, 20.0, 28.0, 40.0, 60.0, 90.0)
    driveline_hz: float = 0.0
    driveline_zeta: float = 0.0
    driveline_inertia_ratio: float = 0.0
    coupling: tuple = ()  # a nonlinear coupling (model/coupling.py FIELDS order); () = none
    speed_power: int = 2
    speed_order: int = 0

    def _variable_order(self, j: int, order: int) -> int:
        if j == 0 and self.omega_index is not None and self.speed_order > 0:  # (the speed column is the first)
            return min(self.speed_order, order)
        return order

    @staticmethod
    def _samples(lags_deg: tuple, step_deg: float) -> tuple[int, ...]:
        return tuple(sorted({max(1, int(round(float(lag) / step_deg))) for lag in lags_deg}))

    def lag_samples(self) -> tuple[int, ...]:
        """The lags in samples of the grid, ascending."""
        return self._samples(self.lags_deg, self.step_deg)

    def _history_rows(self) -> int:
        lags = self.lag_samples()
        return max(2, (lags[-1] if lags else 0) + 1)

    def _variables(self, flat: np.ndarray, history: np.ndarray) -> np.ndarray:
        """(n, n_vars) of a segment: speed (if an input), acceleration, jerk, lagged accelerations;
        ``history``: the :meth:`_history_rows` rows before it."""
        rows = np.concatenate([history, flat], axis=0)
        h, step = history.shape[0], np.deg2rad(self.step_deg)
        if self.alpha_index is not None:
            alpha = rows[:, self.alpha_index]
        else:
            w = rows[:, self.omega_index]
            alpha = np.concatenate([w[:1] * 0.0, w[1:] * (w[1:] - w[:-1]) / step])
        n = rows.shape[0]
        if self.omega_index is None:
            cols = []
        else:
            w = rows[h:, self.omega_index]
            cols = [w * w if self.speed_power == 2 else w]
        cols += [alpha[h:], (alpha[h:] - alpha[h - 1:n - 1]) / step]
        cols += [alpha[h - lag:n - lag] for lag in self.lag_samples()]
        return np.stack(cols, axis=1)

    def decoupled(self, flat: np.ndarray, filter_state: tuple | None) -> tuple[np.ndarray, tuple | None]:
        """Input rows with the acceleration replaced by the decoupled one, and the filter state after them.

        With a driveline mode (``driveline_hz`` > 0), the coupling torque the dynamometer side
        puts on the crank is taken out of the measured acceleration::

            alpha_c = alpha + r (2 zeta w z' + w^2 z),   z'' + 2 zeta w z' + w^2 z = alpha

        (:func:`driveline_filter`; ``w = 2 pi driveline_hz``, ``zeta = driveline_zeta``, ``r =
        driveline_inertia_ratio``: the dynamometer side's inertia over the engine's). With
        ``J_e alpha = T_engine + T_c`` and the dynamometer side a spring-damper to an inertia,
        ``T_c = -J_d (c s + k) / (J_d s^2 + c s + k) alpha`` in time, so ``J_e alpha_c`` is the
        engine's own torque at every speed. ``filter_state``: ``(z, z')`` before the rows (None:
        zero, the start of a record). Without a mode: the rows and the state unchanged. With a
        nonlinear ``coupling`` instead: :func:`crankpress.model.coupling.decouple`.
        """
        if self.coupling and flat.shape[0]:
            from .coupling import decouple

            assert self.alpha_index is not None and self.omega_index is not None  # __post_init__
            out = flat.copy()
            out[:, self.alpha_index], carry = decouple(flat[:, self.alpha_index], flat[:, self.omega_index],
                                                       self.step_deg, self.coupling, filter_state)
            return out, carry
        if not self.driveline_hz > 0.0 or flat.shape[0] == 0:
            return flat, filter_state
        assert self.alpha_index is not None and self.omega_index is not None  # __post_init__
        alpha = flat[:, self.alpha_index]
        z, zd = driveline_filter(alpha, flat[:, self.omega_index], self.step_deg, self.driveline_hz,
                                 self.driveline_zeta, (0.0, 0.0) if filter_state is None else filter_state)
        w = 2.0 * np.pi * self.driveline_hz
        out = flat.copy()
        out[:, self.alpha_index] = alpha + self.driveline_inertia_ratio * (2.0 * self.driveline_zeta * w * zd
                                                                           + w * w * z)
        return out, (float(z[-1]), float(zd[-1]))

    def _segment(self, flat: np.ndarray, history: np.ndarray,
                 filter_state: tuple | None) -> tuple[np.ndarray, tuple | None, np.ndarray]:
        """:meth:`_variables` of the :meth:`decoupled` rows (``history`` holds decoupled rows), the
        filter state after them and the rows to keep as history."""
        rows, carry = self.decoupled(flat, filter_state)
        return self._variables(rows, history), carry, rows

    def to_dict(self) -> dict[str, Any]:
        """As :meth:`InverseModel.to_dict`, with ``lags_deg``, ``speed_power`` and the driveline mode (0 Hz: none)."""
        return {**super().to_dict(), "lags_deg": [float(lag) for lag in self.lags_deg],
                "speed_power": int(self.speed_power), "speed_order": int(self.speed_order),
                "driveline_hz": float(self.driveline_hz), "driveline_zeta": float(self.driveline_zeta),
                "driveline_inertia_ratio": float(self.driveline_inertia_ratio),
                **({"coupling": [float(v) for v in self.coupling]} if self.coupling else {})}

    def __post_init__(self) -> None:
        super().__post_init__()
        bad = [lag for lag in self.lags_deg if not 0.0 < float(lag) <= 360.0]
        if bad or not float(self.step_deg) > 0.0:
            raise ValueError(f"lags_deg {list(self.lags_deg)} must lie in (0, 360] deg and step_deg "
                             f"{self.step_deg} be > 0")
        if self.speed_power not in (1, 2):
            raise ValueError(f"LaggedInverse: speed_power {self.speed_power!r} must be 1 (omega) or 2 (omega^2)")
        if not (isinstance(self.speed_order, int) and self.speed_order >= 0):
            raise ValueError(f"LaggedInverse: speed_order {self.speed_order!r} must be an integer >= 0 (0: the fit's)")
        hz, zeta, ratio = float(self.driveline_hz), float(self.driveline_zeta), float(self.driveline_inertia_ratio)
        if hz != 0.0 and not (hz > 0.0 and 0.0 <= zeta < 1.0 and ratio >= 0.0):
            raise ValueError(f"LaggedInverse: driveline_hz {hz}, driveline_zeta {zeta}, driveline_inertia_ratio "
                             f"{ratio}: need a frequency > 0 (0: none), 0 <= damping ratio < 1, a ratio >= 0")
        from .coupling import FIELDS

        if self.coupling and len(self.coupling) != len(FIELDS):
            raise ValueError(f"LaggedInverse: coupling has {len(self.coupling)} values; expected {len(FIELDS)} "
                             f"({', '.join(FIELDS)})")
        if (hz > 0.0 or self.coupling) and (self.omega_index is None or self.alpha_index is None):
            raise ValueError("LaggedInverse: a driveline mode needs both the speed (omega) and acceleration (alpha) "
                             "inputs")

    @classmethod
    def _n_vars(cls, data: dict) -> int:
        step = float(data["step_deg"])
        if not step > 0.0:
            raise ValueError(f"step_deg is {step}; it must be > 0")
        return 3 - (data["omega_index"] is None) + len(cls._samples(data["lags_deg"], step))

    @classmethod
    def _extra_fields(cls, data: dict) -> dict:
        """``lags_deg``, ``speed_power``, ``speed_order`` and the driveline options (files without them: a
        speed column in ``omega`` at the fit's order and no driveline, as written before)."""
        return {"lags_deg": tuple(float(lag) for lag in data["lags_deg"]),
                "speed_power": int(data.get("speed_power", 1)), "speed_order": int(data.get("speed_order", 0)),
                **{k: float(data.get(k, 0.0)) for k in ("driveline_hz", "driveline_zeta", "driveline_inertia_ratio")},
                "coupling": tuple(float(v) for v in data.get("coupling", ()))}
