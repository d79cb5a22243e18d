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
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np

from crankpress.conventions import CYCLE_DEG, CYCLE_START_DEG, PA_PER_BAR
from crankpress.engine import EngineGeometry
from crankpress.model.estimator import CyclePosition
from crankpress.model.evaluate import MSE_WINDOW_DEG
from crankpress.model.ragd import RagdConfig, RagdEstimator, TrainResult, train_narx

__all__ = ["TeacherForced", "train_teacher_forced", "PhysicalInverse", "AverageCycle"]


class TeacherForced(RagdEstimator):
    """The NARX network trained series-parallel (:func:`train_teacher_forced`), used closed loop.

    Everything else as :class:`crankpress.model.ragd.RagdEstimator` (same parameters,
    trainer, rates, epochs and closed-loop epoch selection).
    """

    kind: ClassVar[str] = "teacher_forced"
    teacher_forced: ClassVar[bool] = True


def train_teacher_forced(u_train, d_train, u_val, d_val, config: RagdConfig | None = None,
                         narx_config=None, *, scaling=None, progress=None) -> TrainResult:
    """Series-parallel training of the NARX network; the model is used closed loop.

    Same trainer, rates, epochs, time averaging and closed-loop best-epoch selection as
    RAGD, but the fed-back outputs during training are the measured target, so the
    gradient is the plain back-propagation one. ``scaling``: as in :func:`train_narx`.
    """
    return train_narx(u_train, d_train, u_val, d_val, narx_config, config,
                      teacher_forced=True, scaling=scaling, progress=progress)


@dataclass
class AverageCycle:
    """The training set's average cycle, repeated for every predicted cycle."""

    kind: ClassVar[str] = "average_cycle"

    mean_cycle_bar: np.ndarray | None = None

    def fit(self, u_train, d_train, u_val=None, d_val=None, *, progress=None) -> AverageCycle:
        """Average of ``d_train`` (n_cycles, spc) over cycles; the inputs are ignored."""
        self.mean_cycle_bar = np.asarray(d_train, dtype=np.float64).mean(axis=0)
        return self

    def predict(self, u) -> np.ndarray:
        """``mean_cycle_bar`` tiled to ``u.shape[:2]``."""
        n_cycles = np.shape(u)[0]
        return np.tile(self.mean_cycle_bar, (n_cycles, 1))

    def initial_state(self) -> CyclePosition:
        """At the start of a cycle."""
        return CyclePosition()

    def predict_stream(self, state: CyclePosition, u_block) -> tuple[CyclePosition, np.ndarray]:
        """The average cycle's samples at the positions of this block."""
        state, idx = state.advance(np.shape(u_block)[0], self.mean_cycle_bar.shape[0])
        return state, self.mean_cycle_bar[idx]

    def to_dict(self) -> dict:
        """``{"mean_cycle_bar": ndarray (spc,)}``."""
        return {"mean_cycle_bar": np.asarray(self.mean_cycle_bar, dtype=np.float64)}

    @classmethod
    def from_dict(cls, data: dict) -> AverageCycle:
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

    kind: ClassVar[str] = "physical_inverse"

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

    def _lever_m3(self, spc: int):
        """``s(theta) = A dx/dtheta`` of the firing cylinder and the local angle, per sample."""
        geo = self.geometry or EngineGeometry()
        th = self.theta0_deg + self.step_deg * np.arange(spc)
        tdc = np.asarray(geo.firing_tdc_deg)
        local = np.mod(th[:, None] - tdc[None, :] + 0.5 * CYCLE_DEG, CYCLE_DEG) - 0.5 * CYCLE_DEG
        owner = np.argmin(np.abs(local), axis=1)
        loc = local[np.arange(spc), owner]
        return geo.piston_area_m2 * geo.dx_dtheta_m_per_rad(loc), loc

    def _alpha(self, u, ndim: int = 3):
        """The acceleration column of ``u`` (``ndim``: dimensions of ``u`` with the input axis)."""
        a = np.asarray(u, dtype=np.float64)
        return a[..., self.input_index] if a.ndim == ndim else a

    def fit(self, u_train, d_train, u_val=None, d_val=None, *, progress=None) -> PhysicalInverse:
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

    def _pressure_bar(self, alpha, s, s_max):
        """The regularised inverse at levers ``s`` (``s_max``: ``max |s|`` over the cycle)."""
        eps = self.eps_fraction * s_max
        p = self.p0_bar + (self.inertia_kg_m2 * alpha / PA_PER_BAR) * s / (s**2 + eps**2)
        return np.clip(p, self.p_lo_bar, self.p_hi_bar)

    def predict(self, u) -> np.ndarray:
        """Pressure (bar), shape ``(n_cycles, spc)``."""
        alpha = self._alpha(u)
        s, _ = self._lever_m3(alpha.shape[1])
        return self._pressure_bar(alpha, s, np.abs(s).max())

    def initial_state(self) -> CyclePosition:
        """At the start of a cycle (``theta0_deg``)."""
        return CyclePosition()

    def predict_stream(self, state: CyclePosition, u_block) -> tuple[CyclePosition, np.ndarray]:
        """The inverse sample by sample; the cycle has ``720 / step_deg`` samples."""
        alpha = self._alpha(u_block, ndim=2)
        s, _ = self._lever_m3(int(round(CYCLE_DEG / self.step_deg)))
        state, idx = state.advance(alpha.shape[0], s.shape[0])
        return state, self._pressure_bar(alpha, s[idx], np.abs(s).max())

    def to_dict(self) -> dict:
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
    def from_dict(cls, data: dict) -> PhysicalInverse:
        """Inverse of :meth:`to_dict` (files without ``geometry``: the default engine)."""
        geo = data.get("geometry")
        if geo is not None:
            geo = EngineGeometry(**{**geo, "firing_tdc_deg": tuple(geo["firing_tdc_deg"])})
        return cls(**{**data, "eps_fractions": tuple(data["eps_fractions"]), "geometry": geo})
