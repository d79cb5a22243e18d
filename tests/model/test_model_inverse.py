"""The inverse-model baseline (Dunne & Bennett style) and the IMEP / MFB50 errors of a
reconstruction: exact recovery, least squares against scipy, NumPy references of the
combustion figures, and a simulated recording of a non-default engine."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from helpers.oracles_process import apparent_heat_release_j, imep_bar, mfb_angles_deg
from helpers.synth import synthetic_cycles

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.conventions import CYCLE_START_DEG, FIRING_TDC_DEG
from crankpress.engine import EngineGeometry
from crankpress.model.baselines import AverageCycle, InverseModel, chebyshev_columns
from crankpress.model.evaluate import combustion_figures, cycle_errors, split_cylinders, summarise
from crankpress.model.workflow import cycle_theta0_deg
from crankpress.process.dataset import load_cycles
from crankpress.process.metrics import grid_metrics
from crankpress.process.offline import process_recording

SPC = 720
#: A 999 cc three-cylinder of other geometry, inertia and encoder than the simulator's default,
#: with wrapping counters, pressure noise and drift.
SIM = SimConfig().replace(engine={"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5},
                          crank_train={"j0_kg_m2": 0.09}, encoder={"index_angle_deg": 0.8},
                          counters={"start_ticks": 2**32 - 3_000_000},
                          pressure_sensor={"drift_sigma_bar_per_s": 0.1, "noise_bar": 0.03},
                          adc={"sample_rate_hz": 20_000.0})


def kinematics(n, seed=0):
    """Speed and acceleration inputs (alpha, omega) of ``n`` cycles with cycle-to-cycle spread."""
    rng = np.random.default_rng(seed)
    th = np.arange(SPC)
    omega = 120.0 + rng.uniform(-4, 4, (n, 1)) + 2.0 * np.sin(np.deg2rad(3 * th))[None] + rng.uniform(-1, 1, (n, SPC))
    alpha = 400.0 * np.sin(np.deg2rad(3 * th))[None] * rng.uniform(0.8, 1.2, (n, 1)) + rng.uniform(-30, 30, (n, SPC))
    return np.stack([alpha, omega], axis=-1)


# ---- the basis and the least squares -----------------------------------------------------

def test_chebyshev_columns_are_numpys_chebyshev_polynomials():
    x = np.linspace(-1.3, 1.3, 41)
    ref = np.polynomial.chebyshev.chebvander(x, 5)[:, 1:]
    np.testing.assert_allclose(np.stack(chebyshev_columns(x, 5), axis=1), ref, rtol=0, atol=1e-12)


def test_recovers_an_exactly_representable_relation():
    """p = a(theta) + b(theta) omega + c(theta) alpha^2 + e(theta) jerk with arbitrary angle
    functions: in the model's span (1 deg windows, order 2); recovered to 1e-9 on unseen cycles."""
    u = kinematics(40, seed=1)
    probe = InverseModel()
    v = probe._record_variables(u).reshape(40, SPC, 3)  # omega, alpha, jerk (angle-domain difference)
    jerk = np.diff(u[..., 0].ravel(), prepend=u[0, 0, 0]).reshape(40, SPC) / np.deg2rad(1.0)
    assert np.array_equal(v[..., 2], jerk) and np.array_equal(v[..., 0], u[..., 1])
    a, b, c, e = np.random.default_rng(2).standard_normal((4, SPC))
    d = 20.0 + 5.0 * a + b * (v[..., 0] - 120.0) + c * (v[..., 1] / 400.0) ** 2 + e * v[..., 2] / 3e4
    m = InverseModel(clip=10.0).fit(u[:30], d[:30], u[30:34], d[30:34])
    assert m.window_deg == 1.0 and m.order >= 2
    assert np.abs(m.predict(u) - d).max() < 1e-9
    # an angle dependence quadratic within each 6 deg window: the 6 deg windows represent it too
    quad = 0.1 * (np.arange(SPC) % 6 - 2.5) ** 2 + np.repeat(np.random.default_rng(3).standard_normal(SPC // 6), 6)
    d6 = 20.0 + quad + 2.0 * (v[..., 0] - 120.0) - 0.5 * (v[..., 1] / 400.0)
    m6 = InverseModel(orders=(1,), window_degs=(6.0,), ridges=(0.0,), clip=10.0).fit(u[:30], d6[:30], u[30:34],
                                                                                  d6[30:34])
    assert np.abs(m6.predict(u) - d6).max() < 1e-9


@pytest.mark.parametrize("ridge", [0.0, 1e-4])
def test_least_squares_equals_scipys(ridge):
    """One window's coefficients against scipy.linalg.lstsq of the same design matrix
    (ridge: augmented with ``sqrt(lam) I``, ``lam = ridge * max singular value^2``)."""
    u = kinematics(6, seed=3)
    d = np.random.default_rng(4).uniform(1, 40, (6, SPC))
    m = InverseModel(step_deg=1.0)
    v = m._record_variables(u)
    order, n_w = 3, 6
    centre, half, uty, s, Vt = m._solve(v, d, order, n_w)
    coef = m._coefficients(uty, s, Vt, ridge)
    idx = np.tile(np.arange(SPC), 6)
    X = np.stack(m._features(v, idx, order, n_w, centre, half), axis=1)
    for w in (0, 17, 119):
        rows = (idx // n_w) == w
        A, y = X[rows], d.ravel()[rows]
        if ridge:
            lam = ridge * np.linalg.svd(A, compute_uv=False)[0] ** 2
            A = np.vstack([A, np.sqrt(lam) * np.eye(A.shape[1])])
            y = np.concatenate([y, np.zeros(X.shape[1])])
        ref = scipy.linalg.lstsq(A, y)[0]
        np.testing.assert_allclose(coef[w], ref, rtol=1e-8, atol=1e-8 * np.abs(ref).max())


def test_without_validation_cycles_and_without_an_input():
    u = kinematics(12, seed=5)
    d = 5.0 + 0.1 * (u[..., 1] - 120.0) + 0.02 * (u[..., 1] - 120.0) ** 2
    m = InverseModel(alpha_index=None, omega_index=1, clip=10.0).fit(u[:10], d[:10])  # speed only
    assert m.centre.shape[1] == 3  # omega, alpha from omega, jerk
    assert m.order >= 2 and np.abs(m.predict(u) - d).max() < 1e-9
    with pytest.raises(ValueError, match="speed .* or an acceleration"):
        InverseModel(alpha_index=None, omega_index=None)
    with pytest.raises(ValueError, match="not trained"):
        InverseModel().predict(u)
    with pytest.raises(ValueError, match="720 samples \\(1 deg\\); these have 360 \\(2 deg"):
        m.predict(u[:, :360])


# ---- IMEP and MFB50 on synthetic traces ----------------------------------------------------

def reference_figures(p_window, p_cyl, geometry, theta0_deg, firing_tdc_deg, window_deg):
    """NumPy reference of combustion_figures: per cylinder cycle, local -360..360 deg built by
    np.roll of the row, the window pasted in, IMEP by imep_bar and MFB50 by the heat release."""
    n, _, n_cyl = p_cyl.shape
    local = np.arange(-360.0, 361.0)
    half = int(window_deg / 2)
    imep, mfb = np.full((n, n_cyl), np.nan), np.full((n, n_cyl), np.nan)
    for c, tdc in enumerate(firing_tdc_deg):
        i0 = int(round(tdc - theta0_deg))
        for k in range(n):
            row = np.roll(p_cyl[k, :, c], 360 - i0)  # local -360 at index 0
            cyc = np.append(row, row[0])
            cyc[360 - half:360 + half] = p_window[k, c]
            imep[k, c] = imep_bar(local, cyc, geometry)
            sel = (local >= -60) & (local <= 110)
            mfb[k, c] = mfb_angles_deg(local[sel], apparent_heat_release_j(local[sel], cyc[sel], geometry))[1]
    return imep, mfb


def test_imep_and_mfb50_against_a_numpy_reference():
    geo = EngineGeometry()
    u, d = synthetic_cycles(5, seed=7)
    # per-cylinder traces: the merged window of each cylinder, a low pumping pressure elsewhere
    th = CYCLE_START_DEG + np.arange(SPC)
    windows, _ = split_cylinders(d, CYCLE_START_DEG, 1.0, FIRING_TDC_DEG, 240.0)
    p_cyl = np.empty((5, SPC, 3))
    for c, tdc in enumerate(FIRING_TDC_DEG):
        local = np.mod(th - tdc + 360.0, 720.0) - 360.0
        p_cyl[:, :, c] = 1.0 + 0.05 * np.cos(np.deg2rad(local))[None]
        inside = np.abs(local) < 120
        p_cyl[:, inside, c] = d[:, inside]
    imep, mfb = combustion_figures(windows, p_cyl, geo)
    ref_imep, ref_mfb = reference_figures(windows, p_cyl, geo, CYCLE_START_DEG, FIRING_TDC_DEG, 240.0)
    np.testing.assert_allclose(imep, ref_imep, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(mfb, ref_mfb, rtol=0, atol=1e-9)
    assert np.all(imep > 1.0) and np.all((mfb > 0) & (mfb < 40))
    # the errors: a scaled reconstruction scales the window's sum p dV; identical traces give zero
    e = cycle_errors(d * 1.03, d, geometry=geo, p_cyl_meas_bar=p_cyl)
    ref_scaled, _ = reference_figures(windows * 1.03, p_cyl, geo, CYCLE_START_DEG, FIRING_TDC_DEG, 240.0)
    np.testing.assert_allclose(e.imep_err_bar, ref_scaled - ref_imep, rtol=1e-10, atol=1e-12)
    zero = summarise(cycle_errors(d, d, geometry=geo, p_cyl_meas_bar=p_cyl))
    assert zero["imep_err_bar"]["mean_abs"] == 0.0 and zero["mfb50_err_deg"]["mean_abs"] == 0.0
    # without the geometry the figures are absent (NaN), not made up
    assert np.isnan(summarise(cycle_errors(d * 1.03, d))["imep_err_pct"]["mean_abs"])


def test_grid_metrics_refuses_a_grid_short_of_a_cycle():
    with pytest.raises(ValueError, match="-360 .. 360"):
        grid_metrics(-120.0, 1.0, np.ones((2, 240)), EngineGeometry())


# ---- a simulated recording of another engine -----------------------------------------------

@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("inverse")
    record(SimTestBed(config=SIM, speed_rpm=1300, load_nm=15, cycles=42, seed=5), d / "raw.mcap", progress=False)
    process_recording(d / "raw.mcap", d / "p.mcap", progress=False)
    return load_cycles(d / "p.mcap")


def _errors(cs, p, index):
    return cycle_errors(p[index], cs.merged_bar[index], theta0_deg=cycle_theta0_deg(cs), step_deg=cs.step_deg,
                        firing_tdc_deg=cs.firing_tdc_deg, window_deg=cs.owner_window_deg,
                        geometry=cs.engine.corrected_geometry(), p_cyl_meas_bar=cs.pressure_bar[index])


def test_inverse_model_beats_the_average_cycle_on_unseen_cycles(recording):
    """Measured (1300 rpm 15 Nm, 999 cc engine, 9 unseen cycles x 3 cylinders), mean |error| of Pmax /
    its angle / MSE / IMEP / MFB50: inverse model 0.57 % / 0.30 deg / 0.01 bar^2 / 0.72 % / 0.23 deg,
    average cycle 5.75 % / 1.15 deg / 0.50 bar^2 / 1.74 % / 1.95 deg."""
    cs = recording
    assert len(cs) >= 36 and cs.engine.geometry.bore_m == 0.0719
    u = np.stack([cs.alpha_rad_s2, cs.omega_rad_s], axis=-1)
    tr, va, te = np.arange(20), np.arange(20, 28), np.arange(30, len(cs))
    inv = InverseModel(step_deg=cs.step_deg).fit(u[tr], cs.merged_bar[tr], u[va], cs.merged_bar[va])
    avg = AverageCycle().fit(u[tr], cs.merged_bar[tr])
    si, sa = (summarise(_errors(cs, est.predict(u), te)) for est in (inv, avg))
    for key in ("pmax_err_pct", "theta_err_deg", "mse_bar2", "imep_err_pct", "mfb50_err_deg"):
        assert si[key]["mean_abs"] < sa[key]["mean_abs"], key
    assert si["pmax_err_pct"]["mean_abs"] < 0.5 * sa["pmax_err_pct"]["mean_abs"]
    assert si["pmax_corr"] > 0.9


def test_imep_and_mfb50_of_the_measured_trace_match_the_processing(recording):
    """On the 1 deg grid, the measured cycles' figures are the processing's (fine grid) ones
    to within the grid's resolution; a reconstruction equal to the measurement has zero error."""
    cs = recording
    idx = np.arange(len(cs))
    e = _errors(cs, cs.merged_bar, idx)
    assert np.array_equal(e.imep_err_bar, np.zeros_like(e.imep_err_bar))
    assert np.array_equal(e.mfb50_err_deg, np.zeros_like(e.mfb50_err_deg))
    imep_proc, mfb_proc = cs.metrics["imep_net_bar"], cs.metrics["mfb50_deg"]
    ok = np.isfinite(imep_proc)
    assert ok.sum() > 0.9 * ok.size
    assert np.abs(e.imep_meas_bar[ok] - imep_proc[ok]).max() < 0.01 * np.abs(imep_proc[ok]).mean()
    assert np.abs(e.mfb50_meas_deg[ok] - mfb_proc[ok]).max() < 0.7


def test_cycles_of_another_grid_step_are_refused_naming_both_steps():
    """Cycles of 120 samples (a recording processed with --step 6) given to the inverse model and
    the average cycle fitted on 720 (1 deg): both say both steps and the --step to process with
    (the inverse model said neither the step nor what to do)."""
    u = kinematics(40, seed=1)
    d = 20.0 + u[..., 0] / 400.0
    u6 = u[:, ::6]
    for est in (InverseModel(clip=10.0).fit(u[:30], d[:30], u[30:34], d[30:34]), AverageCycle().fit(u[:30], d[:30])):
        with pytest.raises(ValueError) as err:
            est.predict(u6)
        text = str(err.value)
        assert "fitted on cycles of 720 samples (1 deg); these have 120 (6 deg, another angle grid step)" in text
        assert "`crankpress process --step 1`" in text
