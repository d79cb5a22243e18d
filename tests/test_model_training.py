"""RAGD and baselines on small synthetic data (engine geometry + Wiebe-like pressure)."""

import numpy as np
import pytest

from crankpress.engine import EngineGeometry
from crankpress.model.baselines import AverageCycle, PhysicalInverse, train_teacher_forced
from crankpress.model.evaluate import cycle_metrics, format_table, summarise
from crankpress.model.narx import NarxConfig, predict_closed_loop
from crankpress.model.ragd import RagdConfig, train_ragd
from crankpress.model.synth import merge_cylinders, synthesised_acceleration_rad_s2

SMALL = NarxConfig(n_inputs=1, input_delay=4, output_delay=4, n_hidden=8)


def synthetic_cycles(n_cycles, seed=0):
    """Polytropic compression/expansion plus a Wiebe heat release, varying per cycle."""
    geo = EngineGeometry()
    rng = np.random.default_rng(seed)
    theta = -120.0 + np.arange(n_cycles * 720, dtype=np.float64)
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
    alpha = synthesised_acceleration_rad_s2(p, theta).reshape(n_cycles, 720, 1)
    return alpha, d


@pytest.fixture(scope="module")
def data():
    return synthetic_cycles(24, seed=1)


def _cfg(**kw):
    base = dict(n_epochs=40, cycles_per_epoch=4, mu_v=30.0, mu_w=30.0, seed=3)
    base.update(kw)
    return RagdConfig(**base)


def test_ragd_reduces_validation_error(data):
    u, d = data
    res = train_ragd(u[:4], d[:4], u[12:16], d[12:16], _cfg(n_epochs=80, mu_v=10.0, mu_w=10.0), SMALL)
    v = res.curves["val_rmse_bar"]
    assert np.all(np.isfinite(v))
    assert np.nanmin(v) < v[0]  # (epoch selection is on Pmax/angle errors, not on this RMSE)
    assert res.curves["rtrl_fraction_w"].mean() > 0.5
    # on unseen cycles the chosen epoch is far better than the untrained network; whether it
    # beats the average cycle is checked on the simulated test bed (test_model_accuracy.py),
    # not on this tiny network, whose training path is chaotic at rounding level
    from crankpress.model.narx import init_model

    p = predict_closed_loop(res.model, u[16:])
    p0 = predict_closed_loop(init_model(SMALL, res.model.scaling, seed=3), u[16:])
    s = summarise(cycle_metrics(p, d[16:]))
    s0 = summarise(cycle_metrics(p0, d[16:]))
    assert s["mse_bar2"]["mean"] < 0.2 * s0["mse_bar2"]["mean"]
    assert s["pmax_err_pct"]["mean_abs"] < 10.0


def test_ragd_is_seeded_and_reproducible(data):
    u, d = data
    a = train_ragd(u[:4], d[:4], u[12:14], d[12:14], _cfg(n_epochs=5), SMALL)
    b = train_ragd(u[:4], d[:4], u[12:14], d[12:14], _cfg(n_epochs=5), SMALL)
    c = train_ragd(u[:4], d[:4], u[12:14], d[12:14], _cfg(n_epochs=5, seed=4), SMALL)
    assert np.array_equal(a.model.W, b.model.W) and np.array_equal(a.final_V, b.final_V)
    assert not np.array_equal(a.model.W, c.model.W)


def test_ragd_finite_and_bounded_for_many_epochs(data):
    u, d = data
    calls = []
    res = train_ragd(u[:2], d[:2], u[12:13], d[12:13],
                     _cfg(n_epochs=300, cycles_per_epoch=2, mu_v=1.0, mu_w=1.0),
                     SMALL, progress=lambda e, tr, va: calls.append((e, tr, va)))
    assert len(calls) == 300 and calls[-1][0] == 300
    assert np.all(np.isfinite(res.final_W)) and np.all(np.isfinite(res.final_V))
    assert np.abs(res.final_W).max() < 1e3 and np.abs(res.final_V).max() < 1e3
    assert np.all(np.isfinite(res.curves["train_rmse_bar"]))
    assert np.nanmax(res.curves["val_rmse_bar"]) < 10 * d.std()


def test_baselines_run(data):
    u, d = data
    tf = train_teacher_forced(u[:4], d[:4], u[12:14], d[12:14], _cfg(n_epochs=5), SMALL)
    p_tf = predict_closed_loop(tf.model, u[16:])
    assert p_tf.shape == d[16:].shape and tf.model.info["trainer"] == "teacher_forced"
    inv = PhysicalInverse().fit(u[:8], d[:8])
    p_inv = inv.predict(u[16:])
    assert np.all(np.isfinite(p_inv)) and p_inv.shape == d[16:].shape
    avg = AverageCycle().fit(u[:8], d[:8]).predict(u[16:])
    table = format_table({name: summarise(cycle_metrics(p, d[16:]))
                          for name, p in [("teacher forced", p_tf), ("inverse", p_inv),
                                          ("average", avg)]})
    assert "average" in table and table.count("\n") == 4
    # the physical inverse is good away from TDC: better than nothing
    assert summarise(cycle_metrics(p_inv, d[16:]))["pmax_corr"] > 0.0


def test_metrics_on_known_shift():
    th = np.arange(-120, 600, dtype=float)
    local = (th + 120) % 240 - 120
    p = 1 + 10 * np.exp(-0.5 * (local - 15.3) ** 2 / 100)
    q = 1 + 10.5 * np.exp(-0.5 * (local - 16.3) ** 2 / 100)
    s = summarise(cycle_metrics(q[None, :], p[None, :]))
    assert s["theta_err_deg"]["mean"] == pytest.approx(1.0, abs=0.02)
    assert s["pmax_err_pct"]["mean"] == pytest.approx(100 * 0.5 / 11, abs=0.05)
