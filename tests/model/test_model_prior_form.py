"""The prior's form across the map (``workflow.prior_form``): on a dual-mass flywheel whose twist crosses
its free play and stop the crank's acceleration is not linear in the gas torque, and the lagged inverse
nonlinear in the accelerations (the speed kept linear) reconstructs the trained points' unseen cycles
where the first-order one cannot; on a linear driveline the first order stays (between two trained speeds a
nonlinear map can swing). Simulated, 4 trained points of 60 cycles (30 training, 10 validation), the
study's dual-mass flywheel (engine d) and the simulator's own linear coupling; docs/model.md, *A nonlinear
driveline: the dual-mass flywheel*."""

from __future__ import annotations

import numpy as np
import pytest

from crankpress.acquire.sim.config import SimConfig
from crankpress.model.baselines import LaggedInverse
from crankpress.model.estimator import EstimatorKind
from crankpress.model.map_check import fit_prior, score
from crankpress.model.workflow import PRIOR_FORM_KEY, TrainSettings, train_recordings

POINTS = ((1000, 10), (1000, 20), (2000, 10), (2000, 20))
#: The study's engine d: the default engine on a dual-mass flywheel (core/cli/study.py SIM_ENGINES).
DMF = {"mode_hz": 9.0, "lash_deg": 0.4, "stop_twist_deg": 2.9, "stop_stiffness_ratio": 8.0, "hysteresis_nm": 2.0}
INPUTS = ("alpha", "omega")


def _train(tmp, coupling: dict | None):
    from helpers.processing import recorded_points

    cfg = SimConfig().replace(adc={"sample_rate_hz": 20e3}, **({"coupling": coupling} if coupling else {}))
    sets = recorded_points(tmp, cfg, POINTS, cycles=60, seed=70)
    settings = TrainSettings(prior=EstimatorKind.LAGGED_INVERSE, epochs=1, hidden=2, train_cycles=30, val_cycles=10,
                             gap=0, block_cycles=10)
    return train_recordings(sets, settings, names=[f"{rpm}/{nm}" for rpm, nm in POINTS])


@pytest.fixture(scope="module")
def dmf(tmp_path_factory):
    return _train(tmp_path_factory.mktemp("prior_form_dmf"), DMF)


@pytest.fixture(scope="module")
def linear(tmp_path_factory):
    return _train(tmp_path_factory.mktemp("prior_form_linear"), None)


def _test_pmax(t, est) -> list[float]:
    """Mean |Pmax error| (%) of ``est`` on each trained point's unseen cycles (40-59)."""
    return [score(est, INPUTS, cs, part.test)["pmax_pct"]["mean_abs"] for cs, part in zip(t.sets, t.parts, strict=True)]


@pytest.mark.slow
def test_a_dual_mass_flywheel_gets_the_nonlinear_prior(dmf):
    """Measured: validation 3.46 % first order against 0.61 % nonlinear; left out 8.35 against 4.45 %; the
    unseen cycles of the trained points, first order 2.16-6.88 %, nonlinear 0.34-1.90 % (1000/20 the worst)."""
    record = dmf.trained.provenance[PRIOR_FORM_KEY]
    assert record["used"], record
    e, lopo = record["validation_pmax_pct"], record["left_out_pmax_pct"]
    assert 2.0 * e["nonlinear"] <= e["first_order"] and lopo["nonlinear"] <= lopo["first_order"]
    row = dmf.trained.estimators[EstimatorKind.LAGGED_INVERSE]
    prior = dmf.trained.estimators[EstimatorKind.RAGD].prior
    assert isinstance(row, LaggedInverse) and isinstance(prior, LaggedInverse)
    assert row.speed_order == prior.speed_order == 1 and row.order == prior.order > 1  # the same prior, both
    trained = [i for i, p in enumerate(dmf.parts) if len(p.train)]
    first = fit_prior(dmf.sets, dmf.parts, trained, INPUTS)  # the first-order form on the same cycles
    nonlinear, linear = _test_pmax(dmf, row), _test_pmax(dmf, first)
    assert max(nonlinear) <= 0.5 * max(linear), (nonlinear, linear)
    assert np.mean(nonlinear) <= 0.5 * np.mean(linear), (nonlinear, linear)


@pytest.mark.slow
def test_a_linear_driveline_keeps_the_first_order_prior(linear):
    """Measured: validation 0.19 % first order against 0.14 % nonlinear (not a factor 2: no check between the
    points is made, and the prior stays first order)."""
    record = linear.trained.provenance[PRIOR_FORM_KEY]
    assert not record["used"] and "left_out_pmax_pct" not in record, record
    e = record["validation_pmax_pct"]
    assert e["nonlinear"] * 2.0 > e["first_order"]
    row = linear.trained.estimators[EstimatorKind.LAGGED_INVERSE]
    assert isinstance(row, LaggedInverse) and row.speed_order == 0 and row.orders == (1,)


def test_the_speed_column_stays_linear_and_the_file_says_so():
    """At order 3 with ``speed_order`` 1 the reconstruction is a line in the speed column (omega^2) at fixed
    accelerations: its second difference over three equally spaced omega^2 is zero, where with the speed at
    the fit's order it is not; the model file holds the key, and one without it reads as the fit's order."""
    rng = np.random.default_rng(3)
    spc, n = 72, 12
    alpha = rng.normal(0.0, 50.0, (n, spc))
    omega = np.sqrt(np.repeat(rng.uniform(100.0**2, 200.0**2, n)[:, None], spc, axis=1))
    u = np.stack([alpha, omega], axis=-1)
    d = 5.0 + 1e-4 * omega**2 + 1e-5 * (omega**2 - 150.0**2) ** 2 / 1e4 + 0.02 * alpha + 1e-5 * alpha**3
    fits = {so: LaggedInverse(omega_index=1, alpha_index=0, step_deg=10.0, orders=(3,), speed_order=so,
                              lags_deg=(10.0, 20.0)).fit(u[:9], d[:9], u[9:], d[9:]) for so in (0, 1)}
    probe = np.repeat(u[:1], 3, axis=0)
    probe[..., 1] = np.sqrt(np.array([120.0**2, 0.5 * (120.0**2 + 180.0**2), 180.0**2]))[:, None]
    for so, est in fits.items():
        p = est.predict_chained(probe, [np.array([0]), np.array([1]), np.array([2])])
        second = np.abs(p[0] - 2.0 * p[1] + p[2]).max()
        assert (second < 1e-9) if so == 1 else (second > 1e-3), (so, second)
    doc = fits[1].to_dict()
    assert doc["speed_order"] == 1
    back = LaggedInverse.from_dict(doc)
    np.testing.assert_array_equal(back.predict(u[9:]), fits[1].predict(u[9:]))
    old = {k: v for k, v in fits[0].to_dict().items() if k != "speed_order"}
    assert LaggedInverse.from_dict(old).speed_order == 0
    with pytest.raises(ValueError, match="speed_order"):
        LaggedInverse(omega_index=1, alpha_index=0, speed_order=-1)
