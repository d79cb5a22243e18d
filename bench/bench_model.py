"""Benchmark of the model stage (a script, not a test).

Measures, on one core, for 24 hidden neurons, two inputs, delays 6/6:

* RAGD training time per sample (numba kernel) vs a plain NumPy implementation of the
  same per-sample step (forward, RTRL total derivatives, switch, normalised update);
* closed-loop prediction throughput (numba kernel) vs a plain NumPy step loop.

* the whole trainer (presentation + the per-epoch closed-loop validation scoring) per
  presented sample, on one operating point and on four points (a multi-recording
  training set: concatenated cycle sets, interleaved blocks), and the ratio of the two;
* the inverse-model baseline's fit and prediction throughput beside RAGD's.

Run: ``.venv/bin/python bench/bench_model.py``. Targets: <= 2 us/sample training,
>= 5 M samples/s prediction, multi-recording training at the same cost per sample.
``--accuracy`` also runs the acceptance case (simulated test bed, 1000 rpm 10 Nm,
synthesised acceleration; train cycles 0-9, validation 200-239, test 250-398) and prints
RAGD beside the baselines.
"""

from __future__ import annotations

import time

import numpy as np

from crankpress.model import kernels as K
from crankpress.model.narx import NarxConfig, init_weights, initial_state, predict_scaled


def numpy_ragd_step(W, V, x, DV, DW, d_t, hyp, l_out, fb):
    """One RAGD step in plain NumPy (same maths as the kernel, W layout (m, n))."""
    h = 1.0 / (1.0 + np.exp(-(W @ x)))
    y = V[0] + V[1:] @ h
    a = V[1:] * h * (1.0 - h)
    c = a @ W[:, fb:fb + l_out]
    gv = np.concatenate([[1.0], h])
    gw = np.outer(a, x)
    tv = gv + np.tensordot(c, DV, 1)
    tw = gw + np.tensordot(c, DW, 1)
    DV[1:], DW[1:] = DV[:-1].copy(), DW[:-1].copy()
    DV[0], DW[0] = tv, tw
    e = d_t - y
    alpha_v, alpha_w, mu_v, mu_w, eps = hyp[:5]
    gV = tv if gv @ tv >= eps * (gv @ gv) else gv
    gW = tw if np.sum(gw * tw) >= eps * np.sum(gw * gw) else gw
    V += alpha_v * e / max(mu_v * (gV @ gV), 1.0) * gV
    W += alpha_w * e / max(mu_w * np.sum(gW * gW), 1.0) * gW
    return y


def numpy_predict_step(W, V, x):
    """One closed-loop forward step in plain NumPy."""
    h = 1.0 / (1.0 + np.exp(-(W @ x)))
    return V[0] + V[1:] @ h


def main():
    cfg = NarxConfig(n_inputs=2, input_delay=6, output_delay=6, n_hidden=24,
                     input_names=("alpha_rad_s2", "omega_rad_s"))
    m, n, l_out, fb = cfg.n_hidden, cfg.n_regressors, cfg.output_delay, cfg.feedback_index
    W, V = init_weights(cfg, 0)
    rng = np.random.default_rng(0)
    T = 72_000
    us = rng.standard_normal((T, 2))
    ds = np.sin(np.arange(T) * 2 * np.pi / 240.0)
    hyp = np.array([0.9, 0.9, 10.0, 10.0, 0.01, 0.0, 1e3])

    # --- training, numba
    WT = np.ascontiguousarray(W.T)
    Vn = V.copy()
    x = initial_state(cfg).regressor
    DV, DW = np.zeros((l_out + 1, m + 1)), np.zeros((l_out + 1, n, m))
    pos = np.zeros(1, np.int64)
    def args():
        return np.zeros_like(WT), np.zeros_like(Vn), np.zeros(K.N_STATS)

    K.ragd_presentation(WT, Vn, us[:100], ds[:100], x, DV, DW, pos, hyp, False, *args())
    best = np.inf
    for _ in range(7):  # best of 7 short runs: this VM's neighbours slow single runs by up to 40 %
        t0 = time.perf_counter()
        K.ragd_presentation(WT, Vn, us, ds, x, DV, DW, pos, hyp, False, *args())
        best = min(best, time.perf_counter() - t0)
    train_numba_us = best / T * 1e6

    # --- training, numpy
    Wp, Vp = W.copy(), V.copy()
    xp = initial_state(cfg).regressor
    DVp, DWp = np.zeros((l_out, m + 1)), np.zeros((l_out, m, n))
    Tn = 3000
    t0 = time.perf_counter()
    for t in range(Tn):
        xp[2:8], xp[9:15] = xp[1:7].copy(), xp[8:14].copy()
        xp[1], xp[8] = us[t]
        y = numpy_ragd_step(Wp, Vp, xp, DVp, DWp, ds[t], hyp, l_out, fb)
        xp[fb + 1:] = xp[fb:-1].copy()
        xp[fb] = y
    train_numpy_us = (time.perf_counter() - t0) / Tn * 1e6

    # --- prediction, numba
    Tp = 2_000_000
    up = rng.standard_normal((Tp, 2))
    predict_scaled(W, V, cfg, up[:100])
    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        predict_scaled(W, V, cfg, up)
        best = min(best, time.perf_counter() - t0)
    pred_numba_ms = Tp / best / 1e6

    # --- prediction, numpy
    xp = initial_state(cfg).regressor
    Tn = 20_000
    t0 = time.perf_counter()
    for t in range(Tn):
        xp[2:8], xp[9:15] = xp[1:7].copy(), xp[8:14].copy()
        xp[1], xp[8] = up[t]
        y = numpy_predict_step(W, V, xp)
        xp[fb + 1:] = xp[fb:-1].copy()
        xp[fb] = y
    pred_numpy_ms = Tn / (time.perf_counter() - t0) / 1e6

    print(f"network: {m} hidden, 2 inputs, delays {cfg.input_delay}/{l_out}, n = {n}")
    print(f"RAGD training   numba {train_numba_us:8.3f} us/sample   numpy {train_numpy_us:8.2f}"
          f" us/sample   speed-up x{train_numpy_us / train_numba_us:6.1f}   (target <= 2 us)")
    print(f"closed loop     numba {pred_numba_ms:8.3f} M samples/s  numpy {pred_numpy_ms:8.4f}"
          f" M samples/s  speed-up x{pred_numba_ms / pred_numpy_ms:6.1f}   (target >= 5 M/s)")
    one, four, prior, prior_s = trainer_per_sample()
    print(f"whole trainer   one point {one:8.3f} us/sample   four points {four:8.3f} us/sample   "
          f"ratio {four / one:5.2f}   (target: ratio ~1; the 2 us target is the RAGD step's, above)")
    print(f"on the prior    four points {prior:8.3f} us/sample   ratio to four points without it {prior / four:5.2f};"
          f"   the prior's fit + predictions once {prior_s:.2f} s (of a 1000-epoch run's "
          f"~{four * 1000 * 10 * 720 / 1e6:.0f} s)")
    for name, (fit_ms, pred_ms) in inverse_model_speed().items():
        print(f"{name:15s} fit {fit_ms:8.3f} M samples/s (training + validation cycles, ridge search)   "
              f"prediction {pred_ms:8.3f} M samples/s   (RAGD closed loop {pred_numba_ms:.2f} M/s)")


def trainer_per_sample(n_epochs: int = 40):
    """Whole-trainer cost per presented sample: one point vs four points (same totals).

    The four-point set is four synthetic operating points (speed 1000-2000 rpm scaled
    traces), concatenated and split into interleaved blocks as ``crankpress train A B C D``
    does (:func:`crankpress.model.multi.interleaved_blocks`); the one-point set has the same
    number of training and validation cycles; then the four points with RAGD on the lagged
    inverse (what :class:`crankpress.model.ragd.RagdEstimator` with a prior does): the
    network's training per sample, and the prior's fit and predictions, once, in seconds.
    Returns (one_us, four_us, four_on_prior_us, prior_s).
    """
    import sys
    from pathlib import Path

    from crankpress.model.baselines import LaggedInverse
    from crankpress.model.multi import interleaved_blocks
    from crankpress.model.ragd import RagdConfig, train_narx

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from helpers.synth import synthetic_cycles

    cfg = NarxConfig(n_inputs=2, input_delay=6, output_delay=6, n_hidden=24,
                     input_names=("alpha_rad_s2", "omega_rad_s"))
    rc = RagdConfig(n_epochs=n_epochs, cycles_per_epoch=10, block_schedule="rotate")
    points = []
    for k in range(4):
        a, d = synthetic_cycles(50, seed=k)
        w = (1000.0 + 1000.0 * k / 3) * np.pi / 30
        u = np.concatenate([a, w + 0.01 * np.cumsum(a, axis=1)], axis=-1)
        points.append((u, d * (1.0 + 0.1 * k)))
    one_u, one_d = points[0]
    train_one, val = np.arange(40), np.arange(40, 50)
    four_u = np.concatenate([p[0] for p in points])
    four_d = np.concatenate([p[1] for p in points])
    order = interleaved_blocks([50 * k + np.arange(10) for k in range(4)], 10)
    val4 = np.concatenate([50 * k + np.arange(40, 42) for k in range(4)])
    sets = {"one point": (one_u[train_one], one_d[train_one], one_u[val[:8]], one_d[val[:8]]),
            "four points": (four_u[order], four_d[order], four_u[val4], four_d[val4])}
    out = {}
    for name, (ut, dt, uv, dv) in sets.items():
        train_narx(ut[:10], dt[:10], uv[:2], dv[:2], cfg, RagdConfig(n_epochs=1))  # compile
        best = np.inf
        for _ in range(2):
            t0 = time.perf_counter()
            train_narx(ut, dt, uv, dv, cfg, rc)
            best = min(best, time.perf_counter() - t0)
        out[name] = best / (n_epochs * 10 * ut.shape[1]) * 1e6
    # on the prior: what RagdEstimator(prior=LaggedInverse).fit does, its two parts timed apart
    ut, dt, uv, dv = sets["four points"]
    best, best_prior = np.inf, np.inf
    for _ in range(2):
        t0 = time.perf_counter()
        prior = LaggedInverse(omega_index=1, alpha_index=0).fit(ut, dt, uv, dv)
        base_tr, base_val = prior.predict(ut), prior.predict(uv)
        t1 = time.perf_counter()
        train_narx(ut, dt, uv, dv, cfg, rc, base_train=base_tr, base_val=base_val)
        best, best_prior = min(best, time.perf_counter() - t1), min(best_prior, t1 - t0)
    return out["one point"], out["four points"], best / (n_epochs * 10 * ut.shape[1]) * 1e6, best_prior


def inverse_model_speed():
    """Inverse model (Dunne & Bennett style baseline) and lagged inverse: fit and prediction,
    M samples per second, by name."""
    import sys
    from pathlib import Path

    from crankpress.model.baselines import InverseModel, LaggedInverse

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from helpers.synth import synthetic_cycles

    a, d = synthetic_cycles(60, seed=1)
    u = np.concatenate([a, 104.7 + 0.01 * np.cumsum(a, axis=1)], axis=-1)
    out = {}
    for name, est in (("inverse model", InverseModel(omega_index=1, alpha_index=0)),
                      ("lagged inverse", LaggedInverse(omega_index=1, alpha_index=0))):
        t0 = time.perf_counter()
        est.fit(u[:40], d[:40], u[40:50], d[40:50])
        fit_s = time.perf_counter() - t0
        est.predict(u[50:])
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            est.predict(u)
            best = min(best, time.perf_counter() - t0)
        out[name] = (50 * u.shape[1] / fit_s / 1e6, u.shape[0] * u.shape[1] / best / 1e6)
    return out


def accuracy(cycles: int = 400, seed: int = 0, n_epochs: int = 500):
    """Acceptance case: RAGD vs baselines on unseen cycles (synthesised acceleration)."""
    import sys
    from pathlib import Path

    from crankpress.model.baselines import AverageCycle, PhysicalInverse, TeacherForced
    from crankpress.model.evaluate import cycle_errors, format_table, summarise
    from crankpress.model.ragd import RagdConfig, RagdEstimator

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from helpers.synth import sim_dataset

    ds = sim_dataset(1000.0, 10.0, cycles=cycles, seed=seed)
    u, d, th0 = ds["alpha_synth_rad_s2"][..., None], ds["d_bar"], ds["theta0_deg"]
    tr, va, te = slice(0, 10), slice(200, 240), slice(250, d.shape[0])
    cfg = RagdConfig(n_epochs=n_epochs, theta0_deg=th0)
    estimators = {"RAGD": RagdEstimator(config=cfg), "teacher forced": TeacherForced(config=cfg),
                  "physical inverse": PhysicalInverse(theta0_deg=th0), "average cycle": AverageCycle()}
    t_fit = {}
    for name, est in estimators.items():
        t0 = time.perf_counter()
        est.fit(u[tr], d[tr], u[va], d[va])
        t_fit[name] = time.perf_counter() - t0
    label = {name: f"{name} (epoch {est.result.best_epoch})" if isinstance(est, RagdEstimator) else name
             for name, est in estimators.items()}
    sums = {label[k]: summarise(cycle_errors(est.predict(u[te]), d[te], th0)) for k, est in estimators.items()}
    print(f"RAGD: {n_epochs} epochs in {t_fit['RAGD']:.1f} s; test cycles {d[te].shape[0]}, "
          f"COV of Pmax {next(iter(sums.values()))['pmax_cov_pct']:.2f} %")
    print(format_table(sums, "markdown"))


if __name__ == "__main__":
    import sys

    main()
    if "--accuracy" in sys.argv:
        accuracy()
