"""The production-wheel path (60-2): sync, fault flagging, tooth-angle learning, kinematics.

The simulated wheel (:mod:`crankpress.acquire.sim.ecu`) has perfect teeth, so the learning
tests put the teeth at ``nominal + pattern[p]`` with a known pattern (the same cubic
Hermite on the truth grid as the SimEcu). ``PYTHONPATH=tests python tests/process/test_process_teeth.py`` prints
the accuracy table of docs/processing.md.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from helpers.teeth import TIMER_HZ, WHEEL, tooth_blocks, tooth_times, wheel_pattern_deg

from crankpress.acquire.can_stream import ToothStreamDecoder
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.calibration import CalibrationError
from crankpress.process.kinematics import kinematics_flush, kinematics_step
from crankpress.process.order_filter import order_filter_sos
from crankpress.process.teeth import _sync_teeth, teeth_init, teeth_step, tooth_kinematics_init
from crankpress.process.tooth_calibration import ToothCalibration, learn_tooth_angles
from crankpress.recording.blocks import ToothBlock, TruthKinematics

# ---- helpers --------------------------------------------------------------------------






def revolutions_of(blocks):
    st, outs = teeth_init(), []
    for b in blocks:
        st, r = teeth_step(st, b)
        if len(r):
            outs.append(r)
    return st, outs


def cat(outs, name):
    return np.concatenate([getattr(r, name) for r in outs])


def reasons(outs):
    return dict(x for r in outs for x in r.reasons)


def grids_of(outs, cal):
    ks, g = tooth_kinematics_init(cal, timer_hz=TIMER_HZ), []
    for r in outs:
        ks, o = kinematics_step(ks, r)
        g += o
    return g + kinematics_flush(ks)[1]


# ---- fixtures -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pattern():
    return wheel_pattern_deg()


@pytest.fixture(scope="module")
def coast():
    return list(SimTestBed(mode="coast_down", seed=0).blocks())


@pytest.fixture(scope="module")
def steady():
    """1000 rpm 10 Nm, 24 cycles: truth blocks."""
    return list(SimTestBed(speed_rpm=1000, load_nm=10, cycles=24, seed=0).blocks())


@pytest.fixture(scope="module")
def clean(steady):
    t, pos = tooth_times(steady)
    return t, pos


# ---- sync -----------------------------------------------------------------------------
def test_sync_on_can_stream_1500rpm():
    from helpers.can_logs import CLASSIC, ecu, of
    sim = ecu(False)  # 1500 rpm, 24-bit timer starting 0.5 s before its wrap
    dec = ToothStreamDecoder(CLASSIC)
    blocks = []
    for m in sim.frames():
        blocks += dec.feed_message(m)
    blocks = of(blocks + dec.finish(), ToothBlock)
    st, outs = revolutions_of(blocks)
    valid = cat(outs, "valid")
    assert valid.all() and not reasons(outs)
    # the first tooth 0 with two teeth before it is where the sync starts
    k0 = int(np.nonzero((sim.position == 0) & (np.arange(sim.position.size) >= 2))[0][0])
    n_full = (sim.position.size - k0 - 1) // 58
    assert np.array_equal(cat(outs, "index"), np.arange(n_full))
    ticks = np.round((sim.t_s - sim.t_s[0]) * 1e7)  # ticks since the first tooth (+-1 floor)
    marks = cat(outs, "mark_ticks")
    expect = ticks[k0:k0 + 58 * n_full].reshape(n_full, 58)
    assert np.max(np.abs(marks - expect)) <= 1
    assert np.all(cat(outs, "end_ticks")[:-1] == cat(outs, "start_ticks")[1:])


def test_no_sync_without_agreeing_gap(clean):
    t, pos = clean
    st, outs = revolutions_of(tooth_blocks(t, pos, gap=np.zeros(pos.size)))  # no flags at all
    assert not st.synced and not outs


# ---- faults flag exactly the affected revolutions -------------------------------------
def _first_sync(pos):
    return int(np.nonzero((pos == 0) & (np.arange(pos.size) >= 2))[0][0])


def test_lost_tooth_flags_exactly_its_revolution(clean):
    t, pos = clean
    k0 = _first_sync(pos)
    _, ref = revolutions_of(tooth_blocks(t, pos))
    lost = k0 + 5 * 58 + 20  # tooth 20 of revolution 5
    _, outs = revolutions_of(tooth_blocks(t, pos, drop=[lost, lost + 1]))
    assert np.array_equal(cat(outs, "index"), cat(ref, "index"))
    assert np.nonzero(~cat(outs, "valid"))[0].tolist() == [5]
    assert reasons(outs) == {5: "2 teeth lost (sequence gap)"}
    ok = cat(outs, "valid")
    assert np.array_equal(cat(outs, "mark_ticks")[ok], cat(ref, "mark_ticks")[ok])
    # losing a tooth 0 touches both revolutions that share it
    _, outs = revolutions_of(tooth_blocks(t, pos, drop=[k0 + 8 * 58]))
    assert np.nonzero(~cat(outs, "valid"))[0].tolist() == [7, 8]
    # losing more than a revolution: every revolution touched is reported, none skipped
    _, outs = revolutions_of(tooth_blocks(t, pos, drop=range(k0 + 3 * 58 + 10, k0 + 5 * 58 + 4)))
    assert np.array_equal(cat(outs, "index"), cat(ref, "index"))
    assert np.nonzero(~cat(outs, "valid"))[0].tolist() == [3, 4, 5]


def test_wrong_gap_flags_exactly_its_revolution(clean):
    t, pos = clean
    k0 = _first_sync(pos)
    gap = (pos == 0).astype(np.uint8)
    g1 = gap.copy()
    g1[k0 + 7 * 58 + 30] = 1  # spurious flag on tooth 30 of revolution 7
    _, outs = revolutions_of(tooth_blocks(t, pos, gap=g1))
    assert np.nonzero(~cat(outs, "valid"))[0].tolist() == [7]
    assert "gap flag at tooth 30" in reasons(outs)[7]
    g2 = gap.copy()
    g2[k0 + 9 * 58] = 0  # flag missing at the gap closing revolution 8 / opening 9
    _, outs = revolutions_of(tooth_blocks(t, pos, gap=g2))
    assert np.nonzero(~cat(outs, "valid"))[0].tolist() == [8, 9]
    # a timer glitch (one tooth late by a third of a pitch): the interval ratios disagree
    t3 = t.copy()
    i = k0 + 4 * 58 + 12
    t3[i] += 0.35 * (t[i + 1] - t[i])
    _, outs = revolutions_of(tooth_blocks(t3, pos))
    assert np.nonzero(~cat(outs, "valid"))[0].tolist() == [4]
    assert reasons(outs)[4].startswith("tooth glitch")


def test_slipped_count_resynchronises(clean):
    t, pos = clean
    k0 = _first_sync(pos)
    # the device misses a physical edge (tooth 40 of revolution 6): all later sequence
    # numbers shift by one; the count finds the gap one tooth early and resynchronises
    miss = k0 + 6 * 58 + 40
    keep = np.arange(t.size) != miss
    st, outs = revolutions_of(tooth_blocks(t[keep], pos[keep]))
    bad = np.nonzero(~cat(outs, "valid"))[0].tolist()
    assert bad == [6] and st.slips == 1
    assert reasons(outs)[6].startswith("interval ratio 2.02 at tooth 40")  # the first fault found
    _, ref = revolutions_of(tooth_blocks(t, pos))
    assert np.array_equal(cat(outs, "index"), cat(ref, "index"))  # revolution count kept
    later = cat(ref, "index") > 6
    assert np.array_equal(cat(outs, "mark_ticks")[later], cat(ref, "mark_ticks")[later])


def test_extra_edge_resynchronises(clean):
    t, pos = clean
    k0 = _first_sync(pos)
    i = k0 + 6 * 58 + 40  # a spurious edge between teeth 40 and 41 of revolution 6
    st, outs = revolutions_of(tooth_blocks(np.insert(t, i + 1, 0.5 * (t[i] + t[i + 1])),
                                           np.insert(pos, i + 1, -1)))
    assert np.nonzero(~cat(outs, "valid"))[0].tolist() == [6] and st.slips == 1
    _, ref = revolutions_of(tooth_blocks(t, pos))
    assert np.array_equal(cat(outs, "index"), cat(ref, "index"))
    later = cat(ref, "index") > 6
    assert np.array_equal(cat(outs, "mark_ticks")[later], cat(ref, "mark_ticks")[later])


# ---- chunk-size invariance and the kernel ---------------------------------------------
def test_random_splits_bit_identical(clean):
    t, pos = clean
    drop = [_first_sync(pos) + 300, _first_sync(pos) + 301]
    _, one = revolutions_of(tooth_blocks(t, pos, sizes=10**9, drop=drop))
    g_one = grids_of(one, None)
    for seed in range(3):
        _, outs = revolutions_of(tooth_blocks(t, pos, sizes=np.random.default_rng(seed), drop=drop))
        for name in ("index", "start_ticks", "end_ticks", "mark_ticks", "valid", "n_marks"):
            assert np.array_equal(cat(outs, name), cat(one, name)), name
        assert reasons(outs) == reasons(one)
        g = grids_of(outs, None)
        for name in ("t_s", "omega_raw_rad_s", "alpha_raw_rad_s2", "omega_rad_s", "alpha_rad_s2"):
            assert np.array_equal(np.concatenate([x.__dict__[name] for x in g]),
                                  np.concatenate([x.__dict__[name] for x in g_one])), name


def test_kernel_against_plain_python_and_reference(clean):
    t, pos = clean
    k0 = _first_sync(pos)
    gap = (pos == 0).astype(np.uint8)
    gap[k0 + 3 * 58 + 9] = 1
    keep = np.ones(t.size, bool)
    keep[[k0 + 100, k0 + 101, k0 + 600]] = False
    seq = np.nonzero(keep)[0].astype(np.int64)
    ticks = np.floor(t[keep] * TIMER_HZ).astype(np.int64)
    outs = []
    for fn in (_sync_teeth, getattr(_sync_teeth, "py_func", _sync_teeth)):
        st = teeth_init()
        c, cx, row = st.carry.copy(), np.zeros(1), st.row.copy()
        cap = seq.size // 58 + 3
        arrs = [np.empty(cap, np.int64) for _ in range(3)] + [np.empty(cap, np.int64) for _ in range(2)]
        xr, n_have, marks = np.empty(cap), np.empty(cap, np.int64), np.full((cap, 58), -1, np.int64)
        m = fn(seq, ticks, gap[keep], 2, 2.0, 1.5, c, cx, row, *arrs, xr, n_have, marks)
        outs.append([a[:m] for a in arrs] + [xr[:m], n_have[:m], marks[:m]])
    for a, b in zip(*outs):
        assert np.array_equal(a, b)
    # independent reference: revolutions are fixed blocks of 58 sequence numbers
    index, start, stop, code, p, xr, n_have, marks = outs[0]
    n = index.size
    expect_bad = {3, (100 + 0) // 58, 101 // 58, 600 // 58}
    assert set(np.nonzero(code)[0].tolist()) == expect_bad
    full = np.floor(t[k0:k0 + 58 * n] * TIMER_HZ).astype(np.int64).reshape(n, 58)
    ok = code == 0
    assert np.array_equal(marks[ok], full[ok])
    lost_per_rev = np.bincount(np.array([100, 101, 600]) // 58, minlength=n)[:n]
    assert np.array_equal(n_have, 58 - lost_per_rev)


# ---- tooth-angle learning -------------------------------------------------------------
def _rel_residual(cal, pattern):
    res = cal.error_deg - pattern
    return float(np.sqrt(np.mean(res**2)) / np.sqrt(np.mean(pattern**2)))


def test_learning_from_coast_down_recovers_pattern(coast, pattern):
    _, outs = revolutions_of(tooth_blocks(*tooth_times(coast, pattern)))
    cal = learn_tooth_angles(outs, TIMER_HZ, method="coast_down", source="coast")
    assert cal.revolutions_used >= 6
    assert _rel_residual(cal, pattern) <= 0.10  # measured 0.24 %
    assert _rel_residual(cal, pattern) <= 0.01
    assert abs(float(np.sum(np.diff(cal.tooth_deg, append=cal.tooth_deg[0] + 360)) - 360)) < 1e-9
    # without the pattern the learned table stays nominal
    _, outs = revolutions_of(tooth_blocks(*tooth_times(coast, None)))
    assert np.sqrt(np.mean(learn_tooth_angles(outs, TIMER_HZ).error_deg**2)) < 5e-4


def test_learning_from_overrun_recovers_pattern(pattern):
    """Overrun stand-in: the engine motored without combustion (see docs)."""
    cfg = SimConfig().replace(combustion={"heat_release_efficiency": 0.0})
    bed = SimTestBed(cfg, speed_rpm=2000, load_nm=-18.0, cycles=40, seed=1)
    _, outs = revolutions_of(tooth_blocks(*tooth_times(list(bed.blocks()), pattern)))
    cal = learn_tooth_angles(outs, TIMER_HZ, method="overrun")
    assert cal.revolutions_used % 2 == 0 and cal.extra["whole_cycles"]
    assert _rel_residual(cal, pattern) <= 0.10  # measured 5.6 % at 2000 rpm (138 % at 1000 rpm)


def test_learning_needs_revolutions(clean):
    t, pos = clean
    _, outs = revolutions_of(tooth_blocks(t[:58 * 3], pos[:58 * 3]))
    with pytest.raises(CalibrationError, match="usable revolutions"):
        learn_tooth_angles(outs, TIMER_HZ)


def test_calibration_json_roundtrip(tmp_path, pattern):
    cal = ToothCalibration(np.arange(58) * 6.0 + pattern, method="coast_down", source="x",
                           revolutions_used=9)
    p = tmp_path / "teeth.json"
    cal.save(p)
    back = ToothCalibration.load(p)
    assert np.array_equal(back.tooth_deg, cal.tooth_deg) and back.method == "coast_down"
    with pytest.raises(FileExistsError):
        cal.save(p)
    p.write_text(p.read_text().replace("tooth_calibration", "encoder_calibration"))
    with pytest.raises(CalibrationError, match="not a crankpress tooth calibration"):
        ToothCalibration.load(p)


# ---- kinematics at tooth resolution against the truth ---------------------------------
def accuracy(truth_blocks, error_deg, cal):
    """Filtered speed / acceleration on the 6 deg grid against the truth through the same
    filter (truth taken on the 6 deg grid, sosfiltfilt of the 60-per-revolution order filter).
    Returns (speed corr, speed RMS error rad/s, accel corr, accel RMS error / accel RMS)."""
    t, pos = tooth_times(truth_blocks, error_deg)
    _, outs = revolutions_of(tooth_blocks(t, pos))
    g = grids_of(outs, cal)
    theta = np.concatenate([x.theta_deg for x in g])
    w = np.concatenate([x.omega_rad_s for x in g])
    a = np.concatenate([x.alpha_rad_s2 for x in g])
    tk = [b for b in truth_blocks if isinstance(b, TruthKinematics)]
    th_t = np.concatenate([b.theta0_deg + np.arange(len(b)) for b in tk])
    t_t = np.concatenate([b.t_s for b in tk])
    # wheel frame -> convention frame: revolution 0 starts at the first synchronised tooth 0
    th0 = np.interp(t[_first_sync(pos)], t_t, th_t)
    th0 = WHEEL.first_tooth_deg + 360.0 * np.round((th0 - WHEEL.first_tooth_deg) / 360.0)
    sel = np.arange(int((WHEEL.first_tooth_deg - th_t[0]) % 6), th_t.size, 6)
    sos = order_filter_sos(60)
    w_ref = scipy.signal.sosfiltfilt(sos, np.concatenate([b.omega_rad_s for b in tk])[sel])
    a_ref = scipy.signal.sosfiltfilt(sos, np.concatenate([b.alpha_rad_s2 for b in tk])[sel])
    j = np.round((theta + th0 - th_t[sel[0]]) / 6.0).astype(int)
    keep = (theta > 1000) & (theta < theta[-1] - 1000)
    w, a, w_ref, a_ref = w[keep], a[keep], w_ref[j[keep]], a_ref[j[keep]]
    return (float(np.corrcoef(w, w_ref)[0, 1]), float(np.sqrt(np.mean((w - w_ref) ** 2))),
            float(np.corrcoef(a, a_ref)[0, 1]),
            float(np.sqrt(np.mean((a - a_ref) ** 2)) / np.sqrt(np.mean(a_ref**2))))


def test_speed_against_truth(steady, coast, pattern):
    _, outs = revolutions_of(tooth_blocks(*tooth_times(coast, pattern)))
    cal = learn_tooth_angles(outs, TIMER_HZ)
    wc, we, ac, ae = accuracy(steady, pattern, cal)
    assert wc > 0.9999 and we < 0.05  # rad/s; measured 0.02 (mean speed 104.7 rad/s)
    assert ac > 0.999 and ae < 0.05  # measured 1.0000 / 0.9 %
    wc0, we0, ac0, ae0 = accuracy(steady, pattern, None)  # same wheel, nominal angles
    assert we0 > 5 * we and ac0 < 0.9


if __name__ == "__main__":  # the table of docs/processing.md
    err = wheel_pattern_deg()
    coast_b = list(SimTestBed(mode="coast_down", seed=0).blocks())
    cal_c = learn_tooth_angles(revolutions_of(tooth_blocks(*tooth_times(coast_b, err)))[1], TIMER_HZ)
    print(f"coast-down: {cal_c.revolutions_used} revolutions, residual {100 * _rel_residual(cal_c, err):.2f} % "
          f"of the pattern RMS {np.sqrt(np.mean(err**2)):.3f} deg")
    cfg = SimConfig().replace(combustion={"heat_release_efficiency": 0.0})
    for rpm, load in ((1000, -15.0), (2000, -18.0)):
        mot = list(SimTestBed(cfg, speed_rpm=rpm, load_nm=load, cycles=60, seed=1).blocks())
        outs = revolutions_of(tooth_blocks(*tooth_times(mot, err)))[1]
        for whole in (True, False):
            c = learn_tooth_angles(outs, TIMER_HZ, method="overrun", whole_cycles=whole)
            print(f"motored {rpm} rpm, whole cycles {whole}: {c.revolutions_used} revolutions, "
                  f"residual {100 * _rel_residual(c, err):.1f} %")
    bed = list(SimTestBed(speed_rpm=1000, load_nm=10, cycles=400, seed=0).blocks())
    print("| wheel | tooth angles | speed corr | speed RMS error (rad/s) | accel corr | accel RMS error (% of RMS) |")
    print("|---|---|---|---|---|---|")
    for wheel, e, name, c in (("perfect", None, "nominal", None), ("pattern", err, "learned (coast-down)", cal_c),
                              ("pattern", err, "nominal (not learned)", None)):
        wc, we, ac, ae = accuracy(bed, e, c)
        print(f"| {wheel} | {name} | {wc:.5f} | {we:.4f} | {ac:.4f} | {100 * ae:.2f} |")
