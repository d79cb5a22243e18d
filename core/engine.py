"""Engine geometry: the exact slider-crank relations, vectorised in numpy.

Shared by the simulator (cylinder volume, gas torque, reciprocating inertia), by
processing (synthesised crank acceleration, method section 5) and by the model
(physical inverse). Angles follow :mod:`crankpress.conventions`: a *cylinder-local*
angle ``theta_local_deg`` is 0 at that cylinder's TDC (firing or gas exchange; the
kinematics repeat every 360 deg).

Slider-crank with crank radius ``r = stroke / 2``, con-rod ``l`` and ``lam = r / l``::

    x(theta)      = r (1 - cos theta) + l (1 - sqrt(1 - lam^2 sin^2 theta))
    dx/dtheta     = r sin theta (1 + lam cos theta / sqrt(1 - lam^2 sin^2 theta))
    V(theta)      = V_c + A x(theta),   A = pi bore^2 / 4,  V_c = V_s / (CR - 1)

``x`` is the piston displacement from TDC (m); derivatives are per radian of crank.

What a user says about an engine (the geometry plus the TDC offset, encoder, pegging,
sensors and operating point) and its TOML / metadata format live in
:mod:`crankpress.engine_description`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from crankpress.conventions import FIRING_TDC_DEG, PA_PER_BAR

if TYPE_CHECKING:  # numpy (~0.1 s) is imported by the methods that use it: every --help reads this module
    import numpy as np
    from numpy.typing import ArrayLike

__all__ = ["EngineGeometry", "knock_frequency_hz", "DRAPER_RHO_10", "KNOCK_GAS_TEMPERATURE_K",
           "KNOCK_GAS_GAMMA", "KNOCK_GAS_CONSTANT_J_PER_KG_K"]


@dataclass(frozen=True)
class EngineGeometry:
    """Geometry of an in-line reciprocating engine.

    Parameters
    ----------
    bore_m : float
        Cylinder bore, m.
    stroke_m : float
        Piston stroke, m (crank radius is half of it).
    conrod_m : float
        Con-rod length between pin centres, m.
    compression_ratio : float
        Geometric compression ratio ``(V_s + V_c) / V_c``.
    n_cylinders : int
        Number of cylinders.
    firing_tdc_deg : tuple of float
        Firing TDC of each cylinder within the 720 deg cycle, deg.
    """

    bore_m: float = 0.079
    stroke_m: float = 0.0765
    conrod_m: float = 0.135
    compression_ratio: float = 10.0
    n_cylinders: int = 3
    firing_tdc_deg: tuple = FIRING_TDC_DEG

    def __post_init__(self) -> None:
        if len(self.firing_tdc_deg) != self.n_cylinders:
            raise ValueError(
                f"firing_tdc_deg has {len(self.firing_tdc_deg)} entries, "
                f"n_cylinders is {self.n_cylinders}"
            )
        if not self.compression_ratio > 1.0:
            raise ValueError("compression_ratio must be > 1")
        if not 0.0 < self.stroke_m / 2.0 < self.conrod_m:
            raise ValueError("need 0 < crank radius < con-rod length")

    # ---- scalars -------------------------------------------------------------------
    @property
    def crank_radius_m(self) -> float:
        """Crank radius ``r = stroke / 2``, m."""
        return 0.5 * self.stroke_m

    @property
    def lambda_ratio(self) -> float:
        """Crank radius over con-rod length, ``r / l`` (dimensionless)."""
        return self.crank_radius_m / self.conrod_m

    @property
    def piston_area_m2(self) -> float:
        """Piston crown area ``pi bore^2 / 4``, m^2."""
        return 0.25 * math.pi * self.bore_m**2

    @property
    def swept_volume_m3(self) -> float:
        """Swept volume of one cylinder, m^3."""
        return self.piston_area_m2 * self.stroke_m

    @property
    def displacement_m3(self) -> float:
        """Total swept volume of all cylinders, m^3 (1.125e-3 for the default engine)."""
        return self.swept_volume_m3 * self.n_cylinders

    @property
    def clearance_volume_m3(self) -> float:
        """Clearance volume of one cylinder ``V_s / (CR - 1)``, m^3."""
        return self.swept_volume_m3 / (self.compression_ratio - 1.0)

    # ---- kinematics (vectorised) ---------------------------------------------------
    def piston_position_m(self, theta_local_deg: ArrayLike) -> np.ndarray:
        """Piston displacement from TDC ``x(theta)``, m."""
        import numpy as np

        th = np.radians(np.asarray(theta_local_deg, dtype=np.float64))
        r, l, lam = self.crank_radius_m, self.conrod_m, self.lambda_ratio
        s = np.sin(th)
        return r * (1.0 - np.cos(th)) + l * (1.0 - np.sqrt(1.0 - (lam * s) ** 2))

    def dx_dtheta_m_per_rad(self, theta_local_deg: ArrayLike) -> np.ndarray:
        """Piston displacement derivative ``dx/dtheta``, m per rad of crank."""
        import numpy as np

        th = np.radians(np.asarray(theta_local_deg, dtype=np.float64))
        r, lam = self.crank_radius_m, self.lambda_ratio
        s, c = np.sin(th), np.cos(th)
        return r * s * (1.0 + lam * c / np.sqrt(1.0 - (lam * s) ** 2))

    def d2x_dtheta2_m_per_rad2(self, theta_local_deg: ArrayLike) -> np.ndarray:
        """Second derivative ``d2x/dtheta2``, m per rad^2 (for ``dJ/dtheta``)."""
        import numpy as np

        th = np.radians(np.asarray(theta_local_deg, dtype=np.float64))
        r, lam = self.crank_radius_m, self.lambda_ratio
        s, c = np.sin(th), np.cos(th)
        q = np.sqrt(1.0 - (lam * s) ** 2)
        u = s * c
        return r * c + r * lam * (np.cos(2.0 * th) / q + lam**2 * u**2 / q**3)

    def cylinder_volume_m3(self, theta_local_deg: ArrayLike) -> np.ndarray:
        """Cylinder volume ``V(theta) = V_c + A x(theta)``, m^3."""
        return self.clearance_volume_m3 + self.piston_area_m2 * self.piston_position_m(
            theta_local_deg
        )

    def dvolume_dtheta_m3_per_rad(self, theta_local_deg: ArrayLike) -> np.ndarray:
        """Volume derivative ``dV/dtheta = A dx/dtheta``, m^3 per rad."""
        return self.piston_area_m2 * self.dx_dtheta_m_per_rad(theta_local_deg)

    def gas_torque_nm(self, p_bar_minus_crankcase: ArrayLike, theta_local_deg: ArrayLike) -> np.ndarray:
        """Crank torque of one cylinder's gas force, N m.

        Parameters
        ----------
        p_bar_minus_crankcase : array_like
            Cylinder pressure minus crankcase pressure, bar.
        theta_local_deg : array_like
            Cylinder-local crank angle, deg (broadcast against the pressure).

        Returns
        -------
        ndarray
            ``F dx/dtheta`` with ``F = p A``; positive drives the crank.
        """
        import numpy as np

        force_n = np.asarray(p_bar_minus_crankcase, dtype=np.float64) * (
            PA_PER_BAR * self.piston_area_m2
        )
        return force_n * self.dx_dtheta_m_per_rad(theta_local_deg)

    def reciprocating_inertia_kg_m2(self, theta_deg: ArrayLike, mass_kg: float) -> np.ndarray:
        """Equivalent inertia of the reciprocating masses of all cylinders, kg m^2.

        ``sum_c m (dx_c/dtheta)^2`` at crank angle ``theta_deg`` (convention frame).
        """
        import numpy as np

        th = np.asarray(theta_deg, dtype=np.float64)
        total = np.zeros_like(th)
        for tdc in self.firing_tdc_deg:
            total = total + mass_kg * self.dx_dtheta_m_per_rad(th - tdc) ** 2
        return total

    def to_dict(self) -> dict:
        """JSON-able description (for recording metadata)."""
        return {
            "bore_m": self.bore_m,
            "stroke_m": self.stroke_m,
            "conrod_m": self.conrod_m,
            "compression_ratio": self.compression_ratio,
            "n_cylinders": self.n_cylinders,
            "firing_tdc_deg": list(self.firing_tdc_deg),
            "displacement_m3": self.displacement_m3,
        }


#: Draper's (1938) root of J_1' for the first circumferential acoustic mode of a cylinder.
DRAPER_RHO_10 = 1.841
#: Burned gas at the knock point: temperature (K), ratio of specific heats and gas constant
#: (J/(kg K)): c = sqrt(gamma R T) = 956 m/s (the burned gas of a spark-ignition engine near peak
#: pressure; Heywood 1988, chapter 9).
KNOCK_GAS_TEMPERATURE_K = 2500.0
KNOCK_GAS_GAMMA = 1.27
KNOCK_GAS_CONSTANT_J_PER_KG_K = 288.0


def knock_frequency_hz(bore_m: float, temperature_k: float = KNOCK_GAS_TEMPERATURE_K,
                       gamma: float = KNOCK_GAS_GAMMA,
                       gas_constant_j_per_kg_k: float = KNOCK_GAS_CONSTANT_J_PER_KG_K) -> float:
    """Knock frequency of a bore: Draper's first circumferential mode ``f = c rho_10 / (pi B)``,
    Hz, with ``c = sqrt(gamma R T)`` the speed of sound of the burned gas (7.1 kHz at 79 mm with
    the defaults). The one rule of the simulator's knock and of the knock figures."""
    if not bore_m > 0.0 or not temperature_k > 0.0 or not gamma > 1.0 or not gas_constant_j_per_kg_k > 0.0:
        raise ValueError(f"knock frequency: need bore_m > 0, temperature_k > 0, gamma > 1 and a gas constant > 0, "
                         f"got {bore_m}, {temperature_k}, {gamma}, {gas_constant_j_per_kg_k}")
    c_m_s = math.sqrt(gamma * gas_constant_j_per_kg_k * temperature_k)
    return c_m_s * DRAPER_RHO_10 / (math.pi * bore_m)
