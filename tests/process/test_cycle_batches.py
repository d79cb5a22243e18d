"""The per-cycle rules taken for many cylinder cycles at once (flags, combustion reference) give what
the rule gives one cycle at a time, to the bit: plain-NumPy references of each."""

import numpy as np
import pytest

from crankpress.process.cycle_store import CylinderCycle
from crankpress.process.flags import MIN_COMPRESSION_RISE_BAR, RISE_HALF_WIDTH_DEG, _interp_rows, cycle_flags
from crankpress.process.metrics import MetricsConfig, _median
from crankpress.process.pegging import knot_departure_bar, knot_departures_bar
from crankpress.recording.blocks import CycleFlag


def _reference_flags(ccs, config, tdc_known, peg_drift_bar=None) -> list:
    """The flags rule one cycle at a time (np.nanargmax, np.interp)."""
    lo, hi = config.pmax_search_deg
    out = []
    for cc in ccs:
        th, p = cc.theta_local_deg, cc.p_bar
        flags = CycleFlag(0) if tdc_known else CycleFlag.TDC_UNKNOWN
        if peg_drift_bar is not None and abs(knot_departure_bar(cc.offset_bar)) > peg_drift_bar:
            flags |= CycleFlag.PEGGING_DRIFT
        win = np.flatnonzero((th >= lo - 1e-9) & (th <= hi + 1e-9))
        if win.size:
            seg = p[win]
            j = int(np.nanargmax(seg)) if np.isfinite(seg).any() else -1
            p_bdc = float(np.interp(-180.0, th, p))
            if j < 0 or not seg[j] > max(p_bdc, 0.0) or _reference_rise(th, p, win) <= MIN_COMPRESSION_RISE_BAR:
                flags |= CycleFlag.PMAX_AT_PEGGING
            if j in (0, win.size - 1):
                flags |= CycleFlag.PMAX_AT_EDGE
        out.append(int(flags))
    return out


def _reference_rise(th: np.ndarray, p: np.ndarray, win: np.ndarray) -> float:
    """The rise from intake BDC to the top of the window, each a plain mean over +-h points (NaN: none)."""
    h = max(1, round(RISE_HALF_WIDTH_DEG / (th[1] - th[0])))

    def mean(i):
        part = p[i - h:i + h + 1]
        return float(np.mean(part)) if i - h >= 0 and i + h < p.size and np.isfinite(part).all() else np.nan

    tops = [mean(i) for i in win]
    tops = [t for t in tops if np.isfinite(t)]
    k = int(np.flatnonzero(th >= -180.0 - 1e-9)[0])
    return max(tops) - mean(k) if tops else np.nan


def _cycles(rng, th: np.ndarray, n: int) -> list:
    """``n`` cycles on the shared grid ``th``: peaks inside, outside and at the edges of the Pmax window,
    below the pegging pressure, NaN where a sample is missing (all of the window, or at -180 deg)."""
    out = []
    for k in range(n):
        centre, height = rng.uniform(-300.0, 300.0), rng.uniform(-1.0, 40.0)
        p = rng.uniform(0.0, 1.5) + height * np.exp(-0.5 * ((th - centre) / rng.uniform(5.0, 80.0)) ** 2)
        kind = k % 7
        if kind == 1:
            p[(th > -100.0) & (th < 130.0)] = np.nan
        elif kind == 2:
            p[np.abs(th + 180.0) < 0.3] = np.nan
        elif kind == 3:
            p[np.abs(th + 180.0) < 0.3] = np.inf
        elif kind == 4:
            p[rng.random(th.size) < 0.1] = np.nan
        offsets = rng.normal(0.0, 0.1, 3)
        out.append(CylinderCycle(k, 1 + k % 3, 0.0, 0.0, th, p, th, p, offsets))
    return out


@pytest.mark.parametrize("step_deg", [0.1, 0.25, 0.7])
def test_flags_of_a_run_match_the_rule_one_cycle_at_a_time(step_deg):
    rng = np.random.default_rng(int(step_deg * 100))
    th = np.round(np.arange(-360.0, 360.0 + 1e-9, step_deg), 6)
    other = th + 0.05  # a second grid: -180 deg between two of its points
    ccs = _cycles(rng, th, 60) + _cycles(rng, other, 30) + _cycles(rng, th, 5)
    for known in (True, False):
        for drift in (None, 0.1):
            got = cycle_flags(ccs, MetricsConfig(), known, drift)
            assert got == _reference_flags(ccs, MetricsConfig(), known, drift)
            dep = knot_departures_bar(np.array([cc.offset_bar for cc in ccs]))
            assert cycle_flags(ccs, MetricsConfig(), known, drift, dep) == got
    flags = np.array(cycle_flags(ccs, MetricsConfig(), True, 0.1))
    for f in (CycleFlag.PMAX_AT_PEGGING, CycleFlag.PMAX_AT_EDGE, CycleFlag.PEGGING_DRIFT):
        assert 0 < np.count_nonzero(flags & f) < len(ccs)  # every flag both set and not set
    assert cycle_flags([], MetricsConfig(), True, 0.1) == []


def test_interp_of_many_cycles_is_np_interp_to_the_bit():
    rng = np.random.default_rng(7)
    th = np.round(np.arange(-360.0, 360.0 + 1e-9, 0.3), 6)
    ccs = _cycles(rng, th, 40)
    for k, cc in enumerate(ccs[::3]):  # inf - inf: NumPy's other end, then a flat pair
        cc.p_bar[600:602] = [(np.inf, np.inf), (np.inf, 5.0), (2.0, -np.inf), (np.nan, 1.0)][k % 4]
    assert th[600] == -180.0
    for x in (-180.0, -179.9, float(th[100]), -360.0, 360.0, -400.0, 361.0, float(th[200]) + 1e-7):
        got = _interp_rows(x, th, ccs)
        want = np.array([np.interp(x, th, cc.p_bar) for cc in ccs])
        assert np.array_equal(got, want, equal_nan=True), x


def test_knot_departures_are_each_cycles_departure():
    o = np.random.default_rng(1).normal(0.0, 1.0, (50, 3))
    assert knot_departures_bar(o).tolist() == [knot_departure_bar(r) for r in o]


def test_median_of_the_reference_is_np_median():
    rng = np.random.default_rng(2)
    for n in range(1, 25):
        for _ in range(20):
            v = rng.choice(rng.normal(18.0, 3.0, n), n).tolist()  # with repeated values
            assert _median(v) == float(np.median(v))
