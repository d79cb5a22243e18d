"""What makes a short recording cheap to process in a warm process gives the same results as before:
the TDC check's bounded minimum is scipy's to the bit, its folded median cycle is ``np.median``'s, and a
recording processed twice in one process (the kernels, the reader's kept chunk warm) gives the same bytes."""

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
from crankpress.process.tdc import POLYTROPIC_N_BOUNDS, _binned_median, _polytropic_fit, bounded_minimum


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
