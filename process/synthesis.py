"""Synthesised crank acceleration from cylinder pressure (docs/method.md section 5).

Each cylinder's gas torque ``T_c = (P_c - p_crankcase) A dx/dtheta(theta - tdc_c)`` -
exact slider-crank (:meth:`~crankpress.engine.EngineGeometry.dx_dtheta_m_per_rad`) or
the small ``r/l`` form of the paper, ``dx/dtheta ~ r sin(theta) (1 + (r/l) cos(theta))``
- summed over the cylinders (phased by their firing TDCs, 240 deg apart) and divided by
a constant crank-train inertia ``I_c``: ``alpha = sum_c T_c / I_c``. Pointwise in angle,
so it needs no state: it maps an :class:`~crankpress.process.cycles.EngineCycle` (all
cylinders' pegged pressure on the grid) to the acceleration on the same grid.

It isolates the trainer from acquisition problems; it is not the measured acceleration,
which also carries the variable reciprocating inertia (``J(theta)`` and
``0.5 J'(theta) omega^2``), friction, the coupling to the dynamometer and the
kinematics filter.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ..conventions import PA_PER_BAR
from ..engine import EngineGeometry

if TYPE_CHECKING:
    from .cycle_store import EngineCycle

__all__ = ["DEFAULT_INERTIA_KG_M2", "SynthesisedCycle", "inertia_from_metadata",
           "dx_dtheta_small_rl_m_per_rad", "gas_torques_nm", "synthesised_acceleration_rad_s2",
           "synthesise_cycle"]

#: The simulator's default crank + flywheel inertia J0, kg m^2.
DEFAULT_INERTIA_KG_M2 = 0.12
#: Default crankcase pressure, bar absolute.
DEFAULT_CRANKCASE_BAR = 1.0


@dataclass(frozen=True)
class SynthesisedCycle:
    """Synthesised acceleration of one engine cycle on its grid (convention frame)."""

    cycle: int
    theta_deg: np.ndarray
    t_s: np.ndarray
    torque_nm: np.ndarray  # (n,) total gas torque
    alpha_rad_s2: np.ndarray  # (n,)


def inertia_from_metadata(metadata: dict) -> float:
    """Crank-train inertia J0 (kg m^2) from a recording's metadata, else the default."""
    try:
        return float(metadata["simulator"]["crank_train"]["j0_kg_m2"])
    except (KeyError, TypeError):
        return DEFAULT_INERTIA_KG_M2


def dx_dtheta_small_rl_m_per_rad(geometry: EngineGeometry, theta_local_deg: ArrayLike) -> np.ndarray:
    """Small r/l piston velocity factor ``r sin(theta) (1 + (r/l) cos(theta))``, m/rad."""
    th = np.radians(np.asarray(theta_local_deg, dtype=np.float64))
    return geometry.crank_radius_m * np.sin(th) * (1.0 + geometry.lambda_ratio * np.cos(th))


def gas_torques_nm(theta_deg: np.ndarray, p_cyl_bar: np.ndarray, geometry: EngineGeometry,
                   crankcase_bar: float = DEFAULT_CRANKCASE_BAR, exact: bool = True) -> np.ndarray:
    """Gas torque of every cylinder, N m.

    Parameters
    ----------
    theta_deg : ndarray (n,)
        Crank angle, convention frame, deg.
    p_cyl_bar : ndarray (n, n_cylinders)
        Absolute cylinder pressures, bar.
    geometry : EngineGeometry
    crankcase_bar : float
        Crankcase pressure, bar absolute.
    exact : bool
        Exact slider-crank (default) or the small r/l form.

    Returns
    -------
    ndarray (n, n_cylinders)
    """
    th = np.asarray(theta_deg, dtype=np.float64)
    p = np.asarray(p_cyl_bar, dtype=np.float64)
    if p.ndim != 2 or p.shape != (th.shape[0], geometry.n_cylinders):
        raise ValueError(f"p_cyl_bar must have shape ({th.shape[0]}, {geometry.n_cylinders}), "
                         f"got {p.shape}")
    local = th[:, None] - np.asarray(geometry.firing_tdc_deg)[None, :]
    dx = (geometry.dx_dtheta_m_per_rad(local) if exact
          else dx_dtheta_small_rl_m_per_rad(geometry, local))
    return (p - crankcase_bar) * (PA_PER_BAR * geometry.piston_area_m2) * dx


def synthesised_acceleration_rad_s2(theta_deg: np.ndarray, p_cyl_bar: np.ndarray, geometry: EngineGeometry,
                                    inertia_kg_m2: float = DEFAULT_INERTIA_KG_M2,
                                    crankcase_bar: float = DEFAULT_CRANKCASE_BAR,
                                    exact: bool = True) -> np.ndarray:
    """``sum_c T_c(theta) / I_c``, rad/s^2, shape (n,) (see :func:`gas_torques_nm`)."""
    if not inertia_kg_m2 > 0:
        raise ValueError(f"inertia_kg_m2 must be > 0, got {inertia_kg_m2}")
    return gas_torques_nm(theta_deg, p_cyl_bar, geometry, crankcase_bar, exact).sum(axis=1) \
        / inertia_kg_m2


def synthesise_cycle(engine_cycle: EngineCycle, geometry: EngineGeometry,
                     inertia_kg_m2: float = DEFAULT_INERTIA_KG_M2,
                     crankcase_bar: float = DEFAULT_CRANKCASE_BAR,
                     exact: bool = True) -> SynthesisedCycle:
    """Synthesised acceleration of an :class:`~crankpress.process.cycles.EngineCycle`."""
    torque = gas_torques_nm(engine_cycle.theta_deg, engine_cycle.p_cyl_bar, geometry,
                            crankcase_bar, exact).sum(axis=1)
    return SynthesisedCycle(engine_cycle.cycle, engine_cycle.theta_deg, engine_cycle.t_s,
                            torque, torque / inertia_kg_m2)
