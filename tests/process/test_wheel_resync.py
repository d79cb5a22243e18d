"""A missed or an extra tooth edge: the count resynchronises at the next gap, the revolution
count is kept, and exactly the revolutions that hold the fault are flagged.

Tooth times from closed-form kinematics with a speed ripple (``helpers.wheels.ripple_truth``)
on engines other than the simulator's default (a three-cylinder at 2400 rpm with a 1.5th-order
ripple, a six-cylinder at 900 rpm with a 3rd-order one), two tooth-0 positions, gap flags from
the interval ratio as the importer of a sampled pickup sets them; end to end, a four-cylinder
recorded with ``--source sim-teeth`` and processed, its cycles against the simulator's truth.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.wheels import ripple_truth, truth_blocks

from crankpress.acquire.sampled_edges import find_gaps, tooth_block
from crankpress.acquire.sim.ecu import ToothWheelConfig, tooth_times_from_truth
from crankpress.process.teeth import GAP_OFF, SLIP, teeth_init, teeth_reason, teeth_step
from crankpress.wheel import Wheel

TIMER_HZ = 80e6
#: (ripple order, mean speed rpm, ripple amplitude)
ENGINES = {"3cyl-2400": (1.5, 2400.0, 0.02), "6cyl-900": (3.0, 900.0, 0.01)}


def revolutions(ts, wheel, block=40):
    """Revolutions of the tooth times ``ts`` (s), gap flags from the interval ratio."""
    gap = find_gaps(ts, wheel=wheel)
    st, outs = teeth_init(wheel=wheel), []
    for a in range(0, ts.size, block):
        st, r = teeth_step(st, tooth_block(ts[a:a + block], gap[a:a + block], wheel=wheel, timer_hz=TIMER_HZ,
                                           first_tooth=a))
        if len(r):
            outs.append(r)
    return st, {k: np.concatenate([getattr(r, k) for r in outs]) for k in ("index", "valid", "mark_ticks")}, \
        dict(x for r in outs for x in r.reasons)


def stream(pattern, engine, tooth0_deg, revs=16):
    order, rpm, amp = ENGINES[engine]
    theta, t, w = ripple_truth(order, rpm, amp, revs=revs)
    return tooth_times_from_truth(truth_blocks(theta, t, w), ToothWheelConfig(pattern=pattern,
                                                                              first_tooth_deg=tooth0_deg))


@pytest.mark.parametrize("tooth0_deg", [47.0, 137.5])
@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize("pattern", ["60-2", "36-2-1", "36-2-2-2"])
def test_one_missed_or_extra_edge_costs_its_revolution(pattern, engine, tooth0_deg):
    """An edge missed (or one added halfway between two teeth) at every tooth of revolution 8 in
    turn: the revolution count is that of the clean stream, every kept revolution's teeth are the
    truth's (none shifted by a pitch), and only the revolution with the fault is flagged - two
    where the fault hides the gap itself (the tooth two before the gap missed: its doubled
    interval makes the gap's ratio 1.5; an edge inside the gap; tooth 0 missed, before which kept
    the revolution after it a pitch off), none when the tooth before the gap gave no edge (kept
    without it)."""
    wheel = Wheel.from_pattern(pattern)
    n = wheel.n_teeth
    ts, tooth = stream(pattern, engine, tooth0_deg)
    _, clean, reasons = revolutions(ts, wheel)
    assert clean["valid"].all() and not reasons
    # the clean marks are the truth's tooth times (ticks since the first tooth)
    ticks = np.floor(ts * TIMER_HZ).astype(np.int64) - np.floor(ts[0] * TIMER_HZ).astype(np.int64)
    first = int(np.searchsorted(ticks, clean["mark_ticks"][0, 0]))
    m = clean["index"].size
    assert tooth[first] == 0 and np.array_equal(clean["index"], np.arange(m))
    assert np.array_equal(clean["mark_ticks"], ticks[first + n * np.arange(m)[:, None] + np.arange(n)[None, :]])
    rev = 8
    i_rev = first + n * rev
    for kind in ("miss", "extra"):
        for p in range(n):
            i = i_rev + p
            t2 = np.delete(ts, i) if kind == "miss" else np.insert(ts, i + 1, 0.5 * (ts[i] + ts[i + 1]))
            st, out, why = revolutions(t2, wheel)
            where = f"{pattern} {engine} tooth 0 at {tooth0_deg} deg, {kind} edge at tooth {p}"
            assert np.array_equal(out["index"], clean["index"]), where  # the count is kept
            ok = out["valid"]
            assert np.array_equal(out["mark_ticks"][ok][:, :-1], clean["mark_ticks"][ok][:, :-1]), where
            last = out["mark_ticks"][ok][:, -1]
            assert np.all((last == clean["mark_ticks"][ok][:, -1]) | (last == -1)), where
            flagged = out["index"][~ok].tolist()
            if kind == "miss" and p == n - 1:
                expect = []  # the tooth before the gap gave no edge: kept without it
                assert st.missed_beside_gap == 1 and out["mark_ticks"][out["index"] == rev][0, -1] == -1, where
            elif kind == "miss" and p == 0:
                expect = [rev - 1, rev]  # tooth 0 gave no edge: both revolutions that share it
                assert why[rev - 1] == why[rev] and "tooth 0 gave no edge" in why[rev], (where, why)
            elif kind == "miss" and wheel.sync_tables.event[p] and p > 0:
                expect = [rev]  # a tooth after another gap gave no edge (36-2-1: its gap of one then looks like
                # the gap of two; before, the revolution was kept with 15 teeth a pitch off)
            elif kind == "miss" and p == n - 2 or kind == "extra" and p == n - 1:
                expect = [rev, rev + 1]  # the gap itself disturbed: the revolutions on both sides of it
            else:
                expect = [rev]
            assert flagged == expect, (where, flagged, why)


def test_far_gap_is_a_fault_not_a_resync():
    """A missed edge in the middle of a 60-2 revolution whose doubled interval passes for a gap
    (flag and ratio 2.02 agree, 29 teeth from the gap's place): the revolution is flagged with what
    was seen, not resynchronised on; the count goes on and the real gap confirms it."""
    wheel = Wheel.from_pattern("60-2")
    ts, tooth = stream("60-2", "3cyl-2400", 47.0)
    _, clean, _ = revolutions(ts, wheel)
    k = int(np.flatnonzero(tooth == 0)[0]) + 6 * 58 + 29  # tooth 29 of revolution 6
    pitch_s = ts[k + 1] - ts[k]
    t2 = np.delete(ts, k)
    t2[k:] += 0.02 * pitch_s  # the doubled interval into tooth 30 a little longer: above the gap threshold
    st, out, why = revolutions(t2, wheel)
    assert np.array_equal(out["index"], clean["index"])
    assert out["index"][~out["valid"]].tolist() == [6], why
    assert st.slips == 1  # once, at the real gap (one tooth early): not at the doubled interval
    ratio = float(why[6].split("ratio ")[1].split(" ")[0])
    assert ratio > 2.0 and why[6] == teeth_reason(GAP_OFF, 29, ratio, wheel=wheel)
    assert "the count goes on" in why[6]
    assert "resynchronised" in teeth_reason(SLIP, 3, 3.0, wheel=wheel)


def test_far_gap_seen_twice_resynchronises():
    """Five consecutive teeth lost from the stream without a sequence gap (more edges than
    MAX_RESYNC_SHIFT): the hole is a fault, and so is the first real gap after it (five teeth early);
    the next gap at that place confirms the shifted count. The revolution count is kept, only the
    two revolutions up to the confirming gap are flagged, and the teeth after it are the truth's."""
    wheel = Wheel.from_pattern("60-2")
    ts, tooth = stream("60-2", "6cyl-900", 137.5, revs=18)
    _, clean, _ = revolutions(ts, wheel)
    k = int(np.flatnonzero(tooth == 0)[0]) + 6 * 58 + 20
    st, out, why = revolutions(np.delete(ts, np.arange(k, k + 5)), wheel)
    assert np.array_equal(out["index"], clean["index"])
    assert out["index"][~out["valid"]].tolist() == [6, 7], why
    assert st.slips == 1
    later = out["index"] > 7
    assert out["valid"][later].all()
    assert np.array_equal(out["mark_ticks"][later], clean["mark_ticks"][later])


# ---- end to end: a recorded engine, one edge missed, `process`, cycles against the truth ----
FOUR_CYL = {"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.3, "n_cylinders": 4,
            "firing_tdc_deg": [0.0, 540.0, 180.0, 360.0]}


def _without_edge(raw, out, i):
    """``raw`` with tooth edge ``i`` (counted over the stream) missed, gap flags from the interval
    ratio (as a sampled pickup's importer sets them), the other messages as they were."""
    from crankpress.recording.blocks import ToothBlock
    from crankpress.recording.reader import open_recording
    from crankpress.recording.recorder import Recorder

    rec = open_recording(raw)
    msgs = [b for _, _, b in rec.iter_messages()]
    tbs = [b for b in msgs if isinstance(b, ToothBlock)]
    wheel, hz = tbs[0].wheel, tbs[0].timer_hz
    t = np.delete(np.concatenate([b.ticks.astype(np.int64) for b in tbs]) / hz, i)
    gap = find_gaps(t, wheel=wheel)
    cuts = np.searchsorted(t, [b.time_s for b in tbs[1:]])
    blocks = [tooth_block(t[a:b], gap[a:b], wheel=wheel, timer_hz=hz, first_tooth=int(a))
              for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [t.size]])) if b > a]
    with Recorder(out, rec.metadata) as w:
        for b in sorted([b for b in msgs if not isinstance(b, ToothBlock)] + blocks, key=lambda b: b.time_s):
            w.write(b)
    return float(t[i])


@pytest.mark.slow
@pytest.mark.parametrize("pattern, tooth, tooth0_deg, rpm", [("36-2-1", 5, 63.0, 1800), ("60-2", 0, 137.5, 1300),
                                                                   ("60-2", 29, 20.0, 2200)])
def test_missed_edge_end_to_end(tmp_path, pattern, tooth, tooth0_deg, rpm):
    """A four-cylinder on a 36-2-1 wheel (an edge missed after tooth 5: before, the count lost its
    sync and started again from revolution 0) and on a 60-2 wheel (tooth 29 missed at 2200 rpm: its
    doubled interval passed for a gap and the revolution vanished from the count; tooth 0 missed,
    which the kernel test shows kept a pitch off before): every cylinder-cycle more than
    3.5 revolutions from the missed edge is kept with the clean run's figures, at most 12 of the
    ~31 are lost (measured 6-9), and every kept one matches the simulator's truth."""
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.cli import main
    from crankpress.recording.reader import open_recording

    bed = tmp_path / "bed.toml"
    bed.write_text(SimConfig().replace(engine=FOUR_CYL, crank_train={"j0_kg_m2": 0.14}).to_toml())
    raw = tmp_path / "raw.mcap"
    assert main(["record", "--source", "sim-teeth", "--crank-wheel", pattern, "--first-tooth-deg", str(tooth0_deg),
                 "--config", str(bed), "--rpm", str(rpm), "--load", "30", "--cycles", "12", "--seed", "3",
                 "-o", str(raw), "-q"]) == 0
    tbs = open_recording(raw).blocks("/raw/teeth/crank")
    ts = np.concatenate([b.ticks.astype(np.int64) for b in tbs]) / tbs[0].timer_hz
    _, clean_revs, _ = revolutions(ts, Wheel.from_pattern(pattern))
    n = Wheel.from_pattern(pattern).n_teeth
    first = int(np.searchsorted(ts * tbs[0].timer_hz - np.floor(ts[0] * tbs[0].timer_hz) - 1,
                                clean_revs["mark_ticks"][0, 0]))
    i = first + 9 * n + tooth  # revolution 9 of the 24
    bad = tmp_path / "bad.mcap"
    t_hole = _without_edge(raw, bad, i)
    for name in ("raw", "bad"):
        assert main(["process", str(tmp_path / f"{name}.mcap"), "-o", str(tmp_path / f"{name}_p.mcap"), "-q"]) == 0
    truth = open_recording(raw).blocks("/truth/cycles")
    rev_s = 60.0 / rpm

    def cycles(name):
        return {(m.cylinder, round(m.time_s, 3)): m for m in open_recording(tmp_path / f"{name}_p.mcap").blocks(
            "/derived/cycles")}

    clean, kept = cycles("raw"), cycles("bad")
    far = {k: m for k, m in clean.items() if abs(m.time_s - t_hole) > 3.5 * rev_s}
    assert len(far) >= 18 and set(far) <= set(kept), sorted(set(far) - set(kept))
    for k, m in far.items():  # the clean run's figures (the tooth times re-latched: within a tick)
        assert abs(kept[k].pmax_bar / m.pmax_bar - 1.0) < 1e-6 and abs(kept[k].theta_pmax_deg - m.theta_pmax_deg) < 1e-3
    assert len(clean) - len(kept) <= 4 * 3, (len(clean), len(kept))
    for m in kept.values():
        tr = [c for c in truth if c.cylinder == m.cylinder and abs(c.time_s - m.time_s) < 2e-3]
        assert len(tr) == 1
        assert abs(m.pmax_bar / tr[0].pmax_bar - 1.0) < 2e-3 and abs(m.theta_pmax_deg - tr[0].theta_pmax_deg) < 0.1, \
            (m.cylinder, m.time_s, m.pmax_bar, tr[0].pmax_bar, m.theta_pmax_deg, tr[0].theta_pmax_deg)
