"""RAGD on a prior: the lagged inverse (a linear map of speed, acceleration, jerk and earlier
accelerations per crank angle) is fitted first and the network learns its residual.

The lagged inverse is checked against a closed-form least-squares reference on a system
that is exactly linear in those variables; RAGD on it against the trainer run by hand on
the residual, and its files against a load that must refuse to drop the prior.
"""

import json

import numpy as np
import pytest
from helpers.model_files import load_model
from helpers.synth import synthetic_cycles

from crankpress.model.baselines import LaggedInverse
from crankpress.model.estimator import EstimatorKind
from crankpress.model.io import FORMAT_PRIOR, ModelFileError
from crankpress.model.narx import NarxConfig, Scaling, predict_closed_loop
from crankpress.model.ragd import RagdConfig, RagdEstimator, train_narx
from crankpress.model.workflow import PRIORS, Bundle, load_bundle, make_prior, parse_prior, prior_cli, save_bundle

SPC = 720
LAGS = (3.0, 6.0, 10.0, 15.0, 20.0)


def _record(n_cycles, rng, speed_rad_s):
    """Random smooth acceleration and a speed ripple around ``speed_rad_s``, (n, SPC, 2)."""
    n = n_cycles * SPC
    a = np.convolve(rng.standard_normal(n + 40), np.ones(8) / 8, mode="same")[20:20 + n] * 3000.0
    w = speed_rad_s + np.cumsum(rng.standard_normal(n)) * 0.05
    return np.stack([a, w], axis=1).reshape(n_cycles, SPC, 2)


def _linear_truth(u, coef, step_deg=1.0):
    """p = c0 + c_w w + c_a a + c_j jerk + sum c_l a(k - l) per cycle position, one record,
    the history before it the first row repeated (as the estimator pads a record's start)."""
    flat = u.reshape(-1, 2)
    lags = [int(round(lag / step_deg)) for lag in LAGS]
    h = max(lags) + 1
    a = np.concatenate([np.repeat(flat[:1, 0], h), flat[:, 0]])
    n = a.size
    X = [np.ones(flat.shape[0]), flat[:, 1], a[h:], (a[h:] - a[h - 1:n - 1]) / np.deg2rad(step_deg)]
    X += [a[h - lag:n - lag] for lag in lags]
    X = np.stack(X, axis=1)
    pos = np.tile(np.arange(SPC), u.shape[0])
    return np.einsum("nf,nf->n", X, coef[pos]).reshape(u.shape[:2]), X


def test_lagged_inverse_recovers_an_exactly_linear_system():
    rng = np.random.default_rng(7)
    coef = rng.standard_normal((SPC, 4 + len(LAGS))) * np.array([20, 0.1, 2e-3, 1e-4, 1e-3, 1e-3, 5e-4, 5e-4, 2e-4])
    u_tr = np.concatenate([_record(6, rng, 105.0), _record(6, rng, 210.0)])
    u_val, u_te = _record(3, rng, 150.0), _record(3, rng, 160.0)
    d_tr, X_tr = _linear_truth(u_tr, coef)
    d_val, _ = _linear_truth(u_val, coef)
    d_te, _ = _linear_truth(u_te, coef)
    # clip wide: a test sample may lie a little outside its window's training range
    est = LaggedInverse(omega_index=1, alpha_index=0, lags_deg=LAGS, ridges=(0.0,), clip=50.0, speed_power=1).fit(
        u_tr, d_tr, u_val, d_val)
    assert est.lag_samples() == (3, 6, 10, 15, 20)
    # closed-form reference: per cycle position, numpy's least squares on the raw variables
    pos = np.tile(np.arange(SPC), u_tr.shape[0])
    ref = np.stack([np.linalg.lstsq(X_tr[pos == k], d_tr.ravel()[pos == k], rcond=None)[0] for k in range(SPC)])
    assert np.max(np.abs(ref - coef)) < 1e-6 * np.max(np.abs(coef))
    # the estimator (variables mapped to [-1, 1] per window) reconstructs unseen speeds exactly
    p = est.predict(u_te)
    assert np.max(np.abs(p - d_te)) < 1e-7 * np.max(np.abs(d_te))
    # without the lags the same system is not linear in the remaining columns: far worse
    short = LaggedInverse(omega_index=1, alpha_index=0, lags_deg=(), ridges=(0.0,), clip=50.0, speed_power=1).fit(
        u_tr, d_tr, u_val, d_val)
    assert np.sqrt(np.mean((short.predict(u_te) - d_te) ** 2)) > 1e3 * np.sqrt(np.mean((p - d_te) ** 2))


def test_the_speed_column_squared_carries_an_omega_squared_term_between_two_trained_speeds():
    """The reciprocating masses' torque goes with omega^2: a system with such a term, trained at two
    speeds, is exact at a third with the squared column (the default) and not with omega itself."""
    rng = np.random.default_rng(11)
    coef = rng.standard_normal((SPC, 4 + len(LAGS))) * np.array([20, 0.1, 2e-3, 1e-4, 1e-3, 1e-3, 5e-4, 5e-4, 2e-4])
    u_tr = np.concatenate([_record(6, rng, 105.0), _record(6, rng, 210.0)])
    u_val, u_te = _record(3, rng, 150.0), _record(3, rng, 160.0)

    def truth(u):
        sq = u.copy()
        sq[..., 1] = u[..., 1] ** 2 / 200.0  # the speed enters squared (rad^2/s^2, scaled to O(omega))
        return _linear_truth(sq, coef)[0]

    d_tr, d_val, d_te = truth(u_tr), truth(u_val), truth(u_te)
    kw = dict(omega_index=1, alpha_index=0, lags_deg=LAGS, ridges=(0.0,), clip=50.0)
    squared = LaggedInverse(**kw).fit(u_tr, d_tr, u_val, d_val)
    linear = LaggedInverse(**kw, speed_power=1).fit(u_tr, d_tr, u_val, d_val)
    assert squared.speed_power == 2
    err_sq = np.sqrt(np.mean((squared.predict(u_te) - d_te) ** 2))
    err_lin = np.sqrt(np.mean((linear.predict(u_te) - d_te) ** 2))
    assert err_sq < 1e-6 * np.max(np.abs(d_te)) and err_lin > 1e3 * err_sq
    # a file written before the key (speed in omega) loads as it was written; the key round-trips
    doc = linear.to_dict()
    del doc["speed_power"]
    assert LaggedInverse.from_dict(doc).speed_power == 1
    assert np.array_equal(LaggedInverse.from_dict(doc).predict(u_te), linear.predict(u_te))
    assert LaggedInverse.from_dict(squared.to_dict()).speed_power == 2
    with pytest.raises(ValueError, match="speed_power"):
        LaggedInverse(speed_power=3)


def test_lags_outside_a_cycle_are_refused():
    for lags in ((0.0,), (-3.0,), (1e300,), (float("inf"),), (float("nan"),)):
        with pytest.raises(ValueError, match="lags_deg"):
            LaggedInverse(lags_deg=lags)
    with pytest.raises(ValueError, match="step_deg"):
        LaggedInverse(step_deg=0.0)


def test_lags_are_whole_samples_of_the_grid():
    assert LaggedInverse(step_deg=2.0, lags_deg=(3.0, 6.0, 10.0, 15.0, 20.0)).lag_samples() == (2, 3, 5, 8, 10)
    assert LaggedInverse(step_deg=2.0, lags_deg=(0.5, 1.0, 2.0)).lag_samples() == (1,)
    assert LaggedInverse(step_deg=1.0, lags_deg=(20.0,))._history_rows() == 21


@pytest.fixture(scope="module")
def data():
    return synthetic_cycles(10, seed=5)


SMALL = NarxConfig(n_inputs=1, input_delay=3, output_delay=3, n_hidden=5, input_names=("alpha_rad_s2",))
CFG = RagdConfig(n_epochs=5, cycles_per_epoch=2, seed=1)


@pytest.fixture(scope="module")
def on_prior(data):
    u, d = data
    return RagdEstimator(SMALL, CFG, prior=LaggedInverse(omega_index=None, alpha_index=0), debias=False).fit(
        u[:4], d[:4], u[4:6], d[4:6])


def test_debias_takes_the_sums_mean_error_off_the_prior_at_every_position(data):
    u, d = data
    d = d + 3.0 * np.tanh(u[..., 0] / np.std(u)) ** 2  # not linear in the kinematics: the network has work

    def fit(debias):
        prior = LaggedInverse(omega_index=None, alpha_index=0)
        return RagdEstimator(SMALL, CFG, prior=prior, debias=debias).fit(u[:4], d[:4], u[4:6], d[4:6])

    on_prior, deb = fit(False), fit(True)
    assert np.array_equal(deb.model.W, on_prior.model.W) and np.array_equal(deb.model.V, on_prior.model.V)
    off = (on_prior.predict(u[:4]) - d[:4]).mean(axis=0)
    rms = float(np.sqrt(np.mean(off ** 2)))
    assert rms > 1e-4  # bar: there is an offset to take off, 10^4 times the tolerances below
    assert deb.debias_rms_bar == pytest.approx(rms, rel=1e-12) and on_prior.debias_rms_bar is None
    # the sum now has zero mean error at every position of the training cycles ...
    assert np.max(np.abs((deb.predict(u[:4]) - d[:4]).mean(axis=0))) < 1e-9 * float(np.max(np.abs(d)))
    # ... and every reconstruction is the one without, less that offset
    np.testing.assert_allclose(deb.predict(u[6:]), on_prior.predict(u[6:]) - off, rtol=0,
                               atol=1e-9 * float(np.max(np.abs(d))))
    # streamed in uneven blocks it is the same, bit for bit
    flat = u[6:].reshape(-1, u.shape[-1])
    state, parts = deb.initial_state(), []
    for a, b in ((0, 1), (1, 500), (500, 1777), (1777, flat.shape[0])):
        state, p = deb.predict_stream(state, flat[a:b])
        parts.append(p)
    assert np.array_equal(np.concatenate(parts), deb.predict(u[6:]).ravel())


def test_an_inverse_models_shift_is_the_least_squares_of_the_offset_on_each_windows_angle_terms(data):
    from crankpress.model.baselines import InverseModel, chebyshev_columns

    u, d = data
    spc = d.shape[1]
    est = InverseModel(omega_index=None, alpha_index=0, window_degs=(6.0,), orders=(1,)).fit(
        u[:4], d[:4], u[4:6], d[4:6])
    n_w = 6
    before = est.predict(u[6:])
    rng = np.random.default_rng(3)
    x = (2.0 * np.arange(n_w) + 1.0) / n_w - 1.0
    basis = np.stack([np.ones(n_w), *chebyshev_columns(x, 2)], axis=1)
    inside = (basis @ rng.standard_normal((3, spc // n_w))).T.ravel()  # a quadratic in each window
    est.shift(inside)
    np.testing.assert_allclose(est.predict(u[6:]), before - inside, rtol=0, atol=1e-9)
    est.shift(-inside)
    general = rng.standard_normal(spc)
    est.shift(general)
    moved = (before - est.predict(u[6:]))[0]  # what came off, the same in every cycle
    for w in range(spc // n_w):  # the remainder is orthogonal to the window's angle terms
        r = general[w * n_w:(w + 1) * n_w] - moved[w * n_w:(w + 1) * n_w]
        assert np.max(np.abs(basis.T @ r)) < 1e-9
    with pytest.raises(ValueError, match="offset of shape"):
        est.shift(np.zeros(spc + 1))


def test_ragd_on_a_prior_is_the_trainer_on_the_residual(data, on_prior):
    u, d = data
    prior = LaggedInverse(omega_index=None, alpha_index=0).fit(u[:4], d[:4], u[4:6], d[4:6])
    base_tr, base_val = prior.predict(u[:4]), prior.predict(u[4:6])
    assert np.array_equal(on_prior.prior.coef, prior.coef)
    ref = train_narx(u[:4], d[:4] - base_tr, u[4:6], d[4:6] - base_val, SMALL, CFG)
    by_hand = train_narx(u[:4], d[:4], u[4:6], d[4:6], SMALL, CFG, base_train=base_tr, base_val=base_val)
    assert np.array_equal(by_hand.model.W, on_prior.model.W) and np.array_equal(by_hand.model.V, on_prior.model.V)
    # the online trajectory is the one on the residual; only the epoch's choice adds the prior back
    assert np.array_equal(ref.final_W, on_prior.result.final_W) and np.array_equal(ref.final_V, on_prior.result.final_V)
    # the target scaling is the residual's, not the pressure's
    sc = Scaling.fit(u[:4], d[:4] - base_tr)
    assert on_prior.model.scaling.target_offset_bar == sc.target_offset_bar
    assert on_prior.model.scaling.target_scale_bar == sc.target_scale_bar
    assert sc.target_scale_bar < 0.5 * Scaling.fit(u[:4], d[:4]).target_scale_bar
    # the reconstruction is prior + network, and the epoch was chosen on that sum
    p_val = on_prior.predict(u[4:6])
    assert np.array_equal(p_val, base_val + predict_closed_loop(on_prior.model, u[4:6]))
    best = on_prior.result.best_epoch
    rmse = on_prior.result.curves["val_rmse_bar"][best - 1]
    assert rmse == pytest.approx(np.sqrt(np.mean((p_val - d[4:6]) ** 2)), rel=1e-9)
    with pytest.raises(ValueError, match="base_train and base_val"):
        train_narx(u[:4], d[:4], u[4:6], d[4:6], SMALL, CFG, base_train=base_tr)


def test_a_scaling_given_keeps_its_inputs_and_takes_the_residuals_target(data):
    u, d = data
    given = Scaling(np.array([0.0]), np.array([1234.0]), 99.0, 77.0)
    est = RagdEstimator(SMALL, CFG, given, prior=LaggedInverse(omega_index=None, alpha_index=0)).fit(
        u[:4], d[:4], u[4:6], d[4:6])
    sc = est.model.scaling
    assert list(sc.input_scale) == [1234.0] and sc.target_offset_bar != 99.0 and sc.target_scale_bar != 77.0


def test_a_bundle_on_a_prior_round_trips_and_old_readers_refuse_it(data, on_prior, tmp_path):
    u, d = data
    b = Bundle({EstimatorKind.RAGD: on_prior}, ("alpha",), {}, {"recording": "synthetic"})
    main = save_bundle(tmp_path / "m", b)
    doc = json.loads(main.read_text())
    assert doc["format"] == FORMAT_PRIOR and doc["prior"]["kind"] == "lagged_inverse"
    back = load_bundle(main)
    assert np.array_equal(back.estimators[EstimatorKind.RAGD].predict(u[6:]), on_prior.predict(u[6:]))
    with pytest.raises(ModelFileError, match="load_bundle"):
        load_model(main)  # the network alone would silently drop the prior
    for damage in ({"kind": "ragd"}, "lagged", {"kind": "nonsense"}):
        bad = dict(doc, prior=damage)
        main.write_text(json.dumps(bad))
        with pytest.raises(ModelFileError, match="prior"):
            load_bundle(main)
    bad = dict(doc)
    bad["prior"] = dict(doc["prior"], coef=doc["prior"]["coef"][:-1])
    main.write_text(json.dumps(bad))
    with pytest.raises(ModelFileError, match="windows"):
        load_bundle(main)


def test_priors_by_name():
    assert set(PRIORS) == {None, EstimatorKind.LAGGED_INVERSE}
    assert make_prior(None, ("alpha", "omega"), 1.0) is None
    p = make_prior(EstimatorKind.LAGGED_INVERSE, ("alpha", "omega"), 2.0)
    assert isinstance(p, LaggedInverse) and (p.alpha_index, p.omega_index, p.step_deg) == (0, 1, 2.0)
    with pytest.raises(ValueError, match="choose from none, lagged"):
        make_prior("cubic", ("alpha",), 1.0)
    with pytest.raises(ValueError, match="needs omega or alpha"):
        make_prior(EstimatorKind.LAGGED_INVERSE, ("phase_sin",), 1.0)
    assert parse_prior("lagged") is EstimatorKind.LAGGED_INVERSE and parse_prior("none") is None
    assert [prior_cli(p) for p in PRIORS] == ["none", "lagged"]
    for other in ("lagged_inverse", "lagged inverse", "cubic"):  # one spelling on the command line
        with pytest.raises(ValueError, match="choose from none, lagged"):
            parse_prior(other)
