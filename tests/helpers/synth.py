"""Model training data straight from the simulator's truth, for tests and bench/bench_model.py.

Array-only helpers on the 1 deg grid (docs/method.md sections 4 and 5): merging the
cylinders, cutting cycles, and :func:`sim_dataset`, which runs the simulated test bed and
returns plain arrays with the acceleration synthesised from the true pressures (by
:func:`crankpress.process.synthesis.synthesised_acceleration_rad_s2`). Not part of the
package: the model stage never sees the simulator.
"""

from __future__ import annotations

import numpy as np

from crankpress.conventions import CYCLE_DEG, CYCLE_START_DEG, FIRING_TDC_DEG
from crankpress.engine import EngineGeometry
from crankpress.process.synthesis import synthesised_acceleration_rad_s2

__all__ = ["merge_cylinders", "cut_cycles", "synthetic_cycles", "sim_dataset"]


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


def cut_cycles(theta_deg, *signals, cycle_start_deg: float = CYCLE_START_DEG, step_deg: float = 1.0):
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


def synthetic_cycles(n_cycles, seed=0):
    """Polytropic compression/expansion plus a Wiebe heat release, varying per cycle.

    Returns
    -------
    alpha : ndarray (n_cycles, 720, 1)
        Acceleration synthesised from the three cylinder pressures (I_c = 0.15 kg m^2).
    d : ndarray (n_cycles, 720)
        Merged pressure, bar; cycles from ``CYCLE_START_DEG`` on the 1 deg grid.
    """
    geo = EngineGeometry()
    rng = np.random.default_rng(seed)
    theta = CYCLE_START_DEG + np.arange(n_cycles * 720, dtype=np.float64)
    p = np.empty((theta.size, 3))
    for c, tdc in enumerate(geo.firing_tdc_deg):
        local = np.mod(theta - tdc + 360.0, 720.0) - 360.0
        k = np.floor((theta - tdc + 360.0) / 720.0).astype(int) + 1
        gain = 1.0 + 0.08 * rng.standard_normal(n_cycles + 2)
        vol = geo.cylinder_volume_m3(local)
        motored = 1.0 * (geo.cylinder_volume_m3(180.0) / vol) ** 1.32
        x = np.clip((local + 15.0) / 55.0, 0.0, None)
        burn = (1.0 - np.exp(-5.0 * x**3)) * gain[k]
        p[:, c] = motored * (1.0 + 1.5 * burn * (vol.min() / vol) ** 0.3)
    d = merge_cylinders(p, theta).reshape(n_cycles, 720)
    alpha = synthesised_acceleration_rad_s2(theta, p, geo, inertia_kg_m2=0.15).reshape(n_cycles, 720, 1)
    return alpha, d


def sim_dataset(speed_rpm: float = 1000.0, load_nm: float = 10.0, cycles: int = 200,
                seed: int = 0, inertia_kg_m2: float = 0.15) -> dict:
    """Run the simulated test bed and return the model's arrays (development helper).

    Returns
    -------
    dict
        ``d_bar`` (n_cycles, 720) merged pressure; ``alpha_synth_rad_s2``,
        ``alpha_rad_s2``, ``omega_rad_s`` (n_cycles, 720) synthesised and simulated
        (true) kinematics; ``theta0_deg`` (``CYCLE_START_DEG + 720 k``); ``pressure_bar``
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
    geo = getattr(bed, "geometry", None) or EngineGeometry()
    alpha_synth = synthesised_acceleration_rad_s2(th, p, geo, inertia_kg_m2)
    merged = merge_cylinders(p, th)
    theta0, (d, a_s, a, w, pc) = cut_cycles(th, merged, alpha_synth, alpha, omega, p)
    return {"d_bar": d, "alpha_synth_rad_s2": a_s, "alpha_rad_s2": a, "omega_rad_s": w,
            "pressure_bar": pc, "theta0_deg": theta0}
