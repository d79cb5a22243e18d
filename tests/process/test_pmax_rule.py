"""The one Pmax rule (``process.metrics.peak_bar``, the per-cycle figures' and the
evaluation's): the top sample refined by a least-squares quartic, narrowed on peaks too
sharp for its window. Against the true peak of single-zone traces with fast (diesel-like)
and slow heat release, on the processing grid (0.1 deg) and the model's (1 deg), with and
without noise, on the grid interpolated between coarser ADC samples, against the
simulator's truth, and against the plain-NumPy reference in tests/helpers/oracles_process.py."""

import numpy as np
import pytest
from helpers.oracles_process import pmax_refined
from helpers.processing import calibration, split_blocks

from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.engine import EngineGeometry
from crankpress.process.interp import lagrange4
from crankpress.process.metrics import FIGURES, grid_metrics, peak_bar
from crankpress.process.pipeline import PipelineConfig, run
from crankpress.recording import blocks as B
from crankpress.recording.info import RecordingInfo

GEOM = EngineGeometry()
FINE_DEG = 0.01


def single_zone_trace(burn_deg: float, heat_j: float, start_deg: float, gamma: float = 1.33,
                      p_ivc_bar: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Closed-cycle pressure (bar) on a 0.01-deg grid -360..360 from a Wiebe heat release:
    ``dp = ((gamma - 1) dQ - gamma p dV) / V`` from -180 deg, constant outside -180..180."""
    th = np.round(np.arange(-360.0, 360.0 + FINE_DEG / 2, FINE_DEG), 6)
    v = GEOM.cylinder_volume_m3(th)
    x = np.clip((th - start_deg) / burn_deg, 0.0, None)
    q = heat_j * (1.0 - np.exp(-6.9 * x ** 2.5))
    p = np.full(th.shape, p_ivc_bar * 1e5)
    i0, i1 = np.searchsorted(th, [-180.0, 180.0])
    for i in range(i0 + 1, i1):
        p[i] = p[i - 1] + ((gamma - 1.0) * (q[i] - q[i - 1]) - gamma * p[i - 1] * (v[i] - v[i - 1])) / v[i - 1]
    p[i1:] = p[i1 - 1]
    return th, p / 1e5


def _true_peak(th, p):
    w = (th > -90) & (th < 120)
    k = np.flatnonzero(w)[0] + int(np.argmax(p[w]))
    return p[k], th[k], float(np.max(np.diff(p[k - 500:k + 1])) / FINE_DEG)


def _sampled(th, p, step_deg):
    n = int(round(step_deg / FINE_DEG))
    return th[::n], p[::n]


#: (burn duration deg, heat J, start deg): fast and very fast diesel-like burns, slow SI-like ones
SHARP = [(10.0, 1200.0, -2.0), (8.0, 1500.0, 0.0)]
SMOOTH = [(40.0, 900.0, -4.0), (30.0, 600.0, -10.0), (50.0, 500.0, -15.0)]


@pytest.mark.parametrize("step_deg", [0.1, 1.0])
@pytest.mark.parametrize("burn", SHARP)
def test_a_sharp_diesel_like_peak_is_found_within_0p2_percent(burn, step_deg):
    th, p = single_zone_trace(*burn)
    p_true, theta_true, rise = _true_peak(th, p)
    assert rise > 7.0  # bar/deg before the peak: the diesel-like case
    ths, ps = _sampled(th, p, step_deg)
    pmax, theta = peak_bar(ths[0], step_deg, ps[None, :])
    assert abs(pmax[0] / p_true - 1.0) < 0.002
    assert abs(theta[0] - theta_true) < 0.25
    # the quartic over the full +-8 deg alone overshoots by 2-3.4 %: the narrowing is what helps
    plain, _ = pmax_refined(ths, ps, noise_allowance=np.inf)
    assert plain / p_true - 1.0 > 0.015


@pytest.mark.parametrize("burn", SMOOTH)
def test_a_smooth_peak_keeps_the_full_window_fit(burn):
    """On a smooth peak the first fit stands: the rule is the plain quartic over +-8 deg."""
    th, p = single_zone_trace(*burn)
    p_true, _, _ = _true_peak(th, p)
    ths, ps = _sampled(th, p, 0.1)
    pmax, _ = peak_bar(ths[0], 0.1, ps[None, :])
    plain, _ = pmax_refined(ths, ps, noise_allowance=np.inf)
    assert pmax[0] == pytest.approx(plain, rel=1e-12)
    assert abs(pmax[0] / p_true - 1.0) < 1e-4


@pytest.mark.parametrize("sigma_bar", [0.05, 0.2])
def test_noisy_sharp_peaks_stay_within_0p2_percent_plus_the_noise(sigma_bar):
    th, p = single_zone_trace(*SHARP[0])
    p_true, _, _ = _true_peak(th, p)
    rng = np.random.default_rng(7)
    for step in (0.1, 1.0):
        ths, ps = _sampled(th, p, step)
        rows = ps[None, :] + rng.normal(0.0, sigma_bar, (20, ps.size))
        pmax, _ = peak_bar(ths[0], step, rows)
        err = np.abs(pmax / p_true - 1.0)
        assert np.mean(err) < 0.0025, step
        assert np.max(err) < 0.002 + 3.0 * sigma_bar / p_true, step


def test_kernel_equals_the_numpy_reference_on_sharp_smooth_and_noisy_rows():
    rng = np.random.default_rng(3)
    for burn in SHARP + SMOOTH:
        th, p = single_zone_trace(*burn)
        for step in (0.1, 1.0):
            ths, ps = _sampled(th, p, step)
            rows = ps[None, :] + rng.normal(0.0, 0.1, (3, ps.size)) * np.array([[0.0], [1.0], [1.0]])
            pmax, theta = peak_bar(ths[0], step, rows)
            for r in range(3):
                ref = pmax_refined(ths, rows[r])
                assert pmax[r] == pytest.approx(ref[0], rel=1e-9, abs=1e-9)
                assert theta[r] == pytest.approx(ref[1], abs=1e-6)


def test_peak_bar_is_the_figure_of_the_per_cycle_metrics():
    th, p = single_zone_trace(*SHARP[1])
    ths, ps = _sampled(th, p, 0.1)
    fig = grid_metrics(ths[0], 0.1, ps[None, :], GEOM)[0]
    pmax, theta = peak_bar(ths[0], 0.1, ps[None, :])
    assert fig[FIGURES.index("pmax_bar")] == pmax[0]
    assert fig[FIGURES.index("theta_pmax_deg")] == theta[0]
    # on a grid between coarse samples, told their spacing, too
    grid, row = _interpolated(th, p, 0.72, 0.3, np.random.default_rng(2), 0.05)
    fig = grid_metrics(grid[0], 0.1, row[None, :], GEOM, sample_step_deg=0.72)[0]
    pmax, theta = peak_bar(grid[0], 0.1, row[None, :], sample_step_deg=0.72)
    assert (fig[FIGURES.index("pmax_bar")], fig[FIGURES.index("theta_pmax_deg")]) == (pmax[0], theta[0])


def test_rows_of_any_leading_shape_and_a_nan_sample():
    th, p = single_zone_trace(*SMOOTH[0])
    ths, ps = _sampled(th, p, 1.0)
    rows = np.broadcast_to(ps, (2, 3, ps.size)).copy()
    pmax, theta = peak_bar(ths[0], 1.0, rows)
    assert pmax.shape == theta.shape == (2, 3)
    assert np.all(pmax == pmax[0, 0])
    first = int(np.searchsorted(ths, -90.0))
    rows[0, 0, first] = np.nan  # a NaN where the search starts never becomes the maximum
    pmax2, _ = peak_bar(ths[0], 1.0, rows)
    assert pmax2[0, 0] == pytest.approx(pmax[0, 1], rel=1e-12)


def diesel_like_bar(theta_deg: np.ndarray, width_deg: float = 0.8) -> np.ndarray:
    """An analytic diesel-like trace (bar): polytropic compression to ~45 bar at TDC and a
    combustion rise of ~25 bar centred 1.5 deg after it (a logistic of ``width_deg``), the
    burnt gas expanding after; about 45 to 67 bar over 0-3 deg, as the real export that
    showed the overshoot."""
    vc = GEOM.cylinder_volume_m3(np.array([0.0]))[0]
    ratio = vc / GEOM.cylinder_volume_m3(theta_deg)
    rise = 1.0 / (1.0 + np.exp(-np.clip((theta_deg - 1.5) / width_deg, -50.0, 50.0)))
    return 45.0 * ratio ** 1.33 + 27.5 * rise * ratio ** 1.2


def _diesel_truth(width_deg: float = 0.8) -> tuple[float, float]:
    th = np.arange(-10.0, 20.0, 1e-4)
    p = diesel_like_bar(th, width_deg)
    k = int(np.argmax(p))
    return float(p[k]), float(np.max(np.diff(p)) / 1e-4)


@pytest.mark.parametrize("step_deg", [0.1, 0.5, 1.0])
def test_diesel_like_trace_every_sampling_phase_within_0p2_percent(step_deg):
    """The acceptance case: the refined Pmax within 0.2 % of the true peak at every phase of the
    sampling grid, noiseless and with 0.05 bar of noise (0.07 % of the peak); never above the
    highest sample by more than the samples and 3 noise sigmas allow."""
    p_true, rise = _diesel_truth()
    assert 7.0 < rise < 9.0  # bar/deg: the diesel-like case
    rng = np.random.default_rng(11)
    for phase in np.linspace(0.0, 0.95, 20):
        th = np.arange(-360.0, 360.0 + step_deg / 2, step_deg) + phase * step_deg
        clean = diesel_like_bar(th)
        for sigma_bar in (0.0, 0.05):
            rows = clean[None, :] + rng.normal(0.0, sigma_bar, (5 if sigma_bar else 1, th.size))
            pmax, _ = peak_bar(th[0], step_deg, rows)
            assert np.max(np.abs(pmax / p_true - 1.0)) < 0.002, (phase, sigma_bar)
            top = np.max(rows[:, (th > -90) & (th < 120)], axis=1)
            assert np.all(pmax - top < 0.01 * p_true * step_deg + 3.0 * sigma_bar), (phase, sigma_bar)
            for r in range(rows.shape[0]):
                assert pmax[r] == pytest.approx(pmax_refined(th, rows[r])[0], rel=1e-9)


def test_diesel_like_trace_the_old_full_window_rule_overshoots_and_heavy_noise_stays_bounded():
    """The quartic over +-8 deg alone is 0.7 % and more above the peak; with 0.2 bar of noise
    (0.28 % of the peak per sample) the mean error stays within 0.2 % (measured +0.16 % at
    0.1 deg, where a misfit below the noise cannot be told from it), the mean |error| below one
    sample's noise, and no value further than 0.2 % plus 3 sigma."""
    p_true, _ = _diesel_truth()
    rng = np.random.default_rng(5)
    for step in (0.1, 0.5, 1.0):
        th = np.arange(-360.0, 360.0 + step / 2, step) + 0.37 * step
        clean = diesel_like_bar(th)
        assert pmax_refined(th, clean, noise_allowance=np.inf)[0] / p_true - 1.0 > 0.007, step
        rows = clean[None, :] + rng.normal(0.0, 0.2, (40, th.size))
        err = peak_bar(th[0], step, rows)[0] / p_true - 1.0
        assert abs(np.mean(err)) < 0.002 and np.mean(np.abs(err)) < 0.2 / p_true, step
        assert np.max(np.abs(err)) < 0.002 + 3 * 0.2 / p_true, step


def test_a_sharper_peak_at_0p1_and_0p5_deg():
    """A rise twice as steep (~14 bar/deg; a case not looked at while choosing the rule's
    constants) on the fine grids."""
    p_true, rise = _diesel_truth(0.4)
    assert rise > 13.0
    for step in (0.1, 0.5):
        for phase in (0.0, 0.3, 0.6, 0.9):
            th = np.arange(-360.0, 360.0 + step / 2, step) + phase * step
            pmax, _ = peak_bar(th[0], step, diesel_like_bar(th, 0.4)[None, :])
            assert abs(pmax[0] / p_true - 1.0) < 0.002, (step, phase)


# ---- a grid interpolated between coarser ADC samples ---------------------------------------------
def _interpolated(th, p, sample_deg, phase, rng, sigma_bar, grid_deg=0.1):
    """``p`` sampled every ``sample_deg`` (phase in samples) with white noise, then put on the
    ``grid_deg`` grid -360..360 by the pressure stage's 4-point cubic: between the samples the
    grid carries no new noise."""
    th_s = np.arange(-365.0, 365.0, sample_deg) + phase * sample_deg
    raw = np.interp(th_s, th, p) + rng.normal(0.0, sigma_bar, th_s.size)
    grid = np.round(np.arange(-360.0, 360.0 + grid_deg / 2, grid_deg), 6)
    return grid, lagrange4(th_s, raw, grid)


@pytest.mark.parametrize("sample_deg", [0.156, 0.48, 0.72])
def test_a_grid_between_coarse_samples_is_refined_as_well_as_the_full_window_fit(sample_deg):
    """The noise is what the fit leaves on the rest of the search window, counted on the samples
    (0.02 bar per sample). Where the +-8 deg quartic describes the peak (the slowest burn) it
    stands in every row; where it misses the peak's shape by more than the noise (it is 0.08 deg
    late on the 30-deg burn) the narrower window may win; on no peak is the rule's angle worse
    than the full window's, and Pmax stays within 0.2 % of the true peak."""
    rng = np.random.default_rng(17)
    for burn in SMOOTH:
        th, p = single_zone_trace(*burn)
        p_true, theta_true, _ = _true_peak(th, p)
        rows, grid = [], None
        for phase in np.linspace(0.0, 0.95, 12):
            grid, row = _interpolated(th, p, sample_deg, phase, rng, 0.02)
            rows.append(row)
        rows = np.array(rows)
        pmax, theta = peak_bar(grid[0], 0.1, rows, sample_step_deg=sample_deg)
        plain = np.array([pmax_refined(grid, r, noise_allowance=np.inf) for r in rows])
        if burn == SMOOTH[2]:
            np.testing.assert_allclose(pmax, plain[:, 0], rtol=1e-12)
        assert np.mean(np.abs(theta - theta_true)) <= np.mean(np.abs(plain[:, 1] - theta_true)) + 0.005, burn
        assert np.max(np.abs(pmax / p_true - 1.0)) < 0.002, burn
        for r in range(0, rows.shape[0], 3):  # the NumPy reference, told the same spacing
            ref = pmax_refined(grid, rows[r], sample_step_deg=sample_deg)
            assert pmax[r] == pytest.approx(ref[0], rel=1e-9) and theta[r] == pytest.approx(ref[1], abs=1e-6)


@pytest.mark.parametrize("sample_deg", [0.48, 1.0])
def test_a_sharp_peak_between_coarse_samples_is_still_narrowed(sample_deg):
    """The diesel-like peak sampled every 0.48 / 1 deg and interpolated onto 0.1 deg: the full
    window overshoots by more than 1 %, the rule stays within 0.2 % of the true peak (noiseless
    and with 0.05 bar per sample)."""
    p_true, _ = _diesel_truth()
    th = np.arange(-370.0, 370.0, 1e-3)
    p = diesel_like_bar(th)
    rng = np.random.default_rng(23)
    for phase in np.linspace(0.0, 0.9, 10):
        for sigma_bar in (0.0, 0.05):
            grid, row = _interpolated(th, p, sample_deg, phase, rng, sigma_bar)
            pmax, _ = peak_bar(grid[0], 0.1, row[None, :], sample_step_deg=sample_deg)
            assert abs(pmax[0] / p_true - 1.0) < 0.002, (phase, sigma_bar)
            assert pmax_refined(grid, row, noise_allowance=np.inf)[0] / p_true - 1.0 > 0.01


def test_sample_step_deg_must_be_positive():
    th, p = single_zone_trace(*SMOOTH[0])
    ths, ps = _sampled(th, p, 1.0)
    with pytest.raises(ValueError, match="sample_step_deg must be > 0"):
        peak_bar(ths[0], 1.0, ps[None, :], sample_step_deg=0.0)


#: A six-cylinder engine (firing order 1-5-3-6-2-4) for the simulated recordings.
SIX = {"n_cylinders": 6, "firing_tdc_deg": (0.0, 480.0, 240.0, 600.0, 120.0, 360.0)}


@pytest.mark.parametrize("engine, rate_hz, rpm, cycles", [("six", 25e3, 3000.0, 30), ("default", 50e3, 4000.0, 32)])
def test_simulated_recordings_with_coarse_adc_samples_against_the_truth(engine, rate_hz, rpm, cycles):
    """ADC samples 0.72 and 0.48 deg apart (25 kHz at 3000 rpm, six cylinders; 50 kHz at
    4000 rpm, the default engine), the fine grid 0.1 deg: through the chain, Pmax and its angle
    against the simulator's truth. The rule keeps the full window as on fine samples (before the
    noise was counted on the samples, 33 % and 16 % of the cycles fell to a narrow window or the
    vertex: mean |angle error| 0.14 and 0.05 deg, up to 1.1 deg)."""
    cfg = SimConfig()
    if engine == "six":
        cfg = cfg.replace(engine=SIX, adc={"channels": tuple(f"p_cyl{i}" for i in range(1, 7)) + ("p_man",),
                                           "sample_rate_hz": rate_hz})
    else:
        cfg = cfg.replace(adc={"sample_rate_hz": rate_hz})
    tb = SimTestBed(config=cfg, speed_rpm=rpm, load_nm=20.0, cycles=cycles, seed=1)
    blocks = list(tb.blocks())
    pc = PipelineConfig.for_recording(RecordingInfo.from_metadata(tb.metadata()), kind="encoder",
                                      calibration=calibration())
    ms = [b for b in run(blocks, pc) if isinstance(b, B.CycleMetrics)]
    truth = {(b.cycle, b.cylinder): b for b in blocks if isinstance(b, B.TruthCycle)}
    assert len(ms) >= 25 * cfg.engine.n_cylinders
    d_theta = np.array([m.theta_pmax_deg - truth[(m.cycle, m.cylinder)].theta_pmax_deg for m in ms])
    d_p = np.array([m.pmax_bar / truth[(m.cycle, m.cylinder)].pmax_bar - 1.0 for m in ms])
    assert abs(np.mean(d_theta)) < 0.05 and np.mean(np.abs(d_theta)) < 0.05 and np.max(np.abs(d_theta)) < 0.2
    assert abs(np.mean(d_p)) < 0.0005 and np.max(np.abs(d_p)) < 0.003
    if engine == "six":  # the samples' spacing comes from each cylinder's own cycles: the same in any blocks
        again = [b for b in run(split_blocks(blocks, 3), pc) if isinstance(b, B.CycleMetrics)]
        key = lambda m: (m.cycle, m.cylinder)  # noqa: E731
        assert [(key(m), m.pmax_bar, m.theta_pmax_deg) for m in sorted(again, key=key)] == \
            [(key(m), m.pmax_bar, m.theta_pmax_deg) for m in sorted(ms, key=key)]


@pytest.mark.parametrize("step_deg", [6.0, 10.0])
@pytest.mark.parametrize("burn", SMOOTH)
def test_a_grid_coarser_than_half_the_fit_window_takes_the_parabola(burn, step_deg):
    """On a 6 or 10 deg grid (a tooth wheel's kinematics processed with --step 6, which the model's
    evaluation scores) the +-8 deg window holds three samples, too few for the quartic: the
    rule takes the 3-point parabola's vertex (it divided by zero before), within 3 % of the
    true peak on these smooth peaks and at most one step from its angle."""
    th, p = single_zone_trace(*burn)
    p_true, theta_true, _ = _true_peak(th, p)
    ths, ps = _sampled(th, p, step_deg)
    pmax, theta = peak_bar(ths[0], step_deg, ps[None, :])
    assert abs(pmax[0] / p_true - 1.0) < 0.03
    assert abs(theta[0] - theta_true) < step_deg
    assert pmax[0] >= ps[(ths > -90) & (ths < 120)].max()  # at or above the top sample


def test_a_peak_at_the_row_end_on_a_coarse_grid():
    """The highest sample at the end of the search window and the row (a reconstruction rising to
    its last sample), on a 5 deg grid: no fit over the one-sided three samples, the sample itself."""
    th = np.arange(-180.0, 1.0, 5.0)
    p = 1.0 + 0.01 * (th + 180.0)
    pmax, theta = peak_bar(th[0], 5.0, p[None, :])
    assert pmax[0] == pytest.approx(p[-1]) and theta[0] == pytest.approx(0.0)
