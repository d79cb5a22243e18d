"""The one Pmax rule (``process.metrics.peak_bar``, the per-cycle figures' and the
evaluation's): the top sample refined by a least-squares quartic, narrowed on peaks too
sharp for its window. Against the true peak of single-zone traces with fast (diesel-like)
and slow heat release, on the processing grid (0.1 deg) and the model's (1 deg), with and
without noise, and against the plain-NumPy reference in tests/helpers/oracles_process.py."""

import numpy as np
import pytest
from helpers.oracles_process import pmax_refined

from crankpress.engine import EngineGeometry
from crankpress.process.metrics import FIGURES, grid_metrics, peak_bar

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
