"""The lagged inverse on the decoupled acceleration: a driveline mode fixed in hertz."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.signal
from helpers.driveline import MODE, SPC
from helpers.driveline import kinematic_record as _record

from crankpress.model.baselines import KinematicHistory, LaggedInverse, driveline_filter
from crankpress.model.io import ModelFileError, check_values

LAGS = (3.0, 6.0, 10.0, 15.0, 20.0)


def test_the_filter_is_scipys_zero_order_hold_of_the_mode():
    rng = np.random.default_rng(3)
    f_hz, zeta, dt = 17.0, 0.03, 1e-4
    w = 2 * np.pi * f_hz
    alpha = rng.standard_normal(5000) * 1e3
    omega = np.full(alpha.size, np.deg2rad(1.0) / dt)  # 1 deg per sample: uniform dt
    z, zd = driveline_filter(alpha, omega, 1.0, f_hz, zeta)
    sys_d = scipy.signal.cont2discrete((np.array([[0, 1], [-w * w, -2 * zeta * w]]), np.array([[0], [1]]),
                                        np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    _, y, x = scipy.signal.dlsim(sys_d, alpha, x0=np.zeros(2))
    # scipy's state at k + 1 holds the input of sample k; ours after sample k
    ref = np.vstack([x[1:], (sys_d[0] @ x[-1] + sys_d[1][:, 0] * alpha[-1])[None]])
    assert np.max(np.abs(z - ref[:, 0])) <= 1e-9 * np.max(np.abs(ref[:, 0]))
    assert np.max(np.abs(zd - ref[:, 1])) <= 1e-9 * np.max(np.abs(ref[:, 1]))
    _, y_c, _ = scipy.signal.lsim((np.array([[0, 1], [-w * w, -2 * zeta * w]]), np.array([[0], [1]]),
                                   np.eye(2), np.zeros((2, 1))), alpha, dt * np.arange(alpha.size), interp=False)
    assert np.max(np.abs(y_c[1:, 0] - z[:-1])) <= 1e-9 * np.max(np.abs(z))
    # state carried over a cut: the same numbers
    z1, zd1 = driveline_filter(alpha[:1234], omega[:1234], 1.0, f_hz, zeta)
    z2, _ = driveline_filter(alpha[1234:], omega[1234:], 1.0, f_hz, zeta, (z1[-1], zd1[-1]))
    assert np.array_equal(np.concatenate([z1, z2]), z)


def test_bad_modes_are_refused():
    with pytest.raises(ValueError, match="damping ratio"):
        driveline_filter(np.zeros(3), np.ones(3), 1.0, 10.0, 1.0)
    with pytest.raises(ValueError, match="driveline_hz"):
        LaggedInverse(driveline_hz=-1.0)
    with pytest.raises(ValueError, match="both the speed"):
        LaggedInverse(omega_index=None, alpha_index=0, **MODE)


def _truth(u, coef, est):
    """p linear per cycle position in the columns of ``est`` (the decoupled acceleration's lags)."""
    v = est._record_variables(u)
    X = np.concatenate([np.ones((v.shape[0], 1)), v], axis=1)
    pos = np.tile(np.arange(SPC), u.shape[0])
    return np.einsum("nf,nf->n", X, coef[pos]).reshape(u.shape[:2])


def test_a_mode_in_hertz_is_reconstructed_at_an_unseen_speed():
    rng = np.random.default_rng(11)
    truth_est = LaggedInverse(omega_index=1, alpha_index=0, lags_deg=LAGS, **MODE)
    coef = rng.standard_normal((SPC, 4 + len(LAGS))) * np.array([20, 0.1, 2e-3, 1e-4, 1e-3, 1e-3, 5e-4, 5e-4, 2e-4])
    # trained at 1000 and 2000 rpm, unseen at 1500 (the firing frequency crosses the mode between)
    u_tr = np.concatenate([_record(6, rng, 105.0), _record(6, rng, 210.0)])
    u_val, u_te = _record(3, rng, 110.0), _record(3, rng, 157.0)
    d_tr, d_val, d_te = (_truth(u, coef, truth_est) for u in (u_tr, u_val, u_te))
    kw = {"omega_index": 1, "alpha_index": 0, "lags_deg": LAGS, "ridges": (0.0,), "clip": 50.0}
    est = LaggedInverse(**kw, **MODE).fit(u_tr, d_tr, u_val, d_val)
    p = est.predict(u_te)
    assert np.max(np.abs(p - d_te)) < 1e-7 * np.max(np.abs(d_te))
    # today's lagged inverse (the measured acceleration's lags in degrees) cannot follow it
    plain = LaggedInverse(**kw).fit(u_tr, d_tr, u_val, d_val)
    assert np.sqrt(np.mean((plain.predict(u_te) - d_te) ** 2)) > 1e4 * np.sqrt(np.mean((p - d_te) ** 2))


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(5)
    u = np.concatenate([_record(3, rng, 105.0), _record(3, rng, 210.0)])
    d = np.cumsum(u[..., 0], axis=1) * 1e-3 + 0.01 * u[..., 1]
    return LaggedInverse(omega_index=1, alpha_index=0, **MODE).fit(u[:4], d[:4], u[4:], d[4:]), u


@pytest.mark.parametrize("block", [1, 7, 719, 720, 721, 1000, "random"])
def test_stream_over_any_blocks_equals_predict(fitted, block):
    est, u = fitted
    flat = u.reshape(-1, 2)
    n = flat.shape[0]
    cuts = (np.sort(np.random.default_rng(2).choice(n, 25, replace=False)) if block == "random"
            else np.arange(block, n, block))
    state, parts = est.initial_state(), []
    for b in np.split(flat, cuts):
        state, p = est.predict_stream(state, b)
        parts.append(p)
    assert np.array_equal(np.concatenate(parts), est.predict(u).ravel())
    assert isinstance(state, KinematicHistory) and state.filter_state is not None


def test_to_dict_round_trips_and_passes_the_file_checks(fitted):
    est, u = fitted
    doc = est.to_dict()
    plain = json.loads(json.dumps({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in doc.items()}))
    check_values("lagged_inverse", plain, "m.baselines.json")
    back = LaggedInverse.from_dict(plain)
    assert (back.driveline_hz, back.driveline_zeta, back.driveline_inertia_ratio) == (17.0, 0.03, 3.5)
    assert np.array_equal(back.predict(u), est.predict(u))
    with pytest.raises(ModelFileError, match="driveline_zeta"):
        check_values("lagged_inverse", {**plain, "driveline_zeta": 1.5}, "m.baselines.json")


def test_a_file_without_the_driveline_keys_predicts_as_before(fitted):
    est, u = fitted
    plain = LaggedInverse(omega_index=1, alpha_index=0).fit(u[:4], est.predict(u[:4]), u[4:], est.predict(u[4:]))
    old = {k: v for k, v in plain.to_dict().items() if not k.startswith("driveline")}
    assert np.array_equal(LaggedInverse.from_dict(old).predict(u), plain.predict(u))


# ---- a simulated engine whose firing frequency crosses its driveline mode ---------------------

#: Study engine c's sections, its index at TDC: a 35 Hz coupling mode, crossed near 1400 rpm.
ENGINE_C = {"engine": {"bore_m": 0.077, "stroke_m": 0.086, "conrod_m": 0.140, "compression_ratio": 10.2},
            "crank_train": {"j0_kg_m2": 0.10, "reciprocating_mass_kg": 0.36},
            "coupling": {"mode_hz": 35.0, "damping_ratio": 0.06}, "encoder": {"seed": 2207},
            "counters": {"jitter_ns": 20.0}}


@pytest.mark.slow
def test_across_a_mode_between_the_trained_speeds(tmp_path):
    """Trained at 1000/2000 rpm x 10/20 Nm, unseen 1500/15 (firing 37.5 Hz, next to the 35 Hz mode).
    Measured (40 cycles a point, unseen cycles 2..), mean |Pmax error|: today's lagged inverse
    44.8 %; on the decoupled acceleration 1.44 % with the simulator's driveline, 2.85 % with the one
    identified from the recordings (model.driveline: the mode's split between f_d and the inertia
    ratio limits it; docs/model.md, *Identifying the driveline from the recordings*)."""
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.model.evaluate import cycle_errors, summarise
    from crankpress.model.workflow import cycle_theta0_deg, input_arrays
    from crankpress.process.calibration import calibrate_recording
    from crankpress.process.dataset import load_cycles
    from crankpress.process.offline import process_recording

    cfg = SimConfig().replace(**ENGINE_C)
    record(SimTestBed(cfg, mode="coast_down"), tmp_path / "coast.mcap", progress=False)
    cal = calibrate_recording(tmp_path / "coast.mcap")  # the encoder's error pattern, as the study does
    sets = {}
    for rpm, nm in ((1000, 10), (1000, 20), (2000, 10), (2000, 20), (1500, 15)):
        raw, der = tmp_path / f"{rpm}_{nm}.mcap", tmp_path / f"{rpm}_{nm}_p.mcap"
        record(SimTestBed(cfg, speed_rpm=float(rpm), load_nm=float(nm), cycles=40, seed=0), raw, progress=False)
        process_recording(raw, der, calibration=cal, progress=False)
        sets[rpm, nm] = load_cycles(der)
    trained = [sets[p] for p in ((1000, 10), (1000, 20), (2000, 10), (2000, 20))]
    u = [input_arrays(cs, ("alpha", "omega")) for cs in trained]
    ut, dt = np.concatenate([x[:25] for x in u]), np.concatenate([cs.merged_bar[:25] for cs in trained])
    uv, dv = np.concatenate([x[25:33] for x in u]), np.concatenate([cs.merged_bar[25:33] for cs in trained])
    je, jd = cfg.mean_engine_inertia_kg_m2(), cfg.dyno.j_kg_m2
    held = np.sqrt(je / (je + jd))  # the mode with the crank held, against the two-inertia mode
    mode = {"driveline_hz": 35.0 * held, "driveline_zeta": 0.06 * held, "driveline_inertia_ratio": jd / je}
    cs = sets[1500, 15]
    idx = np.arange(2, len(cs))

    def pmax_err_pct(est):
        p = est.predict(input_arrays(cs, ("alpha", "omega")))
        e = cycle_errors(p[idx], cs.merged_bar[idx], theta0_deg=cycle_theta0_deg(cs), step_deg=cs.step_deg,
                         firing_tdc_deg=cs.firing_tdc_deg, window_deg=cs.owner_window_deg,
                         geometry=cs.engine.corrected_geometry(), p_cyl_meas_bar=cs.pressure_bar[idx])
        return summarise(e)["pmax_err_pct"]["mean_abs"]

    today = LaggedInverse(omega_index=1, alpha_index=0).fit(ut, dt, uv, dv)
    decoupled = LaggedInverse(omega_index=1, alpha_index=0, clip=1e9, **mode).fit(ut, dt, uv, dv)
    e_today, e_dec = pmax_err_pct(today), pmax_err_pct(decoupled)
    print(f"unseen 1500/15 Pmax: today's {e_today:.2f} %, decoupled {e_dec:.2f} %")
    assert e_dec < 2.0 and e_today > 10.0
    # the mode identified from the trained recordings' pressures, without the simulator's values
    from crankpress.model.driveline import identify_driveline

    found = identify_driveline(trained)
    assert abs(found.hz / mode["driveline_hz"] - 1.0) < 0.05
    assert abs(found.inertia_ratio / mode["driveline_inertia_ratio"] - 1.0) < 0.25
    assert abs(found.j0_kg_m2 / 0.10 - 1.0) < 0.1 and abs(found.mass_kg / 0.36 - 1.0) < 0.15
    identified = LaggedInverse(omega_index=1, alpha_index=0, clip=1e9, **found.prior_options()).fit(ut, dt, uv, dv)
    e_id = pmax_err_pct(identified)
    print(f"identified driveline: {e_id:.2f} %")
    assert e_id < 3.5
