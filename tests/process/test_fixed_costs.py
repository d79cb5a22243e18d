"""What makes a short recording cheap to process in a warm process gives the same results as before:
the TDC check's bounded minimum is scipy's to the bit (its polytropic kernel the NumPy reference's), its
folded median cycle is ``np.median``'s, and a recording processed twice in one process (the kernels, the
reader's kept chunk warm) gives the same bytes."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli.study import sim_config
from crankpress.engine import EngineGeometry
from crankpress.process.offline import process_file
from crankpress.process.tdc import (
    POLYTROPIC_N_BOUNDS,
    _binned_median,
    _polytropic_fit,
    _polytropic_rss_grid,
    bounded_minimum,
    pressure_asymmetry,
)


def _compression(n: float, noise_bar: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Volumes and pressures of a polytropic compression from 100 to 10 deg before TDC, with noise."""
    geom = EngineGeometry()
    v = geom.cylinder_volume_m3(np.arange(-100.0, -10.0, 0.5))
    p = 1.0 * (v.max() / v) ** n + 0.3 + np.random.default_rng(seed).normal(0.0, noise_bar, v.size)
    return v, p


def _rss(v: np.ndarray, p: np.ndarray):
    lv, pc = np.log(v / v.max()), p - p.mean()

    def rss(n: float) -> float:
        xc = np.exp(-n * lv) - np.exp(-n * lv).mean()
        return float(((pc - (xc @ pc) / (xc @ xc) * xc) ** 2).sum())

    return rss


@pytest.mark.parametrize(("func", "lo", "hi", "xatol"), [
    (_rss(*_compression(1.32, 0.02, 0)), *POLYTROPIC_N_BOUNDS, 1e-4),
    (_rss(*_compression(1.12, 0.2, 1)), *POLYTROPIC_N_BOUNDS, 1e-4),
    (_rss(*_compression(1.58, 0.0, 2)), *POLYTROPIC_N_BOUNDS, 1e-5),
    (lambda x: (x - 0.3) ** 2 + np.sin(7.0 * x) * 0.1, -2.0, 3.0, 1e-3),
    (lambda x: x, 0.0, 1.0, 1e-4),  # the minimum at the lower bound
    (lambda x: -x, np.float64(-1.5), np.float64(-0.5), 1e-3),  # at the upper bound, bounds as numpy scalars
    (lambda x: 1.0, 0.0, 1.0, 1e-4),  # flat
    (lambda x: abs(x - 0.123456), 0.0, 1.0, 1e-8),  # a kink
])
def test_bounded_minimum_is_scipys_to_the_bit(func, lo, hi, xatol):
    ours = bounded_minimum(func, lo, hi, xatol=xatol)
    theirs = minimize_scalar(func, bounds=(lo, hi), method="bounded", options={"xatol": xatol})
    assert ours == (float(theirs.fun), float(theirs.x))


def test_bounded_minimum_stops_at_max_calls():
    calls = []

    def f(x: float) -> float:
        calls.append(x)
        return (x - 0.5) ** 2

    bounded_minimum(f, 0.0, 1.0, xatol=1e-12, max_calls=5)
    assert len(calls) == 5


def test_polytropic_fit_finds_the_exponent():
    rss, n = _polytropic_fit(*_compression(1.32, 0.0, 0))
    assert n == pytest.approx(1.32, abs=2e-4)
    assert rss < 1e-6


def _polytropic_fit_numpy(v: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """The plain-NumPy reference of the kernel of _polytropic_fit: the closed-form residual at each n,
    minimised by bounded_minimum (scipy's search to the bit)."""
    return bounded_minimum(_rss(v, p), *POLYTROPIC_N_BOUNDS, xatol=1e-4)


@pytest.mark.parametrize(("n", "noise_bar", "seed"), [(1.32, 0.02, 0), (1.12, 0.2, 1), (1.58, 0.0, 2),
                                                      (1.05, 0.05, 3), (1.6, 0.5, 4)])
def test_polytropic_fit_kernel_is_the_numpy_reference(n, noise_bar, seed):
    """The numba kernel's residual and exponent are the NumPy reference's to rounding (the same search,
    step for step; only the order of the sums differs), exponents at the bounds included."""
    v, p = _compression(n, noise_bar, seed)
    rss, n_fit = _polytropic_fit(v, p)
    want_rss, want_n = _polytropic_fit_numpy(v, p)
    assert rss == pytest.approx(want_rss, rel=1e-9, abs=1e-12)
    assert n_fit == pytest.approx(want_n, abs=1e-9)


@pytest.mark.parametrize(("geom", "start_deg", "step_deg", "n", "noise_bar"), [
    (EngineGeometry(), -100.0, 0.2, 1.32, 0.02),
    (EngineGeometry(bore_m=0.082, stroke_m=0.0755, conrod_m=0.144, compression_ratio=11.5, n_cylinders=4,
                    firing_tdc_deg=(0.0, 540.0, 180.0, 360.0)), -97.3, 0.5, 1.25, 0.1),
    (EngineGeometry(bore_m=0.0719, stroke_m=0.082, conrod_m=0.1375, compression_ratio=10.5), -100.0, 1.0, 1.45, 0.0),
])
def test_polytropic_rss_grid_is_polytropic_fit_of_every_row(geom, start_deg, step_deg, n, noise_bar):
    """The residual of every trial TDC of a grid, all at once, is _polytropic_fit's of that row alone, to the
    bit (the TDC check's and `crankpress tdc --fired`'s grid searches), and the NumPy reference's to rounding,
    also for a row of constant volume (no exponent to fit: the residual is the centred pressure's)."""
    x = np.arange(start_deg, -12.0, step_deg)
    p = 1.0 * (geom.cylinder_volume_m3(x).max() / geom.cylinder_volume_m3(x)) ** n + 0.3
    p = p + np.random.default_rng(7).normal(0.0, noise_bar, x.size)
    grid = np.arange(-25.0, 15.0 + 1e-9, 1.0) + 0.37
    v = geom.cylinder_volume_m3(x[None, :] - grid[:, None])
    v = np.vstack([v, np.full(x.size, 4e-4)])
    got = _polytropic_rss_grid(v, p)
    assert got == [_polytropic_fit(row.copy(), p)[0] for row in v]
    assert got[:-1] == pytest.approx([_polytropic_fit_numpy(row, p)[0] for row in v[:-1]], rel=1e-9)
    pc = p - p.mean()
    assert got[-1] == pytest.approx(float(pc @ pc), rel=1e-12) and got[-2] < got[-1]


def _asymmetry_one_axis_at_a_time(x_deg, p_bar):
    """pressure_asymmetry's search written axis by axis (the plain reference of the all-axes-at-once one)."""
    step = float(x_deg[1] - x_deg[0])
    i_pk = int(np.argmax(p_bar))
    m, s = int(round(90.0 / step)), int(round(15.0 / step))
    u = np.arange(1, m + 1)
    best, axis = np.inf, np.nan
    for j in range(i_pk - s, i_pk + s + 1):
        for half in (0, 1):
            r = p_bar[j + u] - p_bar[j + half - u]
            v = float(np.mean(r * r))
            if v < best:
                best, axis = v, float(x_deg[j]) + 0.5 * step * half
    return np.sqrt(best) / float(p_bar[i_pk] - p_bar[i_pk - s - m:i_pk + s + m + 1].min()), axis


@pytest.mark.parametrize(("step_deg", "noise_bar", "tie"), [(1.0, 0.0, False), (1.0, 0.3, False), (0.5, 0.01, False),
                                                            (0.2, 0.0, True), (1.0, 0.0, True)])
def test_pressure_asymmetry_is_the_axis_by_axis_search(step_deg, noise_bar, tie):
    """The asymmetry and axis of all axes at once are the axis-by-axis search's to the bit: fired and noisy
    traces, and rounded ones whose residuals tie (the first smallest axis wins)."""
    x = np.arange(-180.0, 180.0 + step_deg / 2, step_deg) + 0.3
    p = 1.0 + 30.0 * np.exp(-((x - 4.0) / 40.0) ** 2) * (1.0 + 0.08 * (x > 4.0))
    p = p + np.random.default_rng(3).normal(0.0, noise_bar, x.size)
    p = np.round(p) if tie else p
    assert pressure_asymmetry(x, p) == _asymmetry_one_axis_at_a_time(x, p)


def test_binned_median_is_np_median_of_every_bin():
    rng = np.random.default_rng(5)
    bins = rng.integers(0, 40, 300)
    bins = bins[bins != 17]  # an empty bin
    values = np.round(rng.normal(10.0, 3.0, bins.size), 1)  # ties within bins
    got = _binned_median(bins, values, 41)  # bin 40 is empty too
    want = np.array([np.median(values[bins == j]) if (bins == j).any() else np.nan for j in range(41)])
    np.testing.assert_array_equal(got, want)
    assert np.isnan(got[17]) and np.isnan(got[40])
    counts = np.bincount(bins, minlength=41)
    assert (counts[counts > 0] % 2 == 0).any() and (counts % 2 == 1).any()  # both the even and the odd rule ran


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    """A 0.3 s recording of a three-cylinder and a 1.2 s one of the default engine, each with its calibration."""
    from crankpress.process.calibration import calibrate_from_blocks
    from crankpress.recording.blocks import CounterBlock

    d = tmp_path_factory.mktemp("fixed_costs")
    for name, cfg in (("short", sim_config("b")), ("long", sim_config("default"))):  # each engine's own encoder
        coast = [b for b in SimTestBed(cfg, mode="coast_down").blocks() if isinstance(b, CounterBlock)]
        calibrate_from_blocks(coast).save(d / f"{name}_enc.json")
    record(SimTestBed(sim_config("b"), speed_rpm=2400, load_nm=15, cycles=6, seed=3), d / "short.mcap",
           progress=False)
    record(SimTestBed(speed_rpm=1500, load_nm=10, cycles=15, seed=4), d / "long.mcap", progress=False)
    return d


@pytest.mark.slow
def test_processing_twice_in_one_process_gives_the_same_bytes(raw):
    digests = {}
    for round_ in range(2):
        for name in ("short", "long"):
            dst = raw / f"{name}_{round_}.mcap"
            summary = process_file(raw / f"{name}.mcap", dst, encoder=raw / f"{name}_enc.json")
            assert summary.counts.get("CycleMetrics", 0) > 0
            digests[name, round_] = hashlib.sha256(dst.read_bytes()).hexdigest()
    assert digests["short", 0] == digests["short", 1]
    assert digests["long", 0] == digests["long", 1]
    assert digests["short", 0] != digests["long", 0]
