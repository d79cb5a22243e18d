"""Training data on the 1 deg grid: merging, synthesised acceleration, cycle cutting.

Array-only helpers (docs/method.md sections 4 and 5) plus :func:`sim_dataset`, a development
helper that runs the simulated test bed and returns plain arrays (the simulator is
imported lazily; nothing else in the model stage knows about it).
"""

from __future__ import annotations

import numpy as np

from crankpress.conventions import CYCLE_DEG, FIRING_TDC_DEG
from crankpress.engine import EngineGeometry

__all__ = ["merge_cylinders", "synthesised_acceleration_rad_s2", "cut_cycles", "sim_dataset"]


def merge_cylinders(pressure_bar, theta_deg, firing_tdc_deg=FIRING_TDC_DEG) -> np.ndarray:
    """Merged trace: at each angle the pressure of the cylinder nearest its firing TDC.

    Parameters
    ----------
    pressure_bar : array_like, shape (n, n_cyl)
    theta_deg : array_like, shape (n,)
        Convention-frame crank angle of each sample, deg.
    """
    p = np.asarray(pressure_bar, dtype=np.float64)
    th = np.asarray(theta_deg, dtype=np.float64)
    dist = np.stack([np.abs(np.mod(th - tdc + 0.5 * CYCLE_DEG, CYCLE_DEG) - 0.5 * CYCLE_DEG)
                     for tdc in firing_tdc_deg], axis=1)
    owner = np.argmin(dist + 1e-9 * np.arange(len(firing_tdc_deg)), axis=1)
    return p[np.arange(p.shape[0]), owner]


def synthesised_acceleration_rad_s2(pressure_bar, theta_deg, geometry: EngineGeometry | None = None,
                                    inertia_kg_m2: float = 0.15,
                                    crankcase_bar: float = 1.0) -> np.ndarray:
    """``alpha = sum_c T_gas,c / I_c`` from the cylinder pressures (docs/method.md section 5).

    Parameters
    ----------
    pressure_bar : array_like, shape (n, n_cyl)
        Absolute cylinder pressures, bar.
    theta_deg : array_like, shape (n,)
        Crank angle, deg.
    geometry : EngineGeometry, optional
    inertia_kg_m2 : float
        Crank-train inertia ``I_c``.
    crankcase_bar : float
        Crankcase pressure, bar.
    """
    geo = geometry or EngineGeometry()
    p = np.asarray(pressure_bar, dtype=np.float64)
    th = np.asarray(theta_deg, dtype=np.float64)
    torque = np.zeros(th.shape)
    for c, tdc in enumerate(geo.firing_tdc_deg):
        torque += geo.gas_torque_nm(p[:, c] - crankcase_bar, th - tdc)
    return torque / inertia_kg_m2


def cut_cycles(theta_deg, *signals, cycle_start_deg: float = -120.0, step_deg: float = 1.0):
    """Cut grid signals into whole cycles starting at ``cycle_start_deg + 720 k``.

    Returns
    -------
    theta0_deg : float
        Angle of the first retained sample.
    cut : list of ndarray
        Each signal reshaped to ``(n_cycles, 720 / step, ...)``.
    """
    th = np.asarray(theta_deg, dtype=np.float64)
    spc = int(round(CYCLE_DEG / step_deg))
    first = int(np.ceil((th[0] - cycle_start_deg) / CYCLE_DEG - 1e-9))
    start_deg = cycle_start_deg + first * CYCLE_DEG
    i0 = int(round((start_deg - th[0]) / step_deg))
    n_cycles = (th.size - i0) // spc
    out = [np.asarray(s)[i0:i0 + n_cycles * spc].reshape((n_cycles, spc) + np.shape(s)[1:])
           for s in signals]
    return float(th[i0]), out


def sim_dataset(speed_rpm: float = 1000.0, load_nm: float = 10.0, cycles: int = 200,
                seed: int = 0, inertia_kg_m2: float = 0.15) -> dict:
    """Run the simulated test bed and return the model's arrays (development helper).

    Returns
    -------
    dict
        ``d_bar`` (n_cycles, 720) merged pressure; ``alpha_synth_rad_s2``,
        ``alpha_rad_s2``, ``omega_rad_s`` (n_cycles, 720) synthesised and simulated
        (true) kinematics; ``theta0_deg`` (-120 + 720 k); ``pressure_bar``
        (n_cycles, 720, 3).
    """
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.recording.blocks import TruthKinematics, TruthPressure

    bed = SimTestBed(speed_rpm=speed_rpm, load_nm=load_nm, cycles=cycles, seed=seed)
    tp, tk = [], []
    for b in bed.blocks():
        if isinstance(b, TruthPressure):
            tp.append(b)
        elif isinstance(b, TruthKinematics):
            tk.append(b)
    p = np.concatenate([b.pressure_bar for b in tp]).astype(np.float64)
    th = tp[0].theta0_deg + tp[0].step_deg * np.arange(p.shape[0])
    omega = np.concatenate([b.omega_rad_s for b in tk])
    alpha = np.concatenate([b.alpha_rad_s2 for b in tk])
    if tk[0].theta0_deg != tp[0].theta0_deg or omega.size != p.shape[0]:
        raise RuntimeError("simulator truth streams are not on the same grid")
    geo = getattr(bed, "geometry", None)
    alpha_synth = synthesised_acceleration_rad_s2(p, th, geo, inertia_kg_m2)
    merged = merge_cylinders(p, th)
    theta0, (d, a_s, a, w, pc) = cut_cycles(th, merged, alpha_synth, alpha, omega, p)
    return {"d_bar": d, "alpha_synth_rad_s2": a_s, "alpha_rad_s2": a, "omega_rad_s": w,
            "pressure_bar": pc, "theta0_deg": theta0}
