"""Firing TDC, pegging, cycles, merged trace and per-cycle figures vs the simulator's truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers.oracles_process import (
    apparent_heat_release_j,
    cycle_metrics,
    imep_bar,
    mfb_angles_deg,
    pmax_refined,
    point_statistics,
)
from helpers.processing import _glitch, calibration, process_blocks, processed, split_blocks

from crankpress.engine import EngineGeometry
from crankpress.process.cycles import CyclesConfig, FiringTdcError, cycles_init, cycles_step
from crankpress.process.pressure import AngleTrace, PressureOut
from crankpress.recording.blocks import AnalogBlock, CounterBlock, TruthPressure

GEOM = EngineGeometry()
#: MFB50 of a Wiebe function with a = 5, m = 2: soc + duration * (ln 2 / 5)^(1/3)
WIEBE50 = (math.log(2.0) / 5.0) ** (1.0 / 3.0)








def errors(seed=0, cycles=40, speed_rpm=1000.0, load_nm=10.0):
    _, _, ccs, _, _, truth = processed(seed, cycles, speed_rpm, load_nm)
    rows = []
    for cc in ccs:
        tr = truth[(cc.cycle, cc.cylinder)]
        m = cycle_metrics(cc, GEOM)
        rows.append([m.pmax_bar / tr.pmax_bar - 1.0, m.theta_pmax_deg - tr.theta_pmax_deg,
                     m.imep_net_bar / tr.imep_net_bar - 1.0,
                     m.imep_gross_bar / tr.imep_gross_bar - 1.0,
                     m.mfb50_deg - (tr.soc_deg + tr.duration_deg * WIEBE50)])
    return np.array(rows)


# ---- acceptance against the truth ---------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])  # trigger at 360 and at 0 deg
@pytest.mark.slow
def test_cycle_figures_match_truth_1000rpm_10nm(seed):
    e = errors(seed)
    assert e.shape[0] >= 3 * 37
    assert np.abs(e[:, 0]).max() < 0.005  # Pmax within 0.5 % (measured 0.1 %)
    assert np.abs(e[:, 1]).max() < 0.2  # angle of Pmax within 0.2 deg (measured 0.06)
    assert np.abs(e[:, 2]).max() < 0.01  # IMEP net within 1 % (measured 0.25 %)
    assert np.abs(e[:, 3]).max() < 0.01  # IMEP gross within 1 % (measured 0.1 %)
    assert np.abs(e[:, 4]).max() < 1.0  # MFB50 within 1 deg of the Wiebe's (measured 0.5)
    assert abs(e[:, 4].mean()) < 0.2


@pytest.mark.parametrize("speed_rpm, load_nm", [(1500.0, 10.0), (1000.0, 20.0)])
def test_cycle_figures_other_points(speed_rpm, load_nm):
    e = errors(2, 15, speed_rpm, load_nm)
    assert e.shape[0] >= 3 * 12
    assert np.abs(e[:, 0]).max() < 0.005 and np.abs(e[:, 1]).max() < 0.2
    assert np.abs(e[:, 2:4]).max() < 0.01 and np.abs(e[:, 4]).max() < 1.0


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.slow
def test_firing_tdc_detected_for_both_trigger_phases(seed):
    blocks, meta, ccs, _, _, truth = processed(seed)
    assert meta["trigger_angle_deg"] == (360.0 if seed == 0 else 0.0)
    assert {(c.cycle, c.cylinder) for c in ccs} <= set(truth)
    # the wrong phase would put the gas-exchange TDC at local 0: Pmax would be far off
    for cc in ccs:
        assert abs(cc.p_bar[np.argmin(np.abs(cc.theta_local_deg))] -
                   truth[(cc.cycle, cc.cylinder)].pmax_bar) < 8.0
    # forcing the wrong phase is detectable in the figures
    with_phase = process_blocks([b for b in blocks if isinstance(b, (CounterBlock, AnalogBlock))],
                                calibration(), cycles_config=CyclesConfig(
                                    phase_deg=360.0 - meta["trigger_angle_deg"]))[0]
    wrong = [c for c in with_phase if (c.cycle, c.cylinder) in truth]
    assert np.median([abs(cycle_metrics(c, GEOM).pmax_bar / truth[(c.cycle, c.cylinder)].pmax_bar - 1)
                      for c in wrong]) > 0.1


def test_pegged_trace_matches_truth_and_has_no_step():
    blocks, meta, ccs, ecs, _, _ = processed(0)
    tp = [b for b in blocks if isinstance(b, TruthPressure)]
    th0 = tp[0].theta0_deg
    p_true = np.concatenate([b.pressure_bar for b in tp]).astype(np.float64)
    by_key = {(c.cycle, c.cylinder): c for c in ccs}
    for cc in ccs:
        idx = np.round(cc.grid_theta_local_deg + cc.firing_tdc_deg - th0).astype(int)
        err = cc.grid_p_bar - p_true[idx, cc.cylinder - 1]
        assert np.abs(err).max() < 0.08, (cc.cycle, cc.cylinder)  # noise + 1 deg FIR
        nxt = by_key.get((cc.cycle + 1, cc.cylinder))
        if nxt is not None:  # consecutive cycles share the angle at local +360 / -360
            assert abs(cc.p_bar[-1] - nxt.p_bar[0]) < 1e-9
            assert abs(cc.grid_p_bar[-1] - nxt.grid_p_bar[0]) < 1e-9
    # BDC pegging: at intake BDC the pegged pressure is the manifold pressure (+- pulsation)
    p_man = meta["test_point"]["manifold_pressure_bar"]
    for cc in ccs:
        i = int(np.argmin(np.abs(cc.theta_local_deg + 180.0)))
        assert abs(cc.p_bar[i - 25:i + 26].mean() - p_man) < 0.02
    # merged trace: each cylinder owns the 240 deg around its firing TDC
    for ec in ecs:
        local = ec.theta_deg - 720.0 * ec.cycle
        np.testing.assert_array_equal(ec.owner, np.where(local < 120, 1, np.where(local < 360, 2, 3)))
        idx = np.round(ec.theta_deg - th0).astype(int)
        assert np.abs(ec.p_bar - p_true[idx, ec.owner - 1]).max() < 0.08


def test_skipped_cycles_are_reported():
    _, _, ccs, ecs, skipped, truth = processed(0)
    got = {(c.cycle, c.cylinder) for c in ccs} | {(s.cycle, s.cylinder) for s in skipped}
    assert set(truth) <= got  # every truth cycle is either produced or reported
    assert all(s.reason for s in skipped)




@pytest.mark.slow
def test_flagged_revolution_skips_the_cycles_that_touch_it():
    blocks, _, ccs_ref, _, _, _ = processed(1, 40)
    ccs, ecs, skipped = process_blocks(_glitch(blocks, 2.0), calibration())
    reasons = [s for s in skipped if "not covered" in s.reason]
    assert reasons, "the flagged revolution must be reported"
    ref = {(c.cycle, c.cylinder): c for c in ccs_ref}
    got = {(c.cycle, c.cylinder): c for c in ccs}
    lost = set(ref) - set(got)
    assert 1 <= len(lost) <= 9  # the windows (and pegging knots) around one revolution
    assert lost <= {(s.cycle, s.cylinder) for s in skipped}
    for key, c in got.items():  # the others are untouched
        np.testing.assert_allclose(c.p_bar, ref[key].p_bar, atol=1e-9)


def test_chunk_size_invariance():
    blocks, _, ccs, ecs, skipped, _ = processed(1, 40)
    ccs2, ecs2, skipped2 = process_blocks(split_blocks(blocks, 7), calibration())
    key = lambda c: (c.cycle, c.cylinder)  # noqa: E731
    ccs, ccs2 = sorted(ccs, key=key), sorted(ccs2, key=key)
    assert [key(c) for c in ccs] == [key(c) for c in ccs2]
    for a, b in zip(ccs, ccs2):
        np.testing.assert_array_equal(a.p_bar, b.p_bar)
        np.testing.assert_array_equal(a.grid_p_bar, b.grid_p_bar)
    for a, b in zip(ecs, ecs2):
        np.testing.assert_array_equal(a.p_bar, b.p_bar)
    assert sorted(skipped, key=key) == sorted(skipped2, key=key)


@pytest.mark.parametrize("glitch_s, run_s", [(3.0, 2.0), (1.0, 4.0)])
def test_chunk_size_invariance_across_a_flagged_revolution(glitch_s, run_s):
    """Runs of 2 or 4 s (offline coalescing: process's are 4 s) or single edges: a block that
    holds a flagged revolution loses nothing before it, so all give the same cycles and reports.
    A flagged revolution in the first run (1.0 s into a 4 s run) lost every cycle before it,
    without a report: the cycle stage took over the pressure stage's store, which had started
    afresh after the hole."""
    from crankpress.process.coalesce import coalesce

    blocks = _glitch(processed(1, 40)[0], glitch_s)
    key = lambda c: (c.cycle, c.cylinder)  # noqa: E731
    runs = []
    for bl in (blocks, list(coalesce(blocks, run_s)), split_blocks(blocks, 7)):
        ccs, ecs, skipped = process_blocks(bl, calibration())
        runs.append((sorted(ccs, key=key), ecs, sorted(skipped, key=key)))
    (ccs, ecs, skipped), others = runs[0], runs[1:]
    assert any("not covered" in s.reason for s in skipped)
    assert len(ccs) >= 3 * 40 - 3 * 6 and min(c.cycle for c in ccs) <= 1  # the cycles before the hole too
    for ccs2, ecs2, skipped2 in others:
        assert [key(c) for c in ccs] == [key(c) for c in ccs2]
        for a, b in zip(ccs, ccs2):
            np.testing.assert_array_equal(a.p_bar, b.p_bar)
            np.testing.assert_array_equal(a.grid_p_bar, b.grid_p_bar)
        assert [e.cycle for e in ecs] == [e.cycle for e in ecs2]
        for a, b in zip(ecs, ecs2):
            np.testing.assert_array_equal(a.p_bar, b.p_bar)
        assert skipped == skipped2


def test_no_compression_contrast_is_an_error():
    st = cycles_init()
    n = 8000
    tr = AngleTrace(0, 0.1, np.arange(n) * 1e-5, np.ones((n, 4)), ("a", "b", "c", "m"))
    with pytest.raises(FiringTdcError, match="contrast"):
        cycles_step(st, PressureOut((tr,), ()))


# ---- metrics on synthetic traces -----------------------------------------------------------
def test_pmax_refined_on_a_known_peak():
    th = np.arange(-360.0, 360.0, 0.1)
    p = 1.0 + 20.0 * np.exp(-0.5 * ((th - 12.34) / 15.0) ** 2)
    pm, thm = pmax_refined(th, p)
    assert abs(pm - 21.0) < 1e-3 and abs(thm - 12.34) < 1e-3


def test_imep_of_constant_pressure_is_zero_and_wiebe_mfb():
    th = np.arange(-360.0, 360.01, 0.1)
    assert abs(imep_bar(th, np.full_like(th, 3.0), GEOM)) < 1e-12
    # polytropic closed phase with a Wiebe heat release: the apparent heat release
    # with the same exponent recovers it
    n, soc, dur, q_tot = 1.3, -18.0, 50.0, 300.0
    sel = (th >= -60) & (th <= 110)
    t = th[sel]
    v = GEOM.cylinder_volume_m3(t)
    xb = np.where(t > soc, 1 - np.exp(-5 * (np.clip(t - soc, 0, None) / dur) ** 3), 0.0)
    dq = np.diff(q_tot * xb)
    pv = np.empty_like(t)
    pv[0] = 0.5e5 * 8.0 * v[0] ** n
    vm = 0.5 * (v[1:] + v[:-1])
    pv[1:] = pv[0] + np.cumsum((n - 1) * vm ** (n - 1) * dq)
    p_bar = pv / v**n / 1e5
    q = apparent_heat_release_j(t, p_bar, GEOM, n)
    assert abs(q[-1] - q_tot * xb[-1]) < 0.01 * q_tot
    mfb = mfb_angles_deg(t, q)
    assert abs(mfb[1] - (soc + dur * WIEBE50)) < 0.1


def test_point_statistics():
    _, _, ccs, _, _, truth = processed(0)
    st = point_statistics([cycle_metrics(c, GEOM) for c in ccs])
    assert st["all"]["n_cycles"] == len(ccs) and set(st) == {"all", 1, 2, 3}
    true_net = np.array([truth[(c.cycle, c.cylinder)].imep_net_bar for c in ccs])
    assert abs(st["all"]["imep_net_bar_mean"] / true_net.mean() - 1) < 0.005
    cov_true = 100 * true_net.std(ddof=1) / true_net.mean()
    assert abs(st["all"]["cov_imep_net_pct"] - cov_true) < 0.2
