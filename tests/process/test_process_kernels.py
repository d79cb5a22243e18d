"""Numba kernels added for speed, each against its plain-NumPy reference."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.oracles_process import (
    column_mean_reference,
    fine_reference,
    merge_owner_reference,
    peg_reference,
    put_rows_reference,
    revolutions_step_reference,
)

from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.cycle_store import _column_mean
from crankpress.process.edges import EdgeState, EdgeTimes, edges_step
from crankpress.process.pegging import _peg_kernel
from crankpress.process.pressure import (
    PressureConfig,
    PressureInputError,
    _fir_decimate,
    _fir_decimate3,
    _fir_decimate4,
    _interp_codes,
    _interp_codes4,
    _interp_samples,
    grid_fir,
    pressure_init,
    pressure_step,
)
from crankpress.process.revolutions import RevolutionState, revolutions_step
from crankpress.recording.blocks import AnalogBlock, AnalogChannel, CounterBlock


def test_fir_decimate3_and_4_match_numpy_convolution_and_general_kernel():
    rng = np.random.default_rng(5)
    x = rng.standard_normal((4, 900))  # channel-major, as the fine store
    h = grid_fir(PressureConfig())
    ratio, start = 10, 7
    for n_out in ((900 - start - h.size) // ratio + 1, (900 - start - h.size) // ratio):  # odd and even counts
        out4, out = np.empty((4, n_out)), np.empty((4, n_out))
        _fir_decimate4(x, h, ratio, start, n_out, out4)
        _fir_decimate(x, h, ratio, start, n_out, out)
        np.testing.assert_array_equal(out4, out)  # the same sums in the same order
        out3 = np.empty((3, n_out))
        _fir_decimate3(x[:3], h, ratio, start, n_out, out3)  # (the cylinder rows of the store)
        np.testing.assert_array_equal(out3, out[:3])
        for c in range(4):
            full = np.convolve(x[c], h[::-1], mode="valid")
            np.testing.assert_allclose(out4[c], full[start::ratio][:n_out], atol=1e-12)


def _block(rng, n=300, first=0, gain=1.0):
    chans = tuple(AnalogChannel(name, "bar", 10 / 2**15 * (i + 1) * gain, 0.01 * i, 2.5 + i, -0.3 * i)
                  for i, name in enumerate(("x", "p_cyl2", "p_man", "p_cyl1", "p_cyl3")))
    codes = rng.integers(-2**15, 2**15, (n, 5)).astype(np.int16)
    return AnalogBlock(chans, 1e5, first, codes, first / 1e5)


def test_interp_codes4_equals_interpolated_block_values():
    """Interpolating raw codes then scaling = interpolating AnalogBlock.values (to rounding)."""
    rng = np.random.default_rng(6)
    block = _block(rng)
    col = [3, 1, 4, 2]
    chans = [block.channels[i] for i in col]
    scale = np.array([c.volts_per_code * c.unit_per_volt for c in chans])
    offset = np.array([c.volts_offset * c.unit_per_volt + c.unit_offset for c in chans])
    u = np.sort(rng.uniform(201, 290, 400))
    got, ref = np.full((4, 403), np.nan), np.empty((400, 4))
    _interp_codes4(np.ascontiguousarray(block.codes[:, col]), 200, u / 1e5, 1e5, scale, offset, got, 3)  # columns 3 ..
    _interp_samples(np.column_stack([block.values(c.name) for c in chans]), 200, u, ref)
    assert np.isnan(got[:, :3]).all()
    np.testing.assert_allclose(got[:, 3:].T, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    gen = np.full((4, 403), np.nan)  # the general kernel: the same arithmetic
    _interp_codes(np.ascontiguousarray(block.codes[:, col]), 200, u / 1e5, 1e5, scale, offset, gen, 3)
    np.testing.assert_array_equal(gen, got)


def test_changed_channel_scaling_is_an_error():
    rng = np.random.default_rng(7)
    st, _ = pressure_step(pressure_init(), _block(rng))
    st, _ = pressure_step(st, _block(rng, first=300))
    with pytest.raises(PressureInputError, match="scaling changed"):
        pressure_step(st, _block(rng, first=600, gain=2.0))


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


def _displaced_at(marks: tuple[int, ...], shift_ticks: int, ppr: int = 360) -> tuple[list, np.ndarray]:
    """The edge times of a 1200 rpm encoder of 12 revolutions whose fine edge at each of ``marks``
    (revolution 3 + k, a mark number) lies ``shift_ticks`` late (negative: early), in pieces of both
    trains as the counters deliver them; and the truth of which revolutions hold a displaced edge."""
    n = 12 * ppr + 5
    pitch = 80e6 / (20.0 * ppr)  # ticks per mark at 20 rev/s
    deg = np.round(10000.0 + np.arange(n) * pitch * (1.0 + 0.002 * np.sin(np.arange(n) / 40.0))).astype(np.int64)
    rev = deg[::ppr][:12] - int(0.3 * pitch)  # the index a third of a pitch before mark 0
    bad = np.zeros(12, bool)
    for k, mark in enumerate(marks):
        deg[(3 + k) * ppr + mark] += shift_ticks
        bad[3 + k] = True
    pieces, n_rev = [], 0
    for lo in range(0, n, 97):  # odd lengths: revolutions cut across pieces
        ticks = deg[lo:lo + 97]
        r = rev[(rev >= (deg[lo - 1] if lo else 0)) & (rev < ticks[-1])]
        if r.size:
            pieces.append(EdgeTimes("rev", n_rev, r.copy(), 80e6))
            n_rev += r.size
        pieces.append(EdgeTimes("deg", lo, ticks.copy(), 80e6))
    return pieces, bad


@pytest.mark.parametrize("shift", [4000, -4000, -6000])
def test_a_displaced_edge_at_either_end_of_a_revolution_is_a_glitch(shift):
    """An edge displaced at mark 0, 1, ppr - 2 or ppr - 1 flags its revolution as one in the middle does:
    the first interval is compared with the previous revolution's last, the last with the next mark 0
    (before, intervals 0 and ppr - 2 went unchecked: 13 of the 15 glitches of a 20 s recording passed).
    4000 ticks is 0.36 of a pitch, past the threshold's 0.29 at every place (an edge moved half a pitch
    late beside the index, 0.3 of a pitch before mark 0, changes the revolutions' mark counts). The same
    revolutions whatever pieces the edges come in, and the same as the reference."""
    pieces, bad = _displaced_at((0, 1, 358, 359, 180, 0, 359), shift)
    for step in (1, 3, len(pieces)):  # the pieces one by one, three at a time, all at once
        ra, rb = RevolutionState(), RevolutionState()
        valid: dict[int, bool] = {}
        for i in range(0, len(pieces), step):
            group = pieces[i:i + step]
            for ch in ("rev", "deg"):
                part = [p for p in group if p.channel == ch]
                if not part:
                    continue
                e = EdgeTimes(ch, part[0].first_edge, np.concatenate([p.ticks for p in part]), 80e6)
                ra, got = revolutions_step(ra, e)
                rb, ref = revolutions_step_reference(rb, e)
                for f in ("index", "mark_ticks", "valid", "n_marks"):
                    np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
                assert got.reasons == ref.reasons
                valid.update(zip(got.index.tolist(), got.valid.tolist()))
        assert [r for r in range(11) if not valid[r]] == [r for r in range(11) if bad[r]], (shift, step, valid)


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
    from crankpress.process.pressure import _fine_kernel
    rng = np.random.default_rng(10)
    # nodes: 3 revolutions of slightly irregular marks at ~1000 rpm; samples at 100 kS/s
    th = np.arange(0, 1080, 1.0) + rng.uniform(-0.02, 0.02, 1080)
    tn = th / 6000.0 * (1 + 1e-3 * np.sin(th / 57.0))
    fs, first = 1e5, 40
    samples = rng.integers(-2**15, 2**15, (14000, 4)).astype(np.int16)  # raw codes, as the stage keeps them
    j0, j1 = 30, 10700
    t, vals = np.zeros(j1 - j0 + 5), np.zeros((4, j1 - j0 + 5))  # channel-major, as the fine store
    scale, offset = np.array([1.0, 2.0, 0.5, 1e-3]), np.array([0.0, 1.0, -2.0, 0.3])
    m = _fine_kernel(th, tn, j0, j1, 0.1, fs, samples, first, 5, t, vals, scale, offset)  # after 5 columns
    rt, rv = fine_reference(th, tn, j0, j1, 0.1, fs, samples, first, scale, offset)
    assert 0 < m == rt.shape[0]
    np.testing.assert_array_equal(t[5:5 + m], rt)
    np.testing.assert_allclose(vals[:, 5:5 + m].T, rv, rtol=0, atol=1e-12)
    # three channels: the general kernel
    v3 = np.zeros((3, j1 - j0 + 5))
    assert _fine_kernel(th, tn, j0, j1, 0.1, fs, np.ascontiguousarray(samples[:, :3]), first, 5, t, v3,
                        scale[:3], offset[:3]) == m
    np.testing.assert_array_equal(v3[:, 5:5 + m], vals[:3, 5:5 + m])
    # samples ending early: only the covered leading points
    m = _fine_kernel(th, tn, j0, j1, 0.1, fs, samples[:3000], first, 0, np.zeros(j1 - j0), np.zeros((4, j1 - j0)),
                     scale, offset)
    rt, rv = fine_reference(th, tn, j0, j1, 0.1, fs, samples[:3000], first, scale, offset)
    assert 0 < m == rt.shape[0] < 8000
    # samples starting after the first point's stencil: -1 (the caller raises)
    assert _fine_kernel(th, tn, j0, j1, 0.1, fs, samples, 16000, 0, np.zeros(j1 - j0),
                        np.zeros((4, j1 - j0)), scale, offset) == -1
    assert fine_reference(th, tn, j0, j1, 0.1, fs, samples, 16000) == -1


def test_fine_kernel_with_nodes_far_ahead_of_the_samples():
    """A tooth wheel's nodes can run many revolutions ahead of the samples: the kernel computes the
    times only as far as the samples reach, the same points and times to the bit, and with the samples
    starting too late (-1) still the times of every point, which the caller searches."""
    from crankpress.process.interp import lagrange4
    from crankpress.process.pressure import _FINE_CHUNK, _fine_kernel
    rng = np.random.default_rng(11)
    th = np.arange(0, 36000, 6.0) + rng.uniform(-0.05, 0.05, 6000)  # 100 revolutions of a 60-tooth wheel
    tn = th / 6000.0 * (1 + 1e-3 * np.sin(th / 57.0))
    fs, first = 1e5, 40
    samples = rng.integers(-2**15, 2**15, (30000, 4)).astype(np.int16)  # 0.3 s: 5 of the 100 revolutions
    scale, offset = np.ones(4), np.zeros(4)
    j0, j1 = 70, 359000
    all_t = lagrange4(th, tn, np.arange(j0, j1) * 0.1)
    t, vals = np.zeros(j1 - j0), np.zeros((4, j1 - j0))
    m = _fine_kernel(th, tn, j0, j1, 0.1, fs, samples, first, 0, t, vals, scale, offset)
    rt, rv = fine_reference(th, tn, j0, j1, 0.1, fs, samples, first, scale, offset)
    assert _FINE_CHUNK < m == rt.shape[0] < (j1 - j0) // 10
    np.testing.assert_array_equal(t[:m], all_t[:m])
    np.testing.assert_allclose(vals[:, :m].T, rv, rtol=0, atol=1e-12)
    assert not t[m + 2 * _FINE_CHUNK:].any()  # the times of the chunks past the samples: not computed
    t = np.zeros(j1 - j0)
    assert _fine_kernel(th, tn, j0, j1, 0.1, fs, samples, 16000, 0, t, np.zeros((4, j1 - j0)), scale, offset) == -1
    np.testing.assert_array_equal(t, all_t)


def test_put_rows_matches_numpy():
    from crankpress.process.cycle_store import _put_rows
    rng = np.random.default_rng(11)
    vals, t = rng.standard_normal((37, 4)), rng.standard_normal(37)
    for gap in (0, 5):
        a, at = np.zeros((4, 100)), np.zeros(100)
        b, bt = np.zeros((4, 100)), np.zeros(100)
        _put_rows(a, at, 11, gap, vals, t)
        put_rows_reference(b, bt, 11, gap, vals, t)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(at, bt)


@pytest.mark.parametrize("n_tail", [0, 1, 2])
def test_grid_times_and_differences_match_numpy(n_tail):
    import math

    from crankpress.process.interp import lagrange4
    from crankpress.process.kinematics import _differences, _grid_times_and_differences
    rng = np.random.default_rng(13)
    th = np.arange(0, 720, 1.0) + rng.uniform(-0.05, 0.05, 720)
    tn = th / 6000.0 * (1 + 1e-3 * np.sin(th / 40.0))
    tail_in = (np.arange(-n_tail, 0) * 1.0 + 5) / 6000.0
    first, n_new, step = 5, 700, 1.0
    tail = np.empty(n_tail + n_new)
    n_diff = max(n_tail + n_new - 2, 0)
    w, a = np.empty(n_diff), np.empty(n_diff)
    _grid_times_and_differences(th, tn, first, n_new, step, math.radians(step), tail_in, tail, w, a)
    ref_tail = np.concatenate((tail_in, lagrange4(th, tn, np.arange(first, first + n_new) * step)))
    np.testing.assert_array_equal(tail, ref_tail)
    rw, ra = _differences(ref_tail, math.radians(step))
    np.testing.assert_array_equal(w, rw)
    np.testing.assert_array_equal(a, ra)


def test_merge_owner_matches_numpy():
    from crankpress.process.merging import _merge_owner
    rng = np.random.default_rng(14)
    for k, step in ((0, 1.0), (57, 1.0), (3, 0.5)):
        theta = 720.0 * k - 120.0 + np.arange(int(720 / step)) * step
        tdc = np.array([0.0, 240.0, 480.0])
        p_cyl = rng.standard_normal((theta.shape[0], 3))
        owner, p = np.empty(theta.shape[0], np.int64), np.empty(theta.shape[0])
        _merge_owner(theta, 720.0 * k, tdc, p_cyl, owner, p)  # nearest firing TDC = the 240 deg windows
        ro, rp = merge_owner_reference(theta, 720.0 * k, tdc, 120.0, p_cyl)
        np.testing.assert_array_equal(owner, ro)
        np.testing.assert_array_equal(p, rp)
        assert set(owner) == {0, 1, 2}
    from crankpress.process.merging import _merge_owner_rows  # many windows in one call
    theta = 720.0 * np.arange(3)[:, None] - 120.0 + np.arange(720)[None, :]
    p_cyl = rng.standard_normal((3, 720, 3))
    owner, p = np.empty((3, 720), np.int64), np.empty((3, 720))
    _merge_owner_rows(theta, 720.0 * np.arange(3.0), np.array([0.0, 240.0, 480.0]), p_cyl, owner, p)
    for w in range(3):
        ro, rp = merge_owner_reference(theta[w], 720.0 * w, np.array([0.0, 240.0, 480.0]), 120.0, p_cyl[w])
        np.testing.assert_array_equal(owner[w], ro)
        np.testing.assert_array_equal(p[w], rp)


def test_cycles_buffer_appends_keep_earlier_states_unchanged():
    """The shared append-only store: branching from an old state never alters another state."""
    from crankpress.process.cycle_store import GridBuffer, put_trace
    from crankpress.process.pressure import AngleTrace
    rng = np.random.default_rng(15)

    def trace(first, n):
        return AngleTrace(first, 0.1, rng.standard_normal(n), rng.standard_normal((n, 4)), ("a", "b", "c", "m"))

    b0 = put_trace(GridBuffer(0.1), trace(0, 100))
    b1 = put_trace(b0, trace(100, 50))  # in place
    v1 = b1.values.copy()
    b2 = put_trace(b0, trace(103, 20))  # branch from b0 (with a gap): must not overwrite b1's rows
    np.testing.assert_array_equal(b1.values, v1)
    assert b2.end == 123 and np.isnan(b2.values[100:103]).all()
    b3 = put_trace(b1, trace(150, 10_000))  # grows into a new store
    np.testing.assert_array_equal(b3.values[:150], v1)
    np.testing.assert_array_equal(b1.values, v1)
    assert b0.length == 100 and b1.length == 150


def test_mod720_is_the_float_modulo_bit_for_bit():
    """The division-free modulo of the merge kernel against Python's ``%`` (and numba's),
    across and beyond its fast range, at the range edges and for signed zeros."""
    import numba

    from crankpress.process.merging import _mod720

    @numba.njit
    def numba_mod(x, out):
        for i in range(x.shape[0]):
            out[i] = x[i] % 720.0

    rng = np.random.default_rng(13)
    edges = [-1440.0, -720.0, -0.0, 0.0, 720.0, 1440.0, 2160.0]
    x = np.concatenate([rng.uniform(-3000.0, 4000.0, 20000), edges,
                        np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf)])
    got = np.array([_mod720(v) for v in x])
    ref = np.array([v % 720.0 for v in x])
    jit = np.empty_like(x)
    numba_mod(x, jit)
    assert got.tobytes() == ref.tobytes() == jit.tobytes()
