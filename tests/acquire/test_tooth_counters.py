"""A production crank wheel latched by a DAQ counter (``[counters.crank]``): TDMS, MDF4 and CSV channels of
counter ticks, one value per tooth edge, imported to the tooth blocks an edge list of the same edge times
gives, and processed on the tooth path against the simulator's truth.

The runs are not the simulator's default: a 36-2-1 wheel on a four-cylinder at 2600 rpm (tooth 0 41 deg
after the firing TDC of cylinder 1) and a 60-2 wheel on a six-cylinder at 1500 rpm (tooth 0 at 113.7 deg),
the counter free-running (its value at the ADC's start trigger stated), wrapping its 32 bits mid-capture.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest
from helpers.tooth_counters import (
    latched,
    mapping,
    simulate,
    write_csv,
    write_edge_list,
    write_mf4,
    write_tdms,
)

from crankpress.acquire.sampled_edges import _ticks
from crankpress.cli import main
from crankpress.process.teeth import teeth_init, teeth_step
from crankpress.process.tooth_map import origin_ticks
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording

pytest.importorskip("nptdms")

#: name -> (wheel, engine, rpm, load N m, cycles, tooth 0 after the firing TDC of cylinder 1, deg)
RUNS = {"36-2-1": ("36-2-1", "four", 2600.0, 20.0, 16, 41.0), "60-2": ("60-2", "six", 1500.0, 30.0, 10, 113.7)}


def _run(name):
    wheel, engine, rpm, load, cycles, first = RUNS[name]
    return simulate(wheel, engine, rpm=rpm, load_nm=load, cycles=cycles, seed=5, first_tooth_deg=first)


def _wrapping_trigger(run):
    """A counter value at the trigger that makes the 32-bit counter wrap halfway through the teeth."""
    return (1 << 32) - int(run.ticks[run.ticks.size // 2])


def _import(tmp_path, stem, data_path, mapping_text, capsys=None):
    (tmp_path / f"{stem}.toml").write_text(mapping_text)
    if capsys is not None:
        capsys.readouterr()
    out = tmp_path / f"{stem}.mcap"
    assert main(["import", str(data_path), "--map", str(tmp_path / f"{stem}.toml"), "-o", str(out), "-q"]) == 0
    return open_recording(out)


def _teeth(rec):
    """Every field of the recording's tooth blocks, block by block."""
    return [(b.channel, b.timer_hz, b.bits, b.first_tooth, b.ticks.tolist(), b.gap.tolist(), b.teeth, b.missing,
             b.time_s, b.pattern) for b in rec.blocks("/raw/teeth/crank")]


def _edge_list(tmp_path, stem, rise, fall=None, wheel_keys="falling = false\n"):
    write_edge_list(tmp_path / f"{stem}.csv", rise, fall)
    return _import(tmp_path, stem, tmp_path / f"{stem}.csv",
                   f'[csv]\ntime_column = "Time [s]"\n[edges.crank]\ncolumn = "crank"\ntimer_hz = 80e6\n{wheel_keys}')


# ---- the same edges as ticks and as an edge list: bit-identical tooth blocks ---------------------------
@pytest.mark.parametrize("name", list(RUNS))
def test_tooth_ticks_of_tdms_mdf_and_csv_give_the_edge_lists_tooth_blocks(tmp_path, capsys, name):
    run = _run(name)
    trigger = _wrapping_trigger(run)
    ticks = latched(run.ticks, trigger)
    assert np.any(np.diff(ticks.astype(np.int64)) < 0)  # the counter wraps inside the capture
    counters = f"trigger_ticks = {trigger}\n"
    tdms = _import(tmp_path, "t", write_tdms(tmp_path / "t.tdms", run, ticks), mapping("tdms", run, counters=counters),
                   capsys)
    said = capsys.readouterr().out
    assert f"counters.crank: {run.pattern} wheel (detected)" in said
    assert "counters.crank: 0 edges dropped in 0 glitches" in said
    edge_list = _edge_list(tmp_path, "e", run.ticks)
    assert edge_list.metadata["csv"]["edges"]["crank"]["wheel"] == run.pattern
    want = _teeth(edge_list)
    assert _teeth(tdms) == want  # bit for bit, block for block
    # the simulator's own tooth ticks (80 MHz since ADC sample 0), kept exactly
    np.testing.assert_array_equal(np.concatenate([b.ticks for b in tdms.blocks("/raw/teeth/crank")]),
                                  np.concatenate([b.ticks for b in run.teeth]))
    assert tdms.metadata["source"]["kind"] == "tooth_wheel"
    crank = tdms.metadata["sensors"]["counters"]["crank"]
    assert crank["wheel"] == run.pattern and crank["wheel_from"] == "detected" and crank["glitches_dropped"] == 0
    assert tdms.metadata["sensors"]["counters"]["trigger_ticks"] == trigger
    assert len(tdms.blocks("/raw/adc")) > 0

    pytest.importorskip("asammdf")
    mdf = _import(tmp_path, "m", write_mf4(tmp_path / "m.mf4", run, ticks, run.ticks / 80e6),
                  mapping("mdf", run, counters=counters))
    assert _teeth(mdf) == want
    csv = _import(tmp_path, "c", write_csv(tmp_path / "c.csv", run, ticks), mapping("csv", run, counters=counters))
    assert _teeth(csv) == want


def test_a_24_bit_counter_wrapping_every_0_2_s_gives_the_same_tooth_blocks(tmp_path):
    """A narrower counter (``bits = 24``: it wraps every 0.21 s at 80 MHz, several times in the run): its
    ticks unwrapped from the trigger, the blocks' ticks 32-bit as for any tooth counter."""
    run = _run("36-2-1")
    ticks = latched(run.ticks, 12_345_678, bits=24)
    assert np.sum(np.diff(ticks.astype(np.int64)) < 0) >= 3
    rec = _import(tmp_path, "n", write_tdms(tmp_path / "n.tdms", run, ticks),
                  mapping("tdms", run, "bits = 24\n", counters="trigger_ticks = 12345678\n"))
    assert _teeth(rec) == _teeth(_edge_list(tmp_path, "e", run.ticks))


def test_a_period_counter_gives_the_same_tooth_blocks(tmp_path):
    run = _run("60-2")
    periods = np.diff(np.concatenate([[0], run.ticks])).astype(np.uint32)  # the first opens at the trigger
    rec = _import(tmp_path, "p", write_tdms(tmp_path / "p.tdms", run, periods),
                  mapping("tdms", run, 'kind = "period"\nfirst_edge_ticks = 0\nwheel = "60-2"\n'))
    assert _teeth(rec) == _teeth(_edge_list(tmp_path, "e", run.ticks))
    assert rec.metadata["sensors"]["counters"]["crank"]["wheel_from"] == "mapping"
    # a counter armed 1234 ticks after the trigger: every edge that much later
    rec = _import(tmp_path, "q", write_tdms(tmp_path / "q.tdms", run, periods),
                  mapping("tdms", run, 'kind = "period"\nfirst_edge_ticks = 1234\n'))
    got = np.concatenate([b.ticks for b in rec.blocks("/raw/teeth/crank")]).astype(np.int64)
    np.testing.assert_array_equal(got, run.ticks + 1234)


def test_double_edges_are_dropped_counted_and_marked_as_in_an_edge_list(tmp_path, capsys):
    """A bounce latched 3 us after every 40th tooth edge: dropped (glitch_us defaults to 10 us, as for
    an edge list's teeth), each counted and a ``glitch`` marker on /raw/teeth/crank; the tooth blocks
    are those of the clean edges, and those of an edge list with the same bounces."""
    run = _run("36-2-1")
    bounce = run.ticks[39::40] + 240  # 3 us at 80 MHz
    dirty = np.sort(np.concatenate([run.ticks, bounce]))
    trigger = 4_000_000_000
    rec = _import(tmp_path, "g", write_tdms(tmp_path / "g.tdms", run, latched(dirty, trigger)),
                  mapping("tdms", run, counters=f"trigger_ticks = {trigger}\n"), capsys)
    said = capsys.readouterr().out
    assert f"counters.crank: {bounce.size} edges dropped in {bounce.size} glitches" in said
    assert rec.metadata["sensors"]["counters"]["crank"]["glitches_dropped"] == bounce.size > 5
    marks = [m for m in rec.blocks("/events") if isinstance(m, B.Marker) and m.kind == "glitch"]
    assert len(marks) == bounce.size and {m.topic for m in marks} == {"/raw/teeth/crank"}
    np.testing.assert_allclose([m.time_s for m in marks], run.ticks[39::40] / 80e6, rtol=0, atol=1e-12)
    clean = _teeth(_edge_list(tmp_path, "e", run.ticks))
    assert _teeth(rec) == clean
    fall = np.concatenate([run.ticks + 20_000, bounce - 120])  # rise, fall 1.5 us later, rise again
    assert _teeth(_edge_list(tmp_path, "f", dirty, fall)) == clean


def test_a_stated_wheel_the_ticks_contradict_is_refused(tmp_path, capsys):
    run = _run("36-2-1")
    write_tdms(tmp_path / "w.tdms", run, latched(run.ticks, 0))
    (tmp_path / "w.toml").write_text(mapping("tdms", run, 'wheel = "36-1"\n'))
    assert main(["import", str(tmp_path / "w.tdms"), "--map", str(tmp_path / "w.toml"), "-o",
                 str(tmp_path / "w.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "w.tdms: counters.crank: the mapping says 36-1, the data show 36-2-1" in err
    assert 'Set wheel = "36-2-1"' in err and "check that the channel is this wheel's counter" in err


@pytest.mark.parametrize("data, what", [
    (lambda v: v.astype(np.float64) / 80e6, "float64, expected unsigned integer counter ticks"),
    (lambda v: v.astype(np.int64) - 10**6, "value -"),
])
def test_counter_data_that_are_not_ticks_are_refused(tmp_path, capsys, data, what):
    """Times in s instead of ticks; signed values below 0 (a counter read as signed, a trigger taken off)."""
    run = _run("60-2")
    write_tdms(tmp_path / "x.tdms", run, data(run.ticks))
    (tmp_path / "x.toml").write_text(mapping("tdms", run, "bits = 32\n"))
    assert main(["import", str(tmp_path / "x.tdms"), "--map", str(tmp_path / "x.toml"), "-o",
                 str(tmp_path / "x.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "x.tdms: counters.crank" in err and what in err and "'Counters'/'crank'" in err


def test_non_integer_ticks_in_a_csv_column_are_refused(tmp_path, capsys):
    run = _run("60-2")
    write_csv(tmp_path / "c.csv", run, run.ticks)
    text = (tmp_path / "c.csv").read_text().splitlines()
    text[5] = text[5][:-1] + ".5"  # a tick of x.5
    (tmp_path / "c.csv").write_text("\n".join(text) + "\n")
    (tmp_path / "c.toml").write_text(mapping("csv", run))
    assert main(["import", str(tmp_path / "c.csv"), "--map", str(tmp_path / "c.toml"), "-o",
                 str(tmp_path / "c.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "c.csv: line 6: counters.crank: column 'crank ticks' holds 26584.5" in err and "whole numbers" in err


@pytest.mark.parametrize("extra, what", [
    ('[edges.crank]\ncolumn = "crank"\n', "the crank wheel is mapped twice, as [counters.crank] and [edges.crank]"),
    ('[sampled.crank]\ncolumn = "crank"\n', "the crank wheel is mapped twice, as [counters.crank] and [sampled.crank]"),
    ('[counters.rev]\ncolumn = "rev"\n', "[counters.crank] (a tooth wheel) and [counters.rev] (an encoder)"),
    ('[counters.cam]\ncolumn = "cam"\n', "counter role must be rev or deg (an encoder's trains), crank"),
])
def test_a_crank_counter_mapped_beside_another_crank_signal_is_refused(tmp_path, capsys, extra, what):
    run = _run("60-2")
    write_csv(tmp_path / "c.csv", run, run.ticks)
    (tmp_path / "c.toml").write_text(mapping("csv", run) + extra)
    assert main(["import", str(tmp_path / "c.csv"), "--map", str(tmp_path / "c.toml"), "-o",
                 str(tmp_path / "c.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "c.toml" in err and what in err


def test_whole_ticks_read_back_from_their_times():
    """``k / timer_hz`` read back is tick ``k``: a plain floor made 6.5 % of them ``k - 1`` at 80 MHz
    (both the importers' ticks and the tooth path's origin)."""
    k = np.arange(-10**6, 10**6, 7, dtype=np.int64) * 997 + (1 << 31)
    for hz in (80e6, 100e6, 13e6):
        np.testing.assert_array_equal(_ticks(k / hz, hz, 32), k % (1 << 32))
        assert all(origin_ticks(float(x) / hz, hz) == int(x) for x in k[::50])
    # between ticks it stays the floor (an interpolated edge time)
    np.testing.assert_array_equal(_ticks((k + 0.999) / 80e6, 80e6, 32), k % (1 << 32))
    assert origin_ticks(-0.3 / 80e6, 80e6) == -1


# ---- processing on the tooth path, against the truth ----------------------------------------------------
def _cycles_vs_truth(path, run):
    metrics = [b for b in open_recording(path).blocks("/derived/cycles") if isinstance(b, B.CycleMetrics)]
    pairs = []
    for m in metrics:
        cands = [t for t in run.truth_cycles if t.cylinder == m.cylinder and abs(t.time_s - m.time_s) < 2e-3]
        if cands and np.isfinite(m.imep_net_bar):
            pairs.append((m, cands[0]))
    imep = np.array([m.imep_net_bar / t.imep_net_bar - 1.0 for m, t in pairs])
    pmax = np.array([m.pmax_bar / t.pmax_bar - 1.0 for m, t in pairs])
    angle = np.array([m.theta_pmax_deg - t.theta_pmax_deg for m, t in pairs])
    return len(metrics), pairs, imep, pmax, angle


def _speed_vs_truth(path, run):
    kin = open_recording(path).blocks("/derived/kinematics")
    t = np.concatenate([k.t_s for k in kin])
    w = np.concatenate([k.omega_rad_s for k in kin])
    w_true = np.interp(t, run.truth[1], run.truth[2])
    return w.mean() / w_true.mean() - 1.0, float(np.sqrt(np.mean((w / w_true - 1.0) ** 2)))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RUNS))
def test_tooth_counter_imports_process_to_the_truth(tmp_path, capsys, name):
    """Free-running counter (32-bit wrap mid-capture, its teeth starting 20 ms before the trigger):
    ``process`` on the tooth path gives every cylinder's net IMEP, Pmax and its angle and the crank
    speed of the simulator's truth; a missing tooth edge costs its revolution and nothing else."""
    run = _run(name)
    skip = 400  # the ADC is triggered 400 samples into the run: teeth latched before it get t < 0
    t0 = skip * 80_000_000 // int(run.sample_rate_hz)
    moved = dataclasses.replace(run, codes=run.codes[skip:], ticks=run.ticks - t0,
                                truth_cycles=tuple(dataclasses.replace(c, time_s=c.time_s - t0 / 80e6)
                                                   for c in run.truth_cycles),
                                truth=(run.truth[0], run.truth[1] - t0 / 80e6, run.truth[2]))
    trigger = (1 << 32) - int(moved.ticks[moved.ticks.size // 2])
    for stem, ticks, wheel in (("clean", moved.ticks, ""),  # detected
                               ("lost", np.delete(moved.ticks, moved.ticks.size // 3), f'wheel = "{name}"\n')):
        rec = _import(tmp_path, stem, write_tdms(tmp_path / f"{stem}.tdms", moved, latched(ticks, trigger)),
                      mapping("tdms", moved, wheel, counters=f"trigger_ticks = {trigger}\n"))
        assert rec.blocks("/raw/teeth/crank")[0].time_s < -0.015
        assert main(["process", str(tmp_path / f"{stem}.mcap"), "-o", str(tmp_path / f"{stem}_p.mcap"), "-q"]) == 0
    n, pairs, imep, pmax, angle = _cycles_vs_truth(tmp_path / "clean_p.mcap", moved)
    mean_rel, rms_rel = _speed_vs_truth(tmp_path / "clean_p.mcap", moved)
    cylinders = len(moved.channels) - 1
    print(f"{name}: {len(pairs)} cycles of {cylinders} cylinders; net IMEP {imep.mean():+.2e} (max "
          f"{abs(imep).max():.2e}), Pmax {pmax.mean():+.2e} (max {abs(pmax).max():.2e}), angle of Pmax "
          f"{angle.mean():+.4f} deg (max {abs(angle).max():.4f}); speed mean {mean_rel:+.2e} RMS {rms_rel:.2e}",
          file=sys.__stdout__)
    assert {m.cylinder for m, _ in pairs} == set(range(1, cylinders + 1)) and len(pairs) >= 6 * cylinders
    assert abs(imep.mean()) < 0.005 and abs(pmax.mean()) < 0.002 and abs(angle.mean()) < 0.1
    assert abs(mean_rel) < 5e-4 and rms_rel < 5e-4
    # one tooth edge lost: its revolution is excluded, the rest kept, the figures as before
    clean, lost = _revolutions(tmp_path / "clean.mcap"), _revolutions(tmp_path / "lost.mcap")
    _, lost_pairs, lost_imep, lost_pmax, _ = _cycles_vs_truth(tmp_path / "lost_p.mcap", moved)
    print(f"  one edge lost: {lost[0]} of {lost[1]} revolutions kept ({clean[0]} of {clean[1]} without the loss), "
          f"{len(lost_pairs)} of {len(pairs)} cycles evaluated, net IMEP {lost_imep.mean():+.2e}", file=sys.__stdout__)
    assert clean[0] == clean[1] and lost[0] == clean[0] - 1
    assert len(lost_pairs) >= len(pairs) - 3 * cylinders
    assert abs(lost_imep.mean()) < 0.005 and abs(lost_pmax.mean()) < 0.002


def _revolutions(path):
    """(valid, all) revolutions of the teeth stage over a recording's tooth blocks."""
    st, valid, total = None, 0, 0
    for b in open_recording(path).blocks("/raw/teeth/crank"):
        st = st or teeth_init(wheel=b.wheel)
        st, revs = teeth_step(st, b)
        valid, total = valid + int(revs.valid.sum()), total + len(revs)
    return valid, total
