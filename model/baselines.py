"""Baselines to put beside RAGD: teacher forcing, the physical inverse, the average cycle.

Every baseline is fitted on the training cycles and predicts merged pressure (bar) of
shape ``(n_cycles, samples_per_cycle)`` from inputs of shape
``(n_cycles, samples_per_cycle, n_inputs)``, like ``predict_closed_loop``.

(a) :func:`train_teacher_forced` - the same NARX network trained series-parallel (the
    measured target is fed back during training), then run closed loop.
(b) :class:`PhysicalInverse` - the slider-crank torque equation (docs/method.md section 5)
    solved for the firing cylinder's pressure, Tikhonov-regularised near TDC.
(c) :class:`AverageCycle` - the training set's average cycle, repeated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crankpress.conventions import CYCLE_DEG, PA_PER_BAR
from crankpress.engine import EngineGeometry
from crankpress.model.evaluate import MSE_WINDOW_DEG
from crankpress.model.ragd import RagdConfig, TrainResult, train_narx

__all__ = ["train_teacher_forced", "PhysicalInverse", "AverageCycle"]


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

    mean_cycle_bar: np.ndarray | None = None

    def fit(self, u_train, d_train) -> AverageCycle:
        """Average of ``d_train`` (n_cycles, spc) over cycles; ``u_train`` is ignored."""
        self.mean_cycle_bar = np.asarray(d_train, dtype=np.float64).mean(axis=0)
        return self

    def predict(self, u) -> np.ndarray:
        """``mean_cycle_bar`` tiled to ``u.shape[:2]``."""
        n_cycles = np.shape(u)[0]
        return np.tile(self.mean_cycle_bar, (n_cycles, 1))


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
    input_index : int
        Which input column is the crank acceleration (rad/s^2).
    theta0_deg, step_deg : float
        Crank angle of sample 0 of each cycle and grid step, deg.
    eps_fractions : sequence of float
        Candidate regularisation levels.
    """

    geometry: EngineGeometry | None = None
    input_index: int = 0
    theta0_deg: float = -120.0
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

    def _alpha(self, u):
        a = np.asarray(u, dtype=np.float64)
        return a[..., self.input_index] if a.ndim == 3 else a

    def fit(self, u_train, d_train) -> PhysicalInverse:
        """Fit ``I_c``, ``p_0``, ``eps`` and the clipping range on training cycles."""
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

    def predict(self, u) -> np.ndarray:
        """Pressure (bar), shape ``(n_cycles, spc)``."""
        alpha = self._alpha(u)
        s, _ = self._lever_m3(alpha.shape[1])
        eps = self.eps_fraction * np.abs(s).max()
        p = self.p0_bar + (self.inertia_kg_m2 * alpha / PA_PER_BAR) * s / (s**2 + eps**2)
        return np.clip(p, self.p_lo_bar, self.p_hi_bar)
