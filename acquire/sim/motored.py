"""Motored (fuel-cut) cylinder pressure of the simulated engine: first law with losses.

Over the closed part of the cycle (IVC..EVO) the trapped charge of air is integrated in
crank angle (RK4 on the local angle table) with

* the first law for an open system losing mass through the rings (blow-by):
  ``m cv dT = -p dV + dQ_wall - R T dm_out``, ``dm = -dm_out``, ``p = m R T / V``,
  ``cv = R / (gamma(T) - 1)`` with ``gamma`` falling linearly with temperature (air);
* wall heat transfer by Woschni's correlation for a motored engine,
  ``h = 3.26 B^-0.2 p_kPa^0.8 T^-0.55 (C1 S_p)^0.8`` (W/m^2 K) over the head, the
  piston crown and the exposed liner (``A_w = 2 A_p + 4 V / B``), to walls at
  ``wall_temperature_k``;
* blow-by through an orifice of effective area ``blowby_area_mm2`` into the crankcase
  (compressible, choked below the critical pressure ratio).

Heat and mass leave fastest around TDC, so the peak pressure comes *before* TDC: the
thermodynamic loss angle (docs/simulator.md). A trace without losses would be symmetric
about TDC. The kernel is :func:`_closed_phase`; :func:`motored_closed_pressure_bar` sets
it up from the geometry.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numba
import numpy as np
from numpy.typing import ArrayLike

from crankpress.engine import EngineGeometry

if TYPE_CHECKING:
    from .config import MotoredConfig

__all__ = ["motored_closed_pressure_bar", "gamma_air"]

#: gamma of air at 300 K and its fall per kelvin (1.40 at 300 K, 1.37 at 700 K).
GAMMA_300K = 1.40
GAMMA_SLOPE_PER_K = 7.5e-5


def gamma_air(temperature_k: ArrayLike) -> np.ndarray:
    """Ratio of specific heats of air, linear in temperature (clamped to [1.30, 1.40])."""
    return np.clip(GAMMA_300K - GAMMA_SLOPE_PER_K * (np.asarray(temperature_k) - 300.0), 1.30, 1.40)


@numba.njit(cache=True)
def _derivs(t_k, m_kg, v_m3, dv_m3_rad, par):
    """(dT/dtheta, dm/dtheta) per rad of crank; ``par`` as built in motored_closed_pressure_bar."""
    r_gas, bore, area_p, omega, wpsp, t_wall, h_scale, cd_a, p_cc, g300, gslope = (
        par[0], par[1], par[2], par[3], par[4], par[5], par[6], par[7], par[8], par[9], par[10])
    p = m_kg * r_gas * t_k / v_m3
    gam = g300 - gslope * (t_k - 300.0)
    gam = min(max(gam, 1.30), 1.40)
    cv = r_gas / (gam - 1.0)
    h = h_scale * 3.26 * bore ** -0.2 * (p * 1e-3) ** 0.8 * t_k ** -0.55 * wpsp ** 0.8
    a_wall = 2.0 * area_p + 4.0 * v_m3 / bore
    dq = h * a_wall * (t_wall - t_k) / omega
    dm_out = 0.0
    if cd_a > 0.0 and p > p_cc:
        pr = p_cc / p
        crit = (2.0 / (gam + 1.0)) ** (gam / (gam - 1.0))
        if pr < crit:
            pr = crit
        psi = math.sqrt(2.0 * gam / (gam - 1.0) * (pr ** (2.0 / gam) - pr ** ((gam + 1.0) / gam)))
        dm_out = cd_a * p / math.sqrt(r_gas * t_k) * psi / omega
    dt = (-p * dv_m3_rad + dq - r_gas * t_k * dm_out) / (m_kg * cv)
    return dt, -dm_out


@numba.njit(cache=True)
def _closed_phase(t0_k, m0_kg, h_rad, v_half, dv_half, par, out_p_pa):
    """RK4 over the closed phase; ``v_half``/``dv_half`` at nodes (even) and midpoints (odd).

    Writes the pressure (Pa) of every node into ``out_p_pa`` (length ``(len(v_half) + 1) // 2``).
    """
    n = out_p_pa.shape[0]
    t = t0_k
    m = m0_kg
    out_p_pa[0] = m * par[0] * t / v_half[0]
    for i in range(n - 1):
        j = 2 * i
        a1, b1 = _derivs(t, m, v_half[j], dv_half[j], par)
        a2, b2 = _derivs(t + 0.5 * h_rad * a1, m + 0.5 * h_rad * b1, v_half[j + 1], dv_half[j + 1], par)
        a3, b3 = _derivs(t + 0.5 * h_rad * a2, m + 0.5 * h_rad * b2, v_half[j + 1], dv_half[j + 1], par)
        a4, b4 = _derivs(t + h_rad * a3, m + h_rad * b3, v_half[j + 2], dv_half[j + 2], par)
        t += h_rad / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        m += h_rad / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        out_p_pa[i + 1] = m * par[0] * t / v_half[j + 2]
    return t, m


def kernel_parameters(geom: EngineGeometry, mot: MotoredConfig, gas_constant_j_per_kg_k: float, speed_rpm: float,
                      crankcase_pressure_bar: float) -> np.ndarray:
    """Parameter vector of :func:`_derivs` (SI units)."""
    omega = speed_rpm * math.pi / 30.0
    mean_piston_speed = 2.0 * geom.stroke_m * speed_rpm / 60.0
    return np.array([gas_constant_j_per_kg_k, geom.bore_m, geom.piston_area_m2, omega,
                     mot.woschni_c1 * mean_piston_speed, mot.wall_temperature_k, mot.heat_transfer_scale,
                     mot.blowby_discharge_coefficient * mot.blowby_area_mm2 * 1e-6,
                     crankcase_pressure_bar * 1e5, GAMMA_300K, GAMMA_SLOPE_PER_K])


def motored_closed_pressure_bar(geom: EngineGeometry, mot: MotoredConfig, gas_constant_j_per_kg_k: float,
                                theta_deg: np.ndarray,
                                speed_rpm: float, p_ivc_bar: float, crankcase_pressure_bar: float) -> np.ndarray:
    """Motored cylinder pressure over the closed phase, bar.

    Parameters
    ----------
    geom : EngineGeometry
    mot : MotoredConfig
        Wall temperature, charge temperature at IVC, Woschni's C1, blow-by area.
    gas_constant_j_per_kg_k : float
    theta_deg : ndarray
        Uniformly spaced cylinder-local angles from IVC to EVO, deg.
    speed_rpm : float
    p_ivc_bar, crankcase_pressure_bar : float
        Pressure of the charge at IVC; pressure the blow-by flows into.

    Returns
    -------
    ndarray, like ``theta_deg``
    """
    theta_deg = np.asarray(theta_deg, dtype=np.float64)
    step_deg = float(theta_deg[1] - theta_deg[0])
    half = theta_deg[0] + 0.5 * step_deg * np.arange(2 * theta_deg.size - 1)
    v_half = geom.cylinder_volume_m3(half)
    dv_half = geom.dvolume_dtheta_m3_per_rad(half)
    par = kernel_parameters(geom, mot, gas_constant_j_per_kg_k, speed_rpm, crankcase_pressure_bar)
    t0 = mot.ivc_temperature_k
    m0 = p_ivc_bar * 1e5 * v_half[0] / (gas_constant_j_per_kg_k * t0)
    out = np.empty(theta_deg.size)
    _closed_phase(t0, m0, math.radians(step_deg), v_half, dv_half, par, out)
    return out * 1e-5
