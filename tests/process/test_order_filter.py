"""Order filter: kernels against scipy and NumPy references; streaming against sosfiltfilt."""

import numpy as np
import pytest
import scipy.signal

from crankpress.process.iir import sosfilt
from crankpress.process.order_filter import (
    lookahead_for,
    order_filter_sos,
    zero_phase_flush,
    zero_phase_init,
    zero_phase_step,
)


def numpy_sosfilt(sos, x, zi):
    """Plain-NumPy/Python reference: transposed direct form II, section by section."""
    y = np.array(x, dtype=float)
    zi = np.array(zi, dtype=float)
    for s, (b0, b1, b2, _, a1, a2) in enumerate(sos):
        out = np.empty_like(y)
        z0, z1 = zi[s]
        for i, v in enumerate(y):
            o = b0 * v + z0
            z0 = b1 * v - a1 * o + z1
            z1 = b2 * v - a2 * o
            out[i] = o
        zi[s] = z0, z1
        y = out
    return y, zi


def signal(n, seed=0):
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    return np.sin(2 * np.pi * 1.5 * k / 360) * 40 + 5 * np.sin(2 * np.pi * 30 * k / 360) + rng.normal(0, 1, n)


def test_paper_filter_design():
    sos = order_filter_sos(360)
    assert sos.shape == (4, 6)  # 8 poles
    w, h = scipy.signal.sosfreqz(sos, worN=4096, fs=360)  # frequency in orders
    assert np.max(np.abs(h[w >= 18])) <= 10 ** (-30 / 20) * 1.0001
    assert abs(np.abs(h[0]) - 1) < 1e-9


def test_sosfilt_kernel_matches_scipy_and_numpy():
    sos = order_filter_sos(360)
    x = signal(2000)
    zi = scipy.signal.sosfilt_zi(sos) * x[0]
    y, zf = sosfilt(sos, x, zi)
    y_ref, zf_ref = scipy.signal.sosfilt(sos, x, zi=zi)
    y_np, zf_np = numpy_sosfilt(sos, x, zi)
    np.testing.assert_allclose(y, y_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(y, y_np, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(zf, zf_ref, rtol=1e-12, atol=1e-12)


def test_sosfilt_chunks_bit_exact():
    sos = order_filter_sos(360)
    x = signal(5000)
    zi0 = scipy.signal.sosfilt_zi(sos) * x[0]
    whole, _ = sosfilt(sos, x, zi0)
    parts, zi = [], zi0
    for a, b in [(0, 1), (1, 700), (700, 701), (701, 5000)]:
        y, zi = sosfilt(sos, x[a:b], zi)
        parts.append(y)
    assert np.concatenate(parts).tobytes() == whole.tobytes()


def run_stream(x, sizes, sos):
    state = zero_phase_init(sos)
    out, i = [], 0
    for n in sizes:
        state, y = zero_phase_step(state, x[i:i + n])
        out.append(y)
        i += n
    assert i == len(x)
    state, y = zero_phase_flush(state)
    out.append(y)
    return np.concatenate(out), state


def test_streaming_matches_sosfiltfilt_away_from_ends():
    sos = order_filter_sos(360)
    x = signal(360 * 60)
    y, state = run_stream(x, [len(x)], sos)
    ref = scipy.signal.sosfiltfilt(sos, x)
    assert y.shape == x.shape
    margin = 4 * state.lookahead
    err = np.max(np.abs(y - ref)[margin:-margin])
    assert err <= 1e-6 * np.sqrt(np.mean(x ** 2))


def test_streaming_chunk_size_invariance():
    sos = order_filter_sos(360)
    x = signal(360 * 40, seed=1)
    whole, _ = run_stream(x, [len(x)], sos)
    rng = np.random.default_rng(5)
    sizes = []
    while sum(sizes) < len(x):
        sizes.append(int(min(rng.integers(1, 3000), len(x) - sum(sizes))))
    pieces, _ = run_stream(x, sizes, sos)
    np.testing.assert_allclose(pieces, whole, rtol=0, atol=1e-9 * np.sqrt(np.mean(x ** 2)))


def test_lookahead_is_bounded_and_stated():
    look = lookahead_for(order_filter_sos(360))
    assert 50 < look < 2000
    with pytest.raises(ValueError, match="samples per revolution"):
        order_filter_sos(30)


@pytest.mark.parametrize("n_segments", [0, 1, 3, 4, 5, 9])
@pytest.mark.slow
def test_backward_segments_in_lockstep_equal_one_at_a_time_and_scipy(n_segments):
    """Four segments at a time in lockstep: bit-identical to one backward pass per segment."""
    from helpers.oracles_process import backward_segments_reference

    from crankpress.process.iir import _backward_segments, _sosfilt_backward
    sos = order_filter_sos(360)
    zi_unit = np.ascontiguousarray(scipy.signal.sosfilt_zi(sos))
    segment, lookahead = 97, 131
    x = signal(n_segments * segment + lookahead + 5, seed=3)
    got = np.full(n_segments * segment, np.nan)
    _backward_segments(sos, x, zi_unit, segment, lookahead, n_segments, got)
    one = np.empty(n_segments * segment)
    scratch = np.empty(segment + lookahead)
    for j in range(n_segments):
        _sosfilt_backward(sos, x, zi_unit, j * segment, (j + 1) * segment + lookahead, scratch)
        one[j * segment:(j + 1) * segment] = scratch[:segment]
    np.testing.assert_array_equal(got, one)
    ref = backward_segments_reference(sos, x, zi_unit, segment, lookahead, n_segments)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * max(np.abs(ref).max(initial=0.0), 1.0))


def test_streaming_pair_equals_two_single_streams():
    """Two signals through one filter in step (one forward kernel): each output is that of
    its own stream, for any split of the input."""
    from crankpress.process.order_filter import zero_phase_step_pair
    sos = order_filter_sos(360)
    xa, xb = signal(5000, seed=4), signal(5000, seed=5)
    proto = zero_phase_init(sos)
    sa = sb = pa = pb = proto
    outs = {k: [] for k in ("a", "b", "pa", "pb")}
    rng = np.random.default_rng(6)
    cuts = np.sort(rng.choice(np.arange(1, 5000), 12, replace=False))
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, 5000]):
        sa, oa = zero_phase_step(sa, xa[lo:hi])
        sb, ob = zero_phase_step(sb, xb[lo:hi])
        (pa, opa), (pb, opb) = zero_phase_step_pair(pa, pb, xa[lo:hi], xb[lo:hi])
        for k, v in (("a", oa), ("b", ob), ("pa", opa), ("pb", opb)):
            outs[k].append(v)
    np.testing.assert_array_equal(np.concatenate(outs["pa"]), np.concatenate(outs["a"]))
    np.testing.assert_array_equal(np.concatenate(outs["pb"]), np.concatenate(outs["b"]))
    assert sum(len(v) for v in outs["pa"]) > 3000
