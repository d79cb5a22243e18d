"""The nonlinear coupling (dual-mass flywheel) the lagged inverse can decouple: kernel, streaming, files."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from crankpress.model import coupling as C
from crankpress.model.baselines import LaggedInverse
from crankpress.model.io import ModelFileError, check_values

SPC = 720
#: A dual-mass flywheel's coupling: first stage at 5 Hz with the crank held, 0.4 deg free play, a stop
#: six times stiffer 2 deg beyond it, friction, a speed loop with a 5 ms lag, a constant load.
COUPLING = {"hz": 5.0, "lash_deg": 0.4, "stop_twist_deg": 2.0, "stiffness_ratio": 6.0, "zeta": 0.05,
            "friction_rad_s2": 3.0, "ground_per_s": 8.0, "ground_lag_s": 0.005, "inertia_ratio": 3.0,
            "load_c0": 40.0, "load_c_omega": 0.0, "load_c_alpha": 0.0, "load_c_omega_alpha": 0.0,
            "alpha_rms_init": 500.0}
VALUES = tuple(COUPLING[k] for k in C.FIELDS)


def _firing(n_samples, rng, speed_rad_s=150.0):
    """A firing-order acceleration (1.5 per revolution) with noise and a speed ripple, per 1-deg sample."""
    th = np.deg2rad(np.arange(n_samples))
    alpha = 900.0 * np.sin(1.5 * th) + 150.0 * rng.standard_normal(n_samples)
    omega = speed_rad_s + 2.0 * np.sin(1.5 * th + 0.3)
    return alpha, omega


def _reference(alpha, omega, state):
    """The same ODE by scipy's solve_ivp, the acceleration held over each sample's step."""
    c = COUPLING
    w1 = 2 * math.pi * c["hz"]
    a = 0.5 * math.radians(c["lash_deg"])
    z, zd, wbar, a2, y = state
    out = []
    for al, om in zip(alpha, omega, strict=True):
        dt = math.radians(1.0) / om
        f = 1.0 - math.exp(-dt / C.LOAD_TAU_S)
        wbar += f * (om - wbar)
        a2 += f * (al * al - a2)
        force = al + c["load_c0"]

        def rhs(_t, s, force=force, dwe=om - wbar):
            spring = C.spring_twist(np.array(s[0]), c["lash_deg"], c["stop_twist_deg"], c["stiffness_ratio"])
            g = w1 * w1 * float(spring) + 2 * c["zeta"] * w1 * s[1] + c["friction_rad_s2"] * math.tanh(
                s[1] / C.FRICTION_RATE_RAD_S)
            u = c["ground_per_s"] * (dwe - s[1])
            return [s[1], force - g + s[2], (u - s[2]) / c["ground_lag_s"]]

        sol = solve_ivp(rhs, (0.0, dt), [z, zd, y], method="DOP853", rtol=1e-11, atol=1e-13)
        z, zd, y = sol.y[:, -1]
        out.append(z)
    assert a > 0
    return np.array(out)


@pytest.mark.slow
def test_the_kernel_is_the_ode_solved_by_scipy():
    alpha, omega = _firing(400, np.random.default_rng(2))
    state = C.initial_state(VALUES, 1.0, float(omega[0]))
    # the static twist of the load: beyond the free play, the spring carrying it
    stat = C.spring_twist(np.array(state[0]), COUPLING["lash_deg"], COUPLING["stop_twist_deg"],
                          COUPLING["stiffness_ratio"]) * (2 * math.pi * COUPLING["hz"]) ** 2
    assert float(stat) == pytest.approx(COUPLING["load_c0"], rel=1e-6)
    z, zd, g, _ = C.coupling_filter(alpha, omega, 1.0, VALUES, state)
    ref = _reference(alpha, omega, state)
    assert np.ptp(ref) > math.radians(2.0)  # the twist swings across the free play and the stop
    assert np.max(np.abs(z - ref)) < 1e-7  # rad; RK4 at the sample's step against an adaptive 8th order


def test_the_coupling_streams_bit_identically_however_cut():
    alpha, omega = _firing(3 * SPC, np.random.default_rng(5))
    whole = C.coupling_filter(alpha, omega, 1.0, VALUES)
    state, parts = None, []
    for lo, hi in ((0, 1), (1, 500), (500, 1501), (1501, alpha.size)):
        z, _, g, state = C.coupling_filter(alpha[lo:hi], omega[lo:hi], 1.0, VALUES, state)
        parts.append(g)
    np.testing.assert_array_equal(np.concatenate(parts), whole[2])


@pytest.fixture(scope="module")
def fitted():
    """A lagged inverse on the decoupled acceleration, fitted on random kinematics (2 points)."""
    rng = np.random.default_rng(7)
    u = []
    for speed in (110.0, 200.0):
        a, w = _firing(6 * SPC, rng, speed)
        u.append(np.stack([a, w], axis=1).reshape(6, SPC, 2))
    u_all = np.concatenate(u)
    d = 5.0 + 0.01 * np.abs(u_all[..., 0]) + 0.001 * u_all[..., 1]
    est = LaggedInverse(omega_index=1, alpha_index=0, step_deg=1.0, coupling=VALUES, clip=100.0)
    return est.fit(u_all[[0, 1, 2, 6, 7, 8]], d[[0, 1, 2, 6, 7, 8]], u_all[[3, 9]], d[[3, 9]]), u_all


def test_the_prior_on_a_coupling_streams_as_it_predicts(fitted):
    est, u = fitted
    rec = u[6:]
    whole = est.predict(rec)
    state, out = est.initial_state(), []
    flat = rec.reshape(-1, 2)
    for lo, hi in ((0, 7), (7, 1000), (1000, 2880), (2880, flat.shape[0])):
        state, p = est.predict_stream(state, flat[lo:hi])
        out.append(p)
    np.testing.assert_array_equal(np.concatenate(out), whole.reshape(-1))
    # the coupling changes what the prior sees: the same fit without it predicts otherwise
    plain = LaggedInverse(omega_index=1, alpha_index=0, step_deg=1.0, clip=100.0)
    assert not np.allclose(est.decoupled(flat, None)[0], plain.decoupled(flat, None)[0])


def test_a_model_file_holds_the_coupling_and_old_files_have_none(fitted):
    est, u = fitted
    doc = est.to_dict()
    assert doc["coupling"] == list(VALUES)
    check_values("lagged_inverse", {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in doc.items()},
                 "model.json")
    back = LaggedInverse.from_dict(doc)
    np.testing.assert_array_equal(back.predict(u[6:8]), est.predict(u[6:8]))
    old = {k: v for k, v in doc.items() if k != "coupling"}
    assert LaggedInverse.from_dict(old).coupling == ()
    assert "coupling" not in LaggedInverse(omega_index=1, alpha_index=0).to_dict()
    with pytest.raises(ModelFileError, match="coupling"):
        check_values("lagged_inverse", {**{k: (v.tolist() if isinstance(v, np.ndarray) else v)
                                           for k, v in doc.items()}, "coupling": list(VALUES[:5])}, "model.json")
    with pytest.raises(ValueError, match="coupling has 3 values"):
        LaggedInverse(omega_index=1, alpha_index=0, coupling=(1.0, 2.0, 3.0))


#: The coupling of the identification test (the search starts elsewhere: module START, GRID_*).
TRUTH = {"hz": 4.0, "lash_deg": 0.3, "stop_twist_deg": 2.5, "stiffness_ratio": 6.0, "zeta": 0.05,
         "friction_rad_s2": 4.0, "ground_per_s": 8.0}
J_D, J_0, MASS = 0.3, 0.1, 0.4


def _rows(speed_rad_s, load_nm, rng, n_cycles=20):
    """Torque-balance rows of a two-inertia crank train whose coupling is :data:`TRUTH` (as torque_rows)."""
    from types import SimpleNamespace

    alpha, omega = _firing(n_cycles * SPC, rng, speed_rad_s)
    vals = [{**TRUTH, "ground_lag_s": 0.0, "inertia_ratio": 1.0, "load_c0": load_nm / J_D}.get(k, 0.0)
            for k in C.FIELDS]
    # started where the identification starts a run (its first cycle's state after passes over it)
    start = C.warm_state(SimpleNamespace(alpha=alpha, omega=omega, step_deg=1.0, samples_per_cycle=SPC), vals)
    g = C.coupling_filter(alpha, omega, 1.0, vals, start)[2]
    recip = 0.01 * np.sin(np.deg2rad(np.arange(alpha.size)) * 3.0) * alpha
    torque = J_0 * alpha + MASS * recip + J_D * g + 0.02 * (omega - omega.mean()) + 12.0
    keep = np.zeros(alpha.size, dtype=bool)
    keep[SPC:-SPC:4] = True
    return SimpleNamespace(alpha=alpha, omega=omega, recip=recip, torque=torque, keep=keep, step_deg=1.0,
                           samples_per_cycle=SPC, mean_recip_inertia_per_kg=0.0), load_nm


@pytest.mark.slow
def test_the_search_recovers_a_dual_mass_flywheel_from_its_torque_balance():
    rng = np.random.default_rng(11)
    runs = [_rows(110.0, 5.0, rng), _rows(110.0, 12.0, rng), _rows(200.0, 5.0, rng), _rows(200.0, 12.0, rng)]
    found, jd, coef, rms = C.fit_runs(runs, 3.0 * J_0)
    torque_rms = float(np.sqrt(np.mean(np.concatenate([r.torque[r.keep] - r.torque[r.keep].mean() for r, _ in runs])
                                       ** 2)))
    assert rms < 0.01 * torque_rms  # N m
    assert jd == pytest.approx(J_D, rel=0.03)
    assert found["hz"] == pytest.approx(TRUTH["hz"], rel=0.01)
    assert found["stiffness_ratio"] == pytest.approx(TRUTH["stiffness_ratio"], rel=0.05)
    stop = 0.5 * found["lash_deg"] + found["stop_twist_deg"]  # where the stop begins
    assert stop == pytest.approx(0.5 * TRUTH["lash_deg"] + TRUTH["stop_twist_deg"], abs=0.15)
    assert found["lash_deg"] == pytest.approx(TRUTH["lash_deg"], abs=0.2)
    assert coef[0] == pytest.approx(J_0, rel=0.02)


def _fit(**kw):
    base = {k: v for k, v in COUPLING.items() if k in {f.name for f in dataclasses.fields(C.CouplingFit)}}
    return C.CouplingFit(**{**base, "rms_linear_nm": 10.0, "rms_without_nm": 14.0, **kw})


def test_the_rule_takes_the_coupling_where_it_explains_the_torque_clearly_better():
    assert C.COUPLING_RATIO_MAX == 0.7
    assert _fit(rms_nm=6.9).explains_torque  # 0.69 of the better (linear) fit's residual
    assert not _fit(rms_nm=7.1).explains_torque
    assert _fit(rms_nm=9.0, rms_linear_nm=float("nan")).explains_torque  # no linear fit: 0.64 of none's
    assert not _fit(rms_nm=1.0, inertia_ratio=-1.0).explains_torque  # unphysical values
    assert not _fit(rms_nm=1.0, stiffness_ratio=0.5).explains_torque


def test_the_prior_of_a_coupling_decouples_it_unclipped():
    from crankpress.model.estimator import EstimatorKind
    from crankpress.model.workflow import DRIVELINE_CLIP, make_prior

    est = make_prior(EstimatorKind.LAGGED_INVERSE, ("alpha", "omega"), 1.0, _fit(rms_nm=1.0))
    assert isinstance(est, LaggedInverse)
    assert est.coupling == VALUES and est.clip == DRIVELINE_CLIP and est.driveline_hz == 0.0


def test_train_says_what_it_found_and_whether_it_decouples_it():
    from crankpress.model.workflow import driveline_text

    rec = {"hz": 5.2, "two_inertia_hz": 6.0, "zeta": 0.1, "inertia_ratio": -0.99, "residual_ratio": 0.67,
           "trained_firing_hz": [25.0, 50.0], "used": False,
           "coupling": {**_fit(rms_nm=7.7).to_dict(), "residual_ratio": 0.77, "used": False}}
    line = driveline_text(rec)
    assert "coupling identified: 5.00 Hz first stage, free play 0.40 deg, stop after 2.00 deg" in line
    assert line.endswith("not used (it must leave at most 70% of it)")
    rec["coupling"] = {"used": False, "reason": "no brake torque (test_point.load_nm) recorded"}
    assert driveline_text(rec).endswith("coupling not identified (no brake torque (test_point.load_nm) recorded)")


def test_one_trained_speed_gives_one_firing_frequency():
    """Recordings of one speed (two loads): the trained firing frequencies read ``50 Hz``, not ``50-50 Hz``."""
    from crankpress.model.workflow import driveline_text

    rec = {"hz": 14.6, "two_inertia_hz": 24.1, "zeta": 0.06, "inertia_ratio": 1.72, "residual_ratio": 0.15,
           "trained_firing_hz": [50.02, 49.98], "used": False}
    assert driveline_text(rec).endswith("trained firing frequencies, 50 Hz)")
