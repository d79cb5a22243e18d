"""Numba kernels added for speed, each against its plain-NumPy reference."""

from __future__ import annotations

import numpy as np
import pytest

from crankpress.acquire.blocks import AnalogBlock, AnalogChannel, CounterBlock
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.cycles import _column_mean, _peg_kernel, column_mean_reference, peg_reference
from crankpress.process.edges import EdgeState, edges_step
from crankpress.process.pressure import PressureConfig, _append_samples, _fir_decimate, _fir_decimate4, grid_fir
from crankpress.process.revolutions import RevolutionState, revolutions_step, revolutions_step_reference


def test_fir_decimate4_matches_numpy_convolution_and_general_kernel():
    rng = np.random.default_rng(5)
    x = rng.standard_normal((900, 4))
    h = grid_fir(PressureConfig())
    ratio, start = 10, 7
    n_out = (900 - start - h.size) // ratio + 1
    out4, out = np.empty((n_out, 4)), np.empty((n_out, 4))
    _fir_decimate4(x, h, ratio, start, n_out, out4)
    _fir_decimate(x, h, ratio, start, n_out, out)
    np.testing.assert_array_equal(out4, out)  # the same sums in the same order
    for c in range(4):
        full = np.convolve(x[:, c], h[::-1], mode="valid")
        np.testing.assert_allclose(out4[:, c], full[start::ratio][:n_out], atol=1e-12)


def test_append_samples_matches_block_values():
    rng = np.random.default_rng(6)
    chans = tuple(AnalogChannel(f"c{i}", "bar", 10 / 2**15 * (i + 1), 0.01 * i, 2.5 + i, -0.3 * i)
                  for i in range(5))
    codes = rng.integers(-2**15, 2**15, (300, 5)).astype(np.int16)
    block = AnalogBlock(chans, 1e5, 0, codes, 0.0)
    col = np.array([3, 0, 4], dtype=np.int64)
    old = rng.standard_normal((7, 3))
    out = np.empty((307, 3))
    _append_samples(old, codes, col, np.array([chans[i].volts_per_code for i in col]),
                    np.array([chans[i].volts_offset for i in col]), np.array([chans[i].unit_per_volt for i in col]),
                    np.array([chans[i].unit_offset for i in col]), out)
    np.testing.assert_array_equal(out[:7], old)
    ref = np.column_stack([block.values(chans[i].name) for i in col])
    np.testing.assert_array_equal(out[7:], ref)


@pytest.mark.parametrize("xp", [(-900.0, -180.0, 540.0), (-360.05, 0.0, 360.0), (-1000.0, 1000.0),
                                (-200.0, -100.0), (50.0,)])
@pytest.mark.parametrize("step", [0.1, 1.0])
def test_peg_kernel_matches_numpy_interp(xp, step):
    rng = np.random.default_rng(7)
    values = rng.standard_normal(9000)
    n = int(round(720 / step)) + 1
    i_abs = int(round(-360 / step))
    xp = np.array(xp)
    fp = rng.standard_normal(xp.size)
    theta, p = np.empty(n), np.empty(n)
    assert _peg_kernel(values, 50, n, i_abs, step, xp, fp, theta, p) == -1
    rt, rp = peg_reference(values, 50, n, i_abs, step, xp, fp)
    np.testing.assert_array_equal(theta, rt)
    np.testing.assert_allclose(p, rp, rtol=0, atol=1e-12)
    values[50 + n // 3] = np.nan  # a hole is found at its first sample
    assert _peg_kernel(values, 50, n, i_abs, step, xp, fp, theta, p) == n // 3
    assert peg_reference(values, 50, n, i_abs, step, xp, fp) == n // 3


def test_column_mean_matches_numpy():
    rng = np.random.default_rng(8)
    x = rng.standard_normal(500)
    assert abs(_column_mean(x, 10, 61) - column_mean_reference(x, 10, 61)) < 1e-14
    x[30] = np.nan
    assert np.isnan(_column_mean(x, 10, 61)) and np.isnan(column_mean_reference(x, 10, 61))


def test_revolution_kernel_matches_reference_with_glitches():
    """Missing, extra and displaced edges: the same revolutions, flags and reasons."""
    blocks = [b for b in SimTestBed(cycles=40, seed=1).blocks() if isinstance(b, CounterBlock)]
    rng = np.random.default_rng(0)
    es, ra, rb = EdgeState(), RevolutionState(), RevolutionState()
    n_rev, reasons, next_deg = 0, set(), 0
    for b in blocks:
        ticks = b.ticks
        if b.channel == "deg":
            if rng.random() < 0.3:
                ticks = ticks.copy()
                i = int(rng.integers(1, len(ticks) - 1))
                kind = int(rng.integers(3))
                if kind == 0:
                    ticks[i] += np.uint32(6000)
                elif kind == 1:
                    ticks = np.delete(ticks, i)
                else:
                    ticks = np.insert(ticks, i, ticks[i] - np.uint32(3000))
            b = CounterBlock(b.channel, b.kind, b.timebase_hz, b.bits, next_deg, ticks, b.time_s)
            next_deg += len(ticks)
        es, e = edges_step(es, b)
        ra, got = revolutions_step(ra, e)
        rb, ref = revolutions_step_reference(rb, e)
        for f in ("index", "start_ticks", "end_ticks", "mark_ticks", "valid", "n_marks"):
            np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
        assert got.reasons == ref.reasons
        n_rev += len(got)
        reasons |= {r.split(":")[0].split(" ")[-1] for _, r in got.reasons}
    np.testing.assert_array_equal(ra.deg_ticks, rb.deg_ticks)
    np.testing.assert_array_equal(ra.rev_ticks, rb.rev_ticks)
    assert n_rev >= 70 and len(reasons) >= 2


def test_peg_kernel_local_angles():
    rng = np.random.default_rng(9)
    values = rng.standard_normal(3000)
    xp, fp = np.array([-900.0, -180.0, 540.0]), np.array([0.3, -0.1, 0.2])
    theta, p = np.empty(721), np.empty(721)
    tdc = 1440.0 + 240.0
    i_abs = int(tdc - 360.0)
    assert _peg_kernel(values, 5, 721, i_abs, 1.0, xp + 1440.0, fp, theta, p, tdc) == -1
    rt, rp = peg_reference(values, 5, 721, i_abs, 1.0, xp + 1440.0, fp, tdc)
    np.testing.assert_array_equal(theta, rt)
    np.testing.assert_array_equal(theta, (i_abs + np.arange(721)) * 1.0 - tdc)
    np.testing.assert_allclose(p, rp, rtol=0, atol=1e-12)


def test_fine_kernel_matches_numpy_reference():
    from crankpress.process.pressure import _fine_kernel, fine_reference
    rng = np.random.default_rng(10)
    # nodes: 3 revolutions of slightly irregular marks at ~1000 rpm; samples at 100 kS/s
    th = np.arange(0, 1080, 1.0) + rng.uniform(-0.02, 0.02, 1080)
    tn = th / 6000.0 * (1 + 1e-3 * np.sin(th / 57.0))
    fs, first = 1e5, 40
    samples = rng.standard_normal((14000, 4))
    j0, j1 = 30, 10700
    t, vals = np.zeros(j1 - j0 + 5), np.zeros((j1 - j0 + 5, 4))
    m = _fine_kernel(th, tn, j0, j1, 0.1, fs, samples, first, 5, t, vals)  # rows after a 5-row tail
    rt, rv = fine_reference(th, tn, j0, j1, 0.1, fs, samples, first)
    assert 0 < m == rt.shape[0]
    np.testing.assert_array_equal(t[5:5 + m], rt)
    np.testing.assert_allclose(vals[5:5 + m], rv, rtol=0, atol=1e-12)
    # samples ending early: only the covered leading points
    m = _fine_kernel(th, tn, j0, j1, 0.1, fs, samples[:3000], first, 0, np.zeros(j1 - j0), np.zeros((j1 - j0, 4)))
    rt, rv = fine_reference(th, tn, j0, j1, 0.1, fs, samples[:3000], first)
    assert 0 < m == rt.shape[0] < 8000
    # samples starting after the first point's stencil: -1 (the caller raises)
    assert _fine_kernel(th, tn, j0, j1, 0.1, fs, samples, 16000, 0, np.zeros(j1 - j0),
                        np.zeros((j1 - j0, 4))) == -1
    assert fine_reference(th, tn, j0, j1, 0.1, fs, samples, 16000) == -1
