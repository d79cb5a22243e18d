"""RAGD and baselines on small synthetic data (engine geometry + Wiebe-like pressure)."""

import numpy as np
import pytest
from helpers.synth import synthetic_cycles

from crankpress.model.baselines import AverageCycle, PhysicalInverse, train_teacher_forced
from crankpress.model.evaluate import cycle_errors, format_table, summarise
from crankpress.model.narx import NarxConfig, predict_closed_loop
from crankpress.model.ragd import RagdConfig, train_ragd

SMALL = NarxConfig(n_inputs=1, input_delay=4, output_delay=4, n_hidden=8)


@pytest.fixture(scope="module")
def data():
    return synthetic_cycles(24, seed=1)


def _cfg(**kw):
    base = dict(n_epochs=40, cycles_per_epoch=4, mu_v=30.0, mu_w=30.0, seed=3)
    base.update(kw)
    return RagdConfig(**base)


@pytest.mark.slow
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
    s = summarise(cycle_errors(p, d[16:]))
    s0 = summarise(cycle_errors(p0, d[16:]))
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
    table = format_table({name: summarise(cycle_errors(p, d[16:]))
                          for name, p in [("teacher forced", p_tf), ("inverse", p_inv),
                                          ("average", avg)]})
    blocks = table.split("\n\n")  # header, separator and three rows each, no line wider than 100
    assert "average" in table and len(blocks) > 1 and all(b.count("\n") == 4 for b in blocks)
    assert max(len(line) for line in table.splitlines()) <= 100
    # the physical inverse is good away from TDC: better than nothing
    assert summarise(cycle_errors(p_inv, d[16:]))["pmax_corr"] > 0.0


def test_metrics_on_known_shift():
    th = np.arange(-120, 600, dtype=float)
    local = (th + 120) % 240 - 120
    p = 1 + 10 * np.exp(-0.5 * (local - 15.3) ** 2 / 100)
    q = 1 + 10.5 * np.exp(-0.5 * (local - 16.3) ** 2 / 100)
    s = summarise(cycle_errors(q[None, :], p[None, :]))
    assert s["theta_err_deg"]["mean"] == pytest.approx(1.0, abs=0.02)
    assert s["pmax_err_pct"]["mean"] == pytest.approx(100 * 0.5 / 11, abs=0.05)
