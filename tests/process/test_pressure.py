"""ADC samples -> crank-angle grids: kernels vs NumPy references, accuracy, chunking."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.signal
from helpers.oracles_process import pmax_refined
from helpers.processing import calibration, split_blocks

from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.edges import EdgeState, edges_step
from crankpress.process.pressure import (
    PressureConfig,
    PressureInputError,
    _fir_decimate,
    _interp_samples,
    grid_fir,
    pressure_init,
    pressure_step,
)
from crankpress.process.revolutions import RevolutionState, revolutions_step
from crankpress.recording.blocks import AnalogBlock, AnalogChannel, CounterBlock, TruthPressure


@functools.cache
def recording(seed=0, cycles=12, speed_rpm=1000.0, load_nm=10.0):
    tb = SimTestBed(speed_rpm=speed_rpm, load_nm=load_nm, cycles=cycles, seed=seed)
    return tuple(tb.blocks()), tb.metadata()


def pressure_items(blocks):
    """The pressure stage's inputs: analogue blocks, and counter blocks through edges and revolutions."""
    es, rs = EdgeState(), RevolutionState()
    for b in blocks:
        if isinstance(b, CounterBlock):
            es, e = edges_step(es, b)
            rs, item = revolutions_step(rs, e)
            yield item
        elif isinstance(b, AnalogBlock):
            yield b


def run_pressure(blocks, cal, config=None):
    """Feed counter and analogue blocks; return (fine, grid) as concatenated arrays."""
    ps = pressure_init(cal, config)
    fine, grid = [], []
    for item in pressure_items(blocks):
        ps, out = pressure_step(ps, item)
        fine.extend(out.fine), grid.extend(out.grid)
    return fine, grid


def _concat(traces):
    for a, b in zip(traces[:-1], traces[1:]):
        assert b.first_index == a.first_index + len(a)
    return (traces[0].first_index, np.concatenate([t.theta_deg for t in traces]),
            np.concatenate([t.values_bar for t in traces]), np.concatenate([t.t_s for t in traces]))




# ---- kernels vs plain NumPy -------------------------------------------------------------
def test_interp_samples_matches_numpy_lagrange():
    rng = np.random.default_rng(1)
    samples = rng.standard_normal((50, 3))
    first = 100
    u = np.sort(rng.uniform(first + 1, first + 47, 200))
    out = np.empty((200, 3))
    _interp_samples(samples, first, u, out)
    ref = np.empty_like(out)
    for j, v in enumerate(u):
        i0 = int(np.floor(v))
        xs = np.arange(i0 - 1, i0 + 3, dtype=float)
        for c in range(3):
            coef = np.polyfit(xs - i0, samples[xs.astype(int) - first, c], 3)
            ref[j, c] = np.polyval(coef, v - i0)
    np.testing.assert_allclose(out, ref, atol=1e-9)
    # a cubic is reproduced exactly
    x = np.arange(first, first + 50, dtype=float)
    cub = np.column_stack([0.1 * x**3 - x, x**2, np.ones_like(x)]) * 1e-3
    _interp_samples(cub, first, u, out)
    np.testing.assert_allclose(out[:, 0], 1e-3 * (0.1 * u**3 - u), rtol=1e-9)


def test_fir_decimate_matches_numpy_convolution():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((2, 500))  # channel-major
    h = grid_fir(PressureConfig())
    ratio, start, n_out = 10, 3, (500 - 3 - h.size) // 10 + 1
    out = np.empty((2, n_out))
    _fir_decimate(x, h, ratio, start, n_out, out)
    for c in range(2):
        full = np.convolve(x[c], h[::-1], mode="valid")  # full[i] = sum_k h[k] x[i + k]
        np.testing.assert_allclose(out[c], full[start::ratio][:n_out], atol=1e-12)


def test_fir_response():
    cfg = PressureConfig()
    h = grid_fir(cfg)
    assert h.size == 2 * cfg.fir_half_width * cfg.ratio + 1 and abs(h.sum() - 1) < 1e-12
    w, resp = scipy.signal.freqz(h, worN=4096, fs=1.0 / cfg.fine_step_deg)  # cycles/deg
    mag = np.abs(resp)
    assert np.all(np.abs(mag[w <= 0.1] - 1.0) < 2e-3)  # flat to the 0.1 cycle/deg (36th order)
    assert np.all(mag[w >= 0.6] < 0.05)  # folds back at most 5 % above 0.6 cycles/deg


# ---- against the simulator's truth ---------------------------------------------------
def _truth_pressure(blocks):
    tp = [b for b in blocks if isinstance(b, TruthPressure)]
    return tp[0].theta0_deg, np.concatenate([b.pressure_bar for b in tp]).astype(np.float64)


@pytest.mark.parametrize("seed", [0, 1])
def test_grid_matches_truth_up_to_offset(seed):
    blocks, meta = recording(seed)
    fine, grid = run_pressure(blocks, calibration())
    th0, p_true = _truth_pressure(blocks)
    trig = meta["trigger_angle_deg"]
    for traces, tol in ((fine[::3], 0.06), (grid, 0.05)):
        for tr in traces:
            th = tr.theta_deg + trig
            on = np.abs(th - np.round(th)) < 1e-6
            idx = np.round(th[on] - th0).astype(int)
            ok = (idx >= 0) & (idx < p_true.shape[0])
            rel = tr.values_bar[on][ok, :3]
            diff = rel - p_true[idx[ok]]
            # piezo is relative (reset at the trigger) with slow drift: remove a linear trend
            for c in range(3):
                a = np.polyfit(tr.t_s[on][ok], diff[:, c], 1)
                resid = diff[:, c] - np.polyval(a, tr.t_s[on][ok])
                assert np.abs(resid).max() < tol + 0.002 * p_true[idx[ok], c].max()


def test_fir_changes_pmax_little():
    """The 1 deg grid (0.4 cycle/deg FIR) keeps Pmax and its angle (refined) close to the fine grid's."""
    blocks, _ = recording(0)
    fine, grid = run_pressure(blocks, calibration())
    _, thf, pf, _ = _concat(fine)
    _, thg, pg, _ = _concat(grid)
    ratios, shifts = [], []
    for c in range(3):
        for lo in np.arange(thg[0] + 360, thg[-1] - 720, 720.0):
            sf = (thf >= lo) & (thf < lo + 720)
            peak = thf[sf][np.argmax(pf[sf, c])]
            sg = np.abs(thg - peak) < 30.0
            sf = np.abs(thf - peak) < 30.0
            pm_f, th_f = pmax_refined(thf[sf], pf[sf, c], (peak - 20, peak + 20))
            pm_g, th_g = pmax_refined(thg[sg], pg[sg, c], (peak - 20, peak + 20))
            ratios.append(pm_g / pm_f - 1)
            shifts.append(th_g - th_f)
    # measured (seed 0): |dPmax| < 0.1 %, |dtheta| < 0.1 deg
    print("FIR effect", np.max(np.abs(ratios)), np.max(np.abs(shifts)))
    assert np.max(np.abs(ratios)) < 0.002 and np.max(np.abs(shifts)) < 0.15


# ---- stream contract ---------------------------------------------------------------------
@pytest.mark.parametrize("split_seed", [3, 4])
def test_chunk_size_invariance_bit_exact(split_seed):
    blocks, _ = recording(0)
    cal = calibration()
    ref = run_pressure(blocks, cal)
    got = run_pressure(split_blocks(blocks, split_seed), cal)
    for a, b in zip(ref, got):
        fa, tha, va, ta = _concat(a)
        fb, thb, vb, tb = _concat(b)
        assert fa == fb
        np.testing.assert_array_equal(va, vb)
        np.testing.assert_array_equal(ta, tb)


def test_fine_store_rolls_over_and_branches_without_changing_earlier_outputs(monkeypatch):
    """The append-only fine store: small stores roll over often (keeping ``fine_keep_deg``),
    a state stepped twice (branching) never alters what the other branch returned, and
    the results equal those of one large store."""
    import crankpress.process.pressure as pr
    blocks, _ = recording(0)
    cal = calibration()
    ref_fine, ref_grid = run_pressure(blocks, cal)
    monkeypatch.setattr(pr, "_MIN_STORE_COLUMNS", 5000)
    cfg = PressureConfig(fine_keep_deg=400.0)
    fine, grid = run_pressure(split_blocks(blocks, 5), cal, cfg)
    for a, b in ((ref_fine, fine), (ref_grid, grid)):
        fa, _, va, ta = _concat(a)
        fb, _, vb, tb = _concat(b)
        assert fa == fb
        np.testing.assert_array_equal(va, vb)
        np.testing.assert_array_equal(ta, tb)
    # branching: step one state with two different next blocks, in both orders
    ps, stores = pressure_init(cal, cfg), []
    items = list(pressure_items(split_blocks(blocks, 6)))
    half = len(items) // 2
    for item in items[:half]:
        ps, out = pressure_step(ps, item)
        if out.fine_store is not None and not any(out.fine_store.store is x for x in stores):
            stores.append(out.fine_store.store)
    assert len(stores) >= 3  # it rolled over
    branch_a, branch_b = [], []
    pa = pb = ps
    for item in items[half:]:
        pa, oa = pressure_step(pa, item)
        branch_a.append([(t.first_index, t.values_bar.copy(), t) for t in oa.fine])
    for item in items[half:]:
        pb, ob = pressure_step(pb, item)  # the same inputs again from the same state
        branch_b.append([(t.first_index, t.values_bar.copy(), t) for t in ob.fine])
    for ra, rb in zip(branch_a, branch_b):
        for (ia, va, ta), (ib, vb, _tb) in zip(ra, rb):
            assert ia == ib
            np.testing.assert_array_equal(va, vb)
            np.testing.assert_array_equal(ta.values_bar, va)  # branch a's output is unchanged by b


def test_cycle_stage_refers_to_the_fine_store_and_equals_copying():
    """The cycle stage adopts the pressure stage's fine store (no copy) and produces the
    same cycles as when it copies the traces."""
    from dataclasses import replace

    from crankpress.process.cycles import cycles_init, cycles_step
    blocks, _ = recording(0)
    ps = pressure_init(calibration())
    ca = cb = cycles_init()
    got_a, got_b, adopted = [], [], 0
    for item in pressure_items(blocks):
        ps, out = pressure_step(ps, item)
        if not out.fine:
            continue
        ca, oa = cycles_step(ca, out)
        cb, ob = cycles_step(cb, replace(out, fine_store=None))
        adopted += ca.fine.store is out.fine_store.store
        got_a += [(c.cycle, c.cylinder, c.p_bar, c.t_firing_tdc_s) for c in oa.cylinder_cycles]
        got_b += [(c.cycle, c.cylinder, c.p_bar, c.t_firing_tdc_s) for c in ob.cylinder_cycles]
    assert adopted > 10 and len(got_a) == len(got_b) > 20
    for a, b in zip(got_a, got_b):
        assert a[:2] == b[:2] and a[3] == b[3]
        np.testing.assert_array_equal(a[2], b[2])


def test_missing_channel_is_named():
    blocks, _ = recording(0)
    ana = next(b for b in blocks if isinstance(b, AnalogBlock))
    ch = tuple(AnalogChannel("p_x" if c.name == "p_cyl2" else c.name, c.unit, c.volts_per_code,
                             c.volts_offset, c.unit_per_volt, c.unit_offset) for c in ana.channels)
    bad = AnalogBlock(ch, ana.sample_rate_hz, 0, ana.codes, 0.0)
    with pytest.raises(PressureInputError, match="p_cyl2"):
        pressure_step(pressure_init(calibration()), bad)


def test_lost_samples_are_an_error():
    blocks, _ = recording(0)
    ana = [b for b in blocks if isinstance(b, AnalogBlock)]
    st, _ = pressure_step(pressure_init(calibration()), ana[0])
    with pytest.raises(PressureInputError, match="lost"):
        pressure_step(st, ana[2])


def test_config_validation():
    with pytest.raises(ValueError, match="multiple"):
        PressureConfig(fine_step_deg=0.3, grid_step_deg=1.0)
