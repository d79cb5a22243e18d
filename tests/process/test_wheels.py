"""Any crank wheel: the Wheel type, detection, the generalised teeth kernel.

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
from helpers.wheels import ripple_truth, truth_blocks, truth_rpm

from crankpress.acquire.can_import import CanLogSource
from crankpress.acquire.import_map import build_blocks, load_map
from crankpress.acquire.sampled_edges import detect_wheel
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.ecu import SimEcu, ToothWheelConfig, tooth_times_from_truth
from crankpress.acquire.sim.pickup import PickupConfig, pickup_signal
from crankpress.acquire.sources import SourceError
from crankpress.cli import main
from crankpress.process.kinematics import kinematics_flush, kinematics_step
from crankpress.process.teeth import (
    GLITCH,
    _sync_wheel,
    resync_shift,
    teeth_init,
    teeth_reason,
    teeth_step,
    tooth_kinematics_init,
)
from crankpress.recording.blocks import ToothBlock
from crankpress.recording.info import RecordingInfo, RecordingKind
from crankpress.recording.reader import open_recording
from crankpress.wheel import Wheel, WheelError

WHEELS = ["36-2-1", "36-2-2-2", "36-2-2-2 H6", "36-1", "12+1"]
#: (cylinders' firing order of the ripple, mean speed rpm, ripple amplitude as a fraction)
ENGINES = {"3cyl-2400": (1.5, 2400.0, 0.02), "6cyl-900": (3.0, 900.0, 0.01)}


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
    assert m.n_teeth == 33 and m.gaps == ((0, 2), (17, 1))  # 17 teeth, gap of 1, 16 teeth, gap of 2 (4B11)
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


# ---- real-pickup imperfections on wheels with several gaps -------------------------------
def _real_pickup(tmp_path, pattern, engine, *, attenuation=0.45, noise_v=0.01, seed=5, stated=False):
    """An inductive pickup with the tooth before the reference gap attenuated and moving (gap
    ratios 2.5-5), offset, noise and drift, imported with no thresholds (and no wheel, unless
    ``stated``); returns the signal, the tooth blocks and the truth."""
    order, rpm, amp = ENGINES[engine]
    theta, t, w = ripple_truth(order, rpm, amp, revs=30)
    cfg = PickupConfig(pattern=pattern, first_tooth_deg=47.0, attenuation=attenuation, gap_ratio_range=(2.5, 5.0),
                       offset_v=0.3, noise_v=noise_v, drift_rel=0.1, seed=seed)
    sig = pickup_signal(theta, t, w, cfg, 100e3)
    m = tmp_path / "pickup.toml"
    m.write_text('[sampled.crank]\ncolumn = "crank"\nsample_rate_hz = 100000\nfalling = true\n'
                 + (f'wheel = "{pattern}"\n' if stated else ""))
    blocks = [b for b in build_blocks(load_map(m), lambda where, table: (sig.volts, {}, sig.sample_rate_hz))
              if isinstance(b, ToothBlock)]
    return sig, blocks, (theta, t, w)


def _speed_rms(outs, blocks, sig, t_truth, w_truth):
    """RMS of the tooth kinematics' speed (the tooth before the gap left out as a node) minus the
    truth, rad/s, away from the filters' start-up."""
    ks = tooth_kinematics_init(None, wheel=blocks[0].wheel, timer_hz=blocks[0].timer_hz, skip_beside_gap=True)
    pieces = []
    for r in outs:
        ks, o = kinematics_step(ks, r)
        pieces += o
    pieces += kinematics_flush(ks)[1]
    err = []
    for seg in {p.segment for p in pieces}:
        tt = np.concatenate([p.t_s for p in pieces if p.segment == seg]) + sig.t0_s + blocks[0].time_s
        ww = np.concatenate([p.omega_rad_s for p in pieces if p.segment == seg])
        err.append((ww - np.interp(tt, t_truth, w_truth))[30:-30])
    return float(np.sqrt(np.mean(np.concatenate(err) ** 2)))


@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize("pattern, noise_v, seed", [("36-2-1", 0.01, 5), ("36-2-1", 0.03, 7), ("36-2-2-2", 0.01, 5),
                                                    ("36-2-2-2", 0.01, 11)])
def test_moving_attenuated_tooth_beside_the_gap(tmp_path, pattern, engine, noise_v, seed):
    """The tolerance beside the gap on wheels with several gaps: every revolution kept (the 2.5-5
    gap ratios plus the engine's speed ripple reach 5.04 on the three-cylinder), the speed right."""
    sig, blocks, (theta, t, w) = _real_pickup(tmp_path, pattern, engine, noise_v=noise_v, seed=seed)
    assert blocks[0].wheel == Wheel.from_pattern(pattern)  # detected
    st, outs = revolutions(blocks)
    kept, rpm, start, end = kept_and_speed(outs, blocks[0].timer_hz, 0.0)
    assert kept >= 0.95 and len(start) >= 25, [r.reasons for r in outs]  # measured 26-28 of 26-28
    assert abs(rpm / truth_rpm(theta, t, start, end) - 1.0) < 5e-4
    rms = _speed_rms(outs, blocks, sig, t, w)
    assert rms < 2e-3 * np.radians(ENGINES[engine][1] * 6.0), rms  # rad/s: under 0.2 % of the mean speed


@pytest.mark.parametrize("pattern, engine, missed", [("36-2-1", "3cyl-2400", 27), ("36-2-2-2", "3cyl-2400", 25),
                                                     ("36-2-1", "6cyl-900", 15), ("36-2-2-2", "6cyl-900", 15)])
def test_missed_tooth_beside_the_gap(tmp_path, pattern, engine, missed):
    """The tooth before the reference gap at 0.2 of full height gives no edge in most (the
    three-cylinder: all but one) or about half (the six-cylinder) of the revolutions: the
    wheel is still detected with that tooth, and those revolutions are kept without it,
    nothing invented. (36-2-1 on the three-cylinder: 27 of 28 revolutions since the first
    0.05 s window of the automatic thresholds is no longer left out; 25 of 26 before.)"""
    sig, blocks, (theta, t, w) = _real_pickup(tmp_path, pattern, engine, attenuation=0.2)
    assert blocks[0].wheel == Wheel.from_pattern(pattern)  # not the wheel without that tooth, not 18-1
    st, outs = revolutions(blocks)
    valid = np.concatenate([r.valid for r in outs])
    assert valid.mean() >= 0.95 and st.missed_beside_gap == missed, (st.missed_beside_gap, valid.size)
    kept = np.concatenate([r.mark_ticks for r in outs])[valid]
    assert np.sum(kept[:, -1] < 0) == st.missed_beside_gap and np.all(kept[:, :-1] >= 0)
    assert _speed_rms(outs, blocks, sig, t, w) < 2e-3 * np.radians(ENGINES[engine][1] * 6.0)
    _, stated, _ = _real_pickup(tmp_path, pattern, engine, attenuation=0.2, stated=True)
    assert stated[0].wheel == blocks[0].wheel  # the stated wheel agrees with the data


def test_glitch_reason_gives_the_ratio_over_its_expected_value():
    text = teeth_reason(GLITCH, 0, 5.6, wheel=Wheel.from_pattern("36-2-1"))
    assert "interval into tooth 0 is 1.87x its expected ratio, more than 1.80x allowed beside the gap" in text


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
               tb.need_count, tb.threshold, tb.beside_ratio, 1.5, resync_shift(wheel), c, cx, row, *arrs, xr, nh, mk)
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


# ---- a simulated engine with any wheel from the command line (record --source sim-teeth) ----
FOUR_CYL = {"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.3, "n_cylinders": 4,
            "firing_tdc_deg": [0.0, 540.0, 180.0, 360.0]}


def _cycle_pairs(path, truth, tol_s=2e-3):
    """(metric, truth) pairs of the same cylinder and firing TDC time."""
    out = []
    for m in open_recording(path).blocks("/derived/cycles"):
        cands = [c for c in truth if c.cylinder == m.cylinder and abs(c.time_s - m.time_s) < tol_s]
        if len(cands) == 1:
            out.append((m, cands[0]))
    return out


@pytest.mark.slow
def test_sim_teeth_36_2_1_engine_recorded_and_processed(tmp_path):
    """A four-cylinder at 1800 rpm on a 36-2-1 wheel, tooth 0 63 deg after firing TDC: the
    per-cycle figures of `process` against the simulator's truth."""
    bed = tmp_path / "bed.toml"
    bed.write_text(SimConfig().replace(engine=FOUR_CYL, crank_train={"j0_kg_m2": 0.14}).to_toml())
    raw, proc = tmp_path / "w3621.mcap", tmp_path / "w3621_p.mcap"
    assert main(["record", "--source", "sim-teeth", "--crank-wheel", "36-2-1", "--first-tooth-deg", "63",
                 "--config", str(bed), "--rpm", "1800", "--load", "30", "--cycles", "10", "--seed", "4",
                 "-o", str(raw), "-q"]) == 0
    rec = open_recording(raw)
    info = RecordingInfo.from_recording(rec)
    assert info.kind is RecordingKind.TOOTH_WHEEL and info.engine.tdc_offset_deg == 63.0
    tbs = rec.blocks("/raw/teeth/crank")
    assert {b.pattern for b in tbs} == {"36-2-1"} and sum(len(b) for b in tbs) >= 20 * 33
    assert main(["process", str(raw), "-o", str(proc), "-q"]) == 0
    pairs = _cycle_pairs(proc, rec.blocks("/truth/cycles"))
    assert len(pairs) >= 3 * 7, len(pairs)  # the three indicated cylinders of every complete cycle
    imep = np.array([m.imep_net_bar / t.imep_net_bar - 1.0 for m, t in pairs])
    pmax = np.array([m.pmax_bar / t.pmax_bar - 1.0 for m, t in pairs])
    angle = np.array([m.theta_pmax_deg - t.theta_pmax_deg for m, t in pairs])
    # measured: net IMEP +0.005 %, Pmax +0.002 %, angle of Pmax +0.01 deg (22 cylinder-cycles)
    assert abs(imep.mean()) < 1e-3 and abs(pmax.mean()) < 1e-3 and abs(angle.mean()) < 0.05, \
        (imep.mean(), pmax.mean(), angle.mean())


@pytest.mark.slow
def test_sim_teeth_can_stream_of_a_36_2_2_2_wheel(tmp_path):
    """--can: the ECU's CAN tooth stream of the same engine, decoded with its pattern; every
    revolution kept and their mean speed that of the teeth beside the ADC."""
    bed = tmp_path / "bed.toml"
    bed.write_text(SimConfig().replace(engine=FOUR_CYL).to_toml())
    args = ["record", "--source", "sim-teeth", "--crank-wheel", "36-2-2-2", "--config", str(bed), "--rpm", "2100",
            "--cycles", "8", "--seed", "2", "-q"]
    assert main([*args, "--can", "-o", str(tmp_path / "can.mcap")]) == 0
    assert main([*args, "-o", str(tmp_path / "adc.mcap")]) == 0
    rec = open_recording(tmp_path / "can.mcap")
    assert RecordingInfo.from_recording(rec).kind is RecordingKind.CAN_FRAMES
    speeds = []
    for name in ("can.mcap", "adc.mcap"):
        tbs = open_recording(tmp_path / name).blocks("/raw/teeth/crank")
        assert {b.pattern for b in tbs} == {"36-2-2-2"}
        _, outs = revolutions(tbs)
        kept, rpm, _, _ = kept_and_speed(outs, tbs[0].timer_hz, 0.0)
        assert kept == 1.0 and sum(len(r) for r in outs) >= 14
        speeds.append(rpm)
    assert abs(speeds[0] / speeds[1] - 1.0) < 1e-4, speeds
    assert abs(speeds[0] / 2100.0 - 1.0) < 0.01, speeds
