"""Any crank wheel (issue 23, item 2): the Wheel type, detection, the generalised teeth kernel.

Simulated 36-2-1, 36-2-2-2 (H4, H6), 36-1 and 12+1 wheels go through the sampled-signal
path (a pickup signal imported with no wheel stated) and the CAN tooth path (a CAN log
with no wheel stated), on engines other than the simulator's default: a three-cylinder at
2400 rpm (1.5th-order speed ripple) and a six-cylinder at 900 rpm (3rd order).
"""

from __future__ import annotations

import math
import re

import can
import numpy as np
import pytest
from helpers.teeth import TIMER_HZ

from crankpress.acquire.can_import import CanLogSource
from crankpress.acquire.import_map import build_blocks, load_map
from crankpress.acquire.sampled_edges import detect_wheel
from crankpress.acquire.sim.ecu import SimEcu, ToothWheelConfig, tooth_times_from_truth
from crankpress.acquire.sim.pickup import PickupConfig, pickup_signal
from crankpress.acquire.sources import SourceError
from crankpress.process.teeth import _sync_wheel, teeth_init, teeth_step
from crankpress.recording.blocks import ToothBlock, TruthKinematics
from crankpress.wheel import Wheel, WheelError

WHEELS = ["36-2-1", "36-2-2-2", "36-2-2-2 H6", "36-1", "12+1"]
#: (cylinders' firing order of the ripple, mean speed rpm, ripple amplitude as a fraction)
ENGINES = {"3cyl-2400": (1.5, 2400.0, 0.02), "6cyl-900": (3.0, 900.0, 0.01)}


def ripple_truth(order, rpm, amp, revs=14, theta0_deg=-3.0):
    """Kinematics on a 1 deg grid with ``omega = w0 (1 + amp sin(order theta))`` (closed-form
    time by integrating 1/omega on a fine grid)."""
    fine = theta0_deg + np.arange(0.0, 360.0 * revs + 2.0, 0.01)
    w = np.radians(rpm * 6.0) * (1.0 + amp * np.sin(np.radians(order * fine)))
    t = np.concatenate([[0.0], np.cumsum(0.5 * (1 / w[1:] + 1 / w[:-1]) * np.radians(0.01))])
    return fine[::100], t[::100], w[::100]


def truth_blocks(theta, t, w):
    return [TruthKinematics(float(theta[0]), 1.0, t, w, np.zeros_like(w), float(t[0]))]


def truth_rpm(theta, t, starts_s, ends_s):
    """Mean speed over the revolutions [start, end) of the truth, rpm (360 deg per revolution)."""
    th = np.interp(starts_s, t, theta)
    return 60.0 * starts_s.size / float(np.sum(np.interp(th + 360.0, theta, t) - starts_s))


def revolutions(blocks):
    st, outs = teeth_init(wheel=blocks[0].wheel), []
    for b in blocks:
        st, r = teeth_step(st, b)
        if len(r):
            outs.append(r)
    return st, outs


def kept_and_speed(outs, timer_hz, origin_s):
    valid = np.concatenate([r.valid for r in outs])
    start = np.concatenate([r.start_ticks for r in outs])[valid] / timer_hz + origin_s
    end = np.concatenate([r.end_ticks for r in outs])[valid] / timer_hz + origin_s
    return float(valid.mean()), 60.0 * valid.sum() / float(np.sum(end - start)), start, end


# ---- the Wheel type --------------------------------------------------------------------
def test_patterns_and_tooth_zero():
    h4 = Wheel.from_pattern("36-2-2-2")
    assert (h4.n_teeth, h4.positions) == (30, 36)
    runs = np.diff(np.flatnonzero(np.concatenate([h4.intervals > 1, [True]])))
    assert sorted(runs.tolist()) == [1, 13, 16]  # 13 / 16 / 1 teeth between the gaps
    assert runs[0] == 16  # tooth 0: first of the 16 after the gap with the most teeth after it
    h6 = Wheel.from_pattern("36-2-2-2 H6")
    assert sorted(np.diff(np.flatnonzero(np.concatenate([h6.intervals > 1, [True]]))).tolist()) == [1, 10, 19]
    m = Wheel.from_pattern("36-2-1")
    assert m.n_teeth == 33 and m.gaps == ((0, 2), (16, 1))  # 16 teeth, gap of 1, 17 teeth, gap of 2
    assert Wheel.from_pattern("60-2") == Wheel.missing_tooth(60, 2) and Wheel.missing_tooth(60, 2).single_gap
    plus = Wheel.from_pattern("12+1")
    assert (plus.n_teeth, plus.positions) == (13, 24)
    # the same wheel from its tooth angles, from any origin
    assert Wheel.from_tooth_angles(m.tooth_deg + 123.0) == m
    assert Wheel.from_tooth_angles([0, 15] + [30 * i for i in range(1, 12)]).name == "12+1"
    for w in (h4, h6, m, plus):
        assert Wheel.from_pattern(w.name) == w


@pytest.mark.parametrize("bad", ["36-2-2", "36-2-2-2-2", "xx.xx.xx.", [0, 90, 180, 270]])
def test_symmetric_wheel_refused(bad):
    with pytest.raises(WheelError, match="symmetric"):
        Wheel.from_pattern(bad) if isinstance(bad, str) else Wheel.from_tooth_angles(bad)


def test_sync_tables_of_a_one_gap_wheel_are_the_old_constants():
    tb = Wheel.missing_tooth(60, 2).sync_tables
    assert tb.threshold == 2.0 and tb.beside_ratio == 4.0 and not tb.need_count
    assert tb.ratio[0] == 3.0 and tb.ratio[1] == 1.0 / 3.0 and np.all(tb.ratio[2:] == 1.0)
    assert np.flatnonzero(tb.wide).tolist() == [0, 1, 57]


# ---- the sampled-signal path -----------------------------------------------------------
def _pickup(pattern, engine, seed=3):
    order, rpm, amp = ENGINES[engine]
    theta, t, w = ripple_truth(order, rpm, amp)
    wheel = Wheel.from_pattern(pattern)
    nominal = float(wheel.sync_tables.beside_ratio - 1.0)  # the gap ratio with the tooth in place
    cfg = PickupConfig(pattern=pattern, first_tooth_deg=47.0, kind="hall", attenuation=1.0,
                       gap_ratio_range=(nominal, nominal), seed=seed)
    return pickup_signal(theta, t, w, cfg, 100e3), (theta, t, w)


@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize("pattern", WHEELS)
def test_sampled_signal_wheel_detected_and_speed(tmp_path, pattern, engine):
    sig, (theta, t, w) = _pickup(pattern, engine)
    m = tmp_path / "wheel.toml"
    m.write_text('[sampled.crank]\ncolumn = "crank"\nsample_rate_hz = 100000\n')
    blocks = [b for b in build_blocks(load_map(m), lambda where, table: (sig.volts, {}, sig.sample_rate_hz))
              if isinstance(b, ToothBlock)]
    assert blocks[0].wheel == Wheel.from_pattern(pattern)
    _, outs = revolutions(blocks)
    kept, rpm, start, end = kept_and_speed(outs, blocks[0].timer_hz, 0.0)
    truth = truth_rpm(theta, t, start, end)
    assert kept >= 0.95
    assert abs(rpm / truth - 1.0) < 5e-4, (rpm, truth)


def test_stated_wheel_that_the_data_contradict_is_refused(tmp_path):
    sig, _ = _pickup("36-2-1", "3cyl-2400")
    m = tmp_path / "wheel.toml"
    for stated, shows in (('wheel = "36-2-2-2"', "the mapping says 36-2-2-2, the data show 36-2-1"),
                          ("teeth = 60\nmissing = 2", "the mapping says 60-2, the data show 36-2-1")):
        m.write_text(f'[sampled.crank]\ncolumn = "crank"\nsample_rate_hz = 100000\n{stated}\n')
        with pytest.raises(SourceError, match=shows):
            build_blocks(load_map(m), lambda where, table: (sig.volts, {}, sig.sample_rate_hz))
    m.write_text('[sampled.crank]\ncolumn = "crank"\nsample_rate_hz = 100000\nwheel = "36-2-2"\n')
    with pytest.raises(SourceError, match="symmetric"):
        load_map(m)


# ---- the CAN tooth path ----------------------------------------------------------------
@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize("pattern", WHEELS)
def test_can_log_wheel_detected_and_speed(tmp_path, pattern, engine):
    order, rpm, amp = ENGINES[engine]
    theta, t, w = ripple_truth(order, rpm, amp)
    wheel_cfg = ToothWheelConfig(pattern=pattern, first_tooth_deg=47.0)
    ecu = SimEcu(*tooth_times_from_truth(truth_blocks(theta, t, w), wheel_cfg), wheel=wheel_cfg)
    path = tmp_path / "ecu.asc"
    with can.ASCWriter(str(path)) as wr:
        for msg in ecu.frames():
            wr.on_message_received(msg)
    blocks = [b for b in CanLogSource(path).blocks() if isinstance(b, ToothBlock)]
    assert blocks[0].wheel == Wheel.from_pattern(pattern)
    _, outs = revolutions(blocks)
    kept, rpm_m, start, end = kept_and_speed(outs, blocks[0].timer_hz, float(ecu.t_s[0]))
    assert kept >= 0.95
    assert abs(rpm_m / truth_rpm(theta, t, start, end) - 1.0) < 5e-4
    if pattern != "36-1":
        with pytest.raises(SourceError, match=re.escape(f"--crank-wheel states 36-1, the tooth times show {pattern}")):
            CanLogSource(path, crank_wheel="36-1")


# ---- the kernel: chunk sizes and a plain-NumPy reference --------------------------------
def _stream(pattern, faults=True):
    theta, t, w = ripple_truth(1.5, 2400.0, 0.02, revs=30)
    cfg = ToothWheelConfig(pattern=pattern, first_tooth_deg=47.0)
    ts, tooth = tooth_times_from_truth(truth_blocks(theta, t, w), cfg)
    event = Wheel.from_pattern(pattern).sync_tables.event
    gap = event[tooth].astype(np.uint8)
    keep = np.ones(ts.size, bool)
    if faults:
        keep[[200, 201, 517]] = False  # lost teeth
        gap[next(i for i in range(333, ts.size) if not event[tooth[i]])] = 1  # a spurious flag
    return ts, tooth, gap, keep


def _blocks(ts, gap, keep, wheel, sizes):
    ticks = np.floor(ts * TIMER_HZ).astype(np.int64) % (1 << 24)
    idx = np.flatnonzero(keep)
    out, a = [], 0
    rng = np.random.default_rng(sizes) if sizes else None
    while a < idx.size:
        b = min(idx.size, a + (int(rng.integers(1, 90)) if rng else idx.size))
        for r in np.split(idx[a:b], np.flatnonzero(np.diff(idx[a:b]) != 1) + 1):
            out.append(ToothBlock("crank", TIMER_HZ, 24, int(r[0]), ticks[r].astype(np.uint32), gap[r], wheel.positions,
                                  wheel.missing, 0.0, wheel.name))
        a = b
    return out


@pytest.mark.parametrize("pattern", ["36-2-2-2", "36-2-1"])
def test_kernel_chunk_size_invariance(pattern):
    ts, _, gap, keep = _stream(pattern)
    wheel = Wheel.from_pattern(pattern)
    _, one = revolutions(_blocks(ts, gap, keep, wheel, 0))
    for seed in (1, 2, 3):
        _, outs = revolutions(_blocks(ts, gap, keep, wheel, seed))
        for name in ("index", "start_ticks", "end_ticks", "mark_ticks", "valid", "n_marks"):
            assert np.array_equal(np.concatenate([getattr(r, name) for r in outs]),
                                  np.concatenate([getattr(r, name) for r in one])), name
        assert sum((r.reasons for r in outs), ()) == sum((r.reasons for r in one), ())


def reference_revolutions(ts, tooth, gap, keep, wheel, timer_hz=TIMER_HZ):
    """Plain NumPy: revolutions are fixed runs of ``n_teeth`` sequence numbers from the first
    tooth 0 the sync can find (two teeth before it, and the previous gap seen when the wheel
    needs the count); a revolution is valid when none of its teeth nor its closing tooth 0 is
    lost, flagged wrongly, or off its expected interval ratio."""
    n = wheel.n_teeth
    tb = wheel.sync_tables
    ev = np.flatnonzero(tb.event[tooth] & keep)
    zeros = [i for i in ev if tooth[i] == 0 and i >= 2 and keep[i - 1] and keep[i - 2]
             and (not tb.need_count or any(j < i and tooth[j] == n - tb.event_count[0] for j in ev))]
    k0 = zeros[0]
    t_unw = np.floor(ts * timer_hz).astype(np.int64)  # the kernel's ticks since t = 0
    n_rev = (ts.size - k0 - 1) // n
    valid = np.ones(n_rev, bool)
    marks = np.full((n_rev, n), -1, np.int64)
    for r in range(n_rev):
        idx = k0 + r * n + np.arange(n + 1)
        if not keep[idx].all() or np.any(gap[idx] != tb.event[tooth[idx]]):
            valid[r] = False
            continue
        d = np.diff(t_unw[idx[0] - 2: idx[-1] + 1]).astype(float)
        x = (d[1:] / d[:-1]) / tb.ratio[tooth[idx]]
        tol = np.where(tb.wide[tooth[idx]] == 1, 5.0 / 3.0, 1.5)
        valid[r] = bool(np.all((x < tol) & (x > 1 / tol)))
        marks[r] = t_unw[idx[:-1]] - t_unw[0]
    return valid, marks


@pytest.mark.parametrize("pattern", ["36-2-2-2", "36-2-2-2 H6", "36-2-1"])
def test_kernel_against_numpy_reference(pattern):
    ts, tooth, gap, keep = _stream(pattern)
    wheel = Wheel.from_pattern(pattern)
    _, outs = revolutions(_blocks(ts, gap, keep, wheel, 0))
    valid = np.concatenate([r.valid for r in outs])
    marks = np.concatenate([r.mark_ticks for r in outs])
    ref_valid, ref_marks = reference_revolutions(ts, tooth, gap, keep, wheel)
    m = min(valid.size, ref_valid.size)
    assert m >= 25
    assert np.array_equal(valid[:m], ref_valid[:m])
    assert np.array_equal(marks[:m][valid[:m]], ref_marks[:m][valid[:m]])
    assert 3 <= (~valid[:m]).sum() <= 5  # the lost teeth and the spurious flag (a tooth 0 touches two)
    # the plain-Python kernel agrees with the compiled one
    st = teeth_init(wheel=wheel)
    seq = np.flatnonzero(keep).astype(np.int64)
    ticks = np.floor(ts[keep] * TIMER_HZ).astype(np.int64)
    res = []
    for fn in (_sync_wheel, _sync_wheel.py_func):
        c, cx, row = st.carry.copy(), np.zeros(1), st.row.copy()
        cap = seq.size // wheel.n_teeth + 3
        arrs = [np.empty(cap, np.int64) for _ in range(5)]
        xr, nh, mk = np.empty(cap), np.empty(cap, np.int64), np.full((cap, wheel.n_teeth), -1, np.int64)
        tb = wheel.sync_tables
        k = fn(seq, ticks, gap[keep], tb.ratio, tb.event, tb.wide, tb.event_class, tb.event_count, tb.class_ratio,
               tb.need_count, tb.threshold, tb.beside_ratio, 1.5, c, cx, row, *arrs, xr, nh, mk)
        res.append([a[:k] for a in arrs] + [mk[:k]])
    for a, b in zip(*res):
        assert np.array_equal(a, b)


def test_detect_wheel_needs_three_consistent_revolutions():
    theta, t, w = ripple_truth(1.5, 2400.0, 0.02, revs=3)
    cfg = ToothWheelConfig(pattern="36-2-2-2", first_tooth_deg=47.0)
    ts, _ = tooth_times_from_truth(truth_blocks(theta, t, w), cfg)
    assert detect_wheel(ts[: int(1.5 * 30)]) is None  # one and a half revolutions
    theta, t, w = ripple_truth(1.5, 2400.0, 0.02, revs=6)
    g = detect_wheel(tooth_times_from_truth(truth_blocks(theta, t, w), cfg)[0])
    assert g is not None and g.name == "36-2-2-2" and g.revolutions >= 3 and math.isclose(g.share, 1.0)
