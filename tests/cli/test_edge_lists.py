"""Logic-analyser edge lists of a simulated crank wheel and cam: glitches, polarity, wheel
detection, the cam's cycle phase; `crankpress import` and `process` checked against the truth.

The engine is not the simulator's default (four cylinders, 1-3-4-2, 2600 rpm, 20 N m), the
reference tooth lies 81 deg after the firing TDC and the half-moon cam rises 100 deg after it.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from helpers.edge_lists import (
    exact_stamps,
    half_moon_edges,
    truth_arrays,
    wheel_edges,
    with_double_edges,
    write_logic_csv,
)

from crankpress.acquire.csv_import import CsvSource
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.ecu import ToothWheelConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.acquire.sources import SourceError
from crankpress.cli import main
from crankpress.process.teeth import teeth_init, teeth_step
from crankpress.recording.blocks import AnalogBlock, CycleFlag, Marker, ToothBlock, TruthCycle
from crankpress.recording.reader import open_recording

ENGINE4 = {"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0), "bore_m": 0.0719, "stroke_m": 0.082,
           "conrod_m": 0.1375, "compression_ratio": 10.5}
CFG = SimConfig().replace(engine=ENGINE4, adc={"sample_rate_hz": 20e3})
FIRST_TOOTH_DEG, CAM_DEG = 81.0, 100.0
ENGINE_TOML = """[engine]
cylinders = 4
firing_order = [1, 3, 4, 2]
bore_mm = 71.9
stroke_mm = 82.0
conrod_mm = 137.5
compression_ratio = 10.5
tdc_offset_deg = 81.0
"""
#: Wheels as pattern strings (crankpress.wheel), one gap or several.
WHEELS = ["60-2", "36-1", "36-2-1", "36-2-2-2"]


@pytest.fixture(scope="module")
def truth():
    return truth_arrays(SimTestBed(CFG, speed_rpm=2600.0, load_nm=20.0, cycles=22, seed=3).blocks())


def _import(tmp_path, channels, mapping, capsys=None):
    write_logic_csv(tmp_path / "la.csv", channels)
    (tmp_path / "la.toml").write_text('[csv]\ntime_column = "Time [s]"\n' + mapping + ENGINE_TOML)
    if capsys is not None:
        capsys.readouterr()
    assert main(["import", str(tmp_path / "la.csv"), "--map", str(tmp_path / "la.toml"),
                 "-o", str(tmp_path / "la.mcap"), "-q"]) == 0
    return open_recording(tmp_path / "la.mcap")


def _kept(rec):
    """(valid, all) revolutions of the teeth stage over the recording's tooth blocks."""
    st, valid, total = None, 0, 0
    for b in rec.blocks("/raw/teeth/crank"):
        st = st or teeth_init(wheel=b.wheel)
        st, revs = teeth_step(st, b)
        valid, total = valid + int(revs.valid.sum()), total + len(revs)
    return valid, total


def _kinematics_vs_truth(path, truth):
    """Relative error of the mean speed and the RMS relative error of the derived kinematics,
    and the largest angle error (convention frame, mod 720) against the truth."""
    kin = open_recording(path).blocks("/derived/kinematics")
    t = np.concatenate([k.t_s for k in kin])
    w = np.concatenate([k.omega_rad_s for k in kin])
    ang = np.concatenate([(k.first_index + np.arange(len(k.t_s))) * k.step_deg + k.frame_offset_deg for k in kin])
    w_true = np.interp(t, truth[1], truth[2])
    d = (ang - np.interp(t, truth[1], truth[0]) + 360.0) % 720.0 - 360.0
    return w.mean() / w_true.mean() - 1.0, float(np.sqrt(np.mean((w / w_true - 1.0) ** 2))), float(np.abs(d).max())


@pytest.mark.parametrize("pattern", WHEELS)
def test_glitchy_edge_list_with_a_cam_and_no_wheel_stated(truth, tmp_path, capsys, pattern):
    wheel = ToothWheelConfig(pattern=pattern, first_tooth_deg=FIRST_TOOTH_DEG)
    rise, fall, n_glitches = with_double_edges(*wheel_edges(truth, wheel), every=50, width_s=3e-6)
    cam = half_moon_edges(truth, CAM_DEG)
    mapping = f'[edges.crank]\ncolumn = "crank"\n[edges.cam]\ncolumn = "cam"\nedge_deg = {CAM_DEG}\n'
    rec = _import(tmp_path, {"crank": (rise, fall), "cam": cam}, mapping, capsys)
    said = capsys.readouterr().out
    meta = rec.metadata["csv"]["edges"]["crank"]
    assert meta["glitches_dropped"] == n_glitches > 20
    assert len([m for m in rec.blocks("/events") if isinstance(m, Marker) and m.kind == "glitch"]) == n_glitches
    assert f"edges.crank: {n_glitches} glitches dropped" in said and f"{pattern} wheel (detected)" in said
    assert meta["wheel"] == pattern and meta["wheel_from"] == "detected"
    assert rec.metadata["sensors"]["cam"] == {"channel": "cam", "edge": "rising", "edge_deg": CAM_DEG}
    valid, total = _kept(rec)
    print(f"{pattern}: {n_glitches} glitches dropped, {valid} of {total} revolutions kept", file=sys.__stdout__)
    assert total > 35 and valid >= 0.95 * total
    assert main(["process", str(tmp_path / "la.mcap"), "-o", str(tmp_path / "la_p.mcap"), "-q"]) == 0
    said = capsys.readouterr().out
    assert "cycle phase from the cam: its edge at 100.0 deg after the firing TDC" in said
    assert "phase is not known" not in said
    assert open_recording(tmp_path / "la_p.mcap").metadata["provenance"]["frame"].startswith("convention")
    mean_rel, rms_rel, angle_err = _kinematics_vs_truth(tmp_path / "la_p.mcap", truth)
    print(f"  speed: mean {mean_rel:+.2e}, RMS {rms_rel:.2e} relative; angle within {angle_err:.4f} deg")
    assert abs(mean_rel) < 5e-4 and rms_rel < 5e-4
    assert angle_err < 0.01  # the cam fixed the phase: angles are the truth's modulo 720, not 360


def test_without_the_glitch_filter_the_double_edges_cost_the_revolutions(truth, tmp_path):
    """The same list with ``glitch_us = 0``: what the filter saves."""
    wheel = ToothWheelConfig(first_tooth_deg=FIRST_TOOTH_DEG)
    rise, fall, _ = with_double_edges(*wheel_edges(truth, wheel), every=50, width_s=3e-6)
    rec = _import(tmp_path, {"crank": (rise, fall)}, '[edges.crank]\ncolumn = "crank"\nglitch_us = 0\n'
                  'teeth = 60\nmissing = 2\n')
    valid, total = _kept(rec)
    assert rec.metadata["csv"]["edges"]["crank"]["glitches_dropped"] == 0
    assert valid < 0.25 * total, (valid, total)


def test_without_a_cam_the_phase_is_a_guess(truth, tmp_path, capsys):
    """No cam, no pressure: the kinematics stays 360 deg off the truth on this recording,
    which is what the cam of the test above fixes; ``process`` says the phase is a guess (the
    misfire table's cylinder 1 is then cylinder 4's firings), and so does ``info`` of its file."""
    wheel = ToothWheelConfig(first_tooth_deg=FIRST_TOOTH_DEG)
    _import(tmp_path, {"crank": wheel_edges(truth, wheel)}, '[edges.crank]\ncolumn = "crank"\n', capsys)
    assert main(["process", str(tmp_path / "la.mcap"), "-o", str(tmp_path / "la_p.mcap"), "-q"]) == 0
    flat = " ".join(capsys.readouterr().out.split())
    assert "warning: the cycle phase is not known (no cylinder pressure and no cam with edge_deg)" in flat
    assert "right or 360 deg off" in flat and "map a cam ([edges.cam] or [sampled.cam] with edge_deg)" in flat
    assert abs(_kinematics_vs_truth(tmp_path / "la_p.mcap", truth)[2] - 360.0) < 0.01
    assert main(["info", str(tmp_path / "la_p.mcap")]) == 0
    assert "the cycle phase is not known" in " ".join(capsys.readouterr().out.split())


def test_the_edge_with_the_clean_gap_is_chosen(truth, tmp_path, capsys):
    """The tooth before the gap rises 0.45 pitch late (an attenuated tooth): its rising edges
    give no clean gap, its falling edges do. Not stated: falling is chosen and said; stated
    rising: kept as stated, the note and processing's exclusions suggest falling = true."""
    wheel = ToothWheelConfig(first_tooth_deg=FIRST_TOOTH_DEG)
    edges = wheel_edges(truth, wheel, late_rising_beside_gap=0.45)
    rec = _import(tmp_path, {"crank": edges}, '[edges.crank]\ncolumn = "crank"\n', capsys)
    said = capsys.readouterr().out
    meta = rec.metadata["csv"]["edges"]["crank"]
    assert meta["edge"] == "falling" and meta["edge_from"] == "the cleaner gap"
    clean = meta["clean_gaps"]
    assert clean["falling"][0] == clean["falling"][1] > 35 and clean["rising"][0] == 0
    assert "edges.crank: falling edges chosen:" in said
    valid, total = _kept(rec)
    assert valid >= 0.95 * total
    (tmp_path / "la.mcap").unlink()
    (tmp_path / "la.toml").write_text('[csv]\ntime_column = "Time [s]"\n[edges.crank]\ncolumn = "crank"\n'
                                      "falling = false\n")
    with pytest.raises(SourceError, match=r"edges\.crank: found \d+ edges but no regular pattern of gaps.*"
                                          r"\d+ of \d+ gaps of the falling edges are clean, 0 of \d+ of the "
                                          r"rising edges: try falling = true"):
        CsvSource(tmp_path / "la.csv", tmp_path / "la.toml")
    rec = _import(tmp_path, {"crank": edges}, '[edges.crank]\ncolumn = "crank"\nfalling = false\nteeth = 60\n'
                  "missing = 2\n", capsys)
    said = capsys.readouterr().out
    assert rec.metadata["csv"]["edges"]["crank"]["edge"] == "rising"
    assert "rising edges stated (falling = false): 0 of" in said and "try falling = true" in said
    valid, total = _kept(rec)
    assert valid <= 0.05 * total
    assert main(["process", str(tmp_path / "la.mcap"), "-o", str(tmp_path / "la_p.mcap")]) == 1  # nothing derived
    out = " ".join(capsys.readouterr().out.split())  # the summary as read, its lines wrapped to 100 characters
    assert "warning: the tooth wheel (60-2) never synchronised" in out
    assert "for an edge list, check falling (the other edge" in out and "threshold" not in out


def test_a_stated_wheel_the_data_contradict_is_refused(truth, tmp_path):
    wheel = ToothWheelConfig(first_tooth_deg=FIRST_TOOTH_DEG)
    write_logic_csv(tmp_path / "la.csv", {"crank": wheel_edges(truth, wheel)})
    (tmp_path / "la.toml").write_text('[csv]\ntime_column = "Time [s]"\n[edges.crank]\ncolumn = "crank"\n'
                                      "teeth = 36\nmissing = 1\n")
    with pytest.raises(SourceError, match=r"la\.csv: edges\.crank: the mapping says 36-1, the data show 60-2: 58 "
                                          r"edges per revolution .*Set teeth = 60 and missing = 2.*falling"):
        CsvSource(tmp_path / "la.csv", tmp_path / "la.toml")


def _pressure_case(tmp_path, truth_blocks, *, cam, dead, crank=None):
    """The simulator's pressure as a bench CSV (volts), the crank (and cam) edge list beside it
    (``crank``: its rising and falling edges, default a 60-2 wheel's)."""
    adc = [b for b in truth_blocks if isinstance(b, AnalogBlock)]
    codes, chans, fs = np.concatenate([b.codes for b in adc]), adc[0].channels, adc[0].sample_rate_hz
    v = np.stack([codes[:, j] * c.volts_per_code + c.volts_offset for j, c in enumerate(chans)], axis=1)
    if dead:  # dead cylinder channels: the pressure cannot tell the firing TDC
        v[:, :-1] = 0.5 + 1e-3 * np.sin(np.arange(v.shape[0]))[:, None]
    with open(tmp_path / "p.csv", "w") as f:
        f.write("Time [s]," + ",".join(c.name for c in chans) + "\n")
        f.writelines(f"{i / fs:.8f}," + ",".join(f"{x:.6f}" for x in row) + "\n" for i, row in enumerate(v))
    truth = truth_arrays(truth_blocks)
    crank = crank or wheel_edges(truth, ToothWheelConfig(first_tooth_deg=81.0))
    write_logic_csv(tmp_path / "la.csv", {"crank": crank,
                                          "cam": half_moon_edges(truth, CAM_DEG)})
    m = '[csv]\ntime_column = "Time [s]"\n[edges.crank]\nfile = "la.csv"\ncolumn = "crank"\n'
    if cam:
        m += f'[edges.cam]\nfile = "la.csv"\ncolumn = "cam"\nedge_deg = {CAM_DEG}\n'
    for c in chans:
        m += (f'[analog.channels.{c.name}]\ncolumn = "{c.name}"\nunit = "{c.unit}"\nunit_per_volt = '
              f"{c.unit_per_volt!r}\nunit_offset = {c.unit_offset!r}\n")
    (tmp_path / "m.toml").write_text(m + ENGINE_TOML)
    raw, out = tmp_path / f"i{cam:d}.mcap", tmp_path / f"o{cam:d}.mcap"
    assert main(["import", str(tmp_path / "p.csv"), "--map", str(tmp_path / "m.toml"), "-o", str(raw), "-q"]) == 0
    return raw, out


def test_an_edge_file_of_another_layout_than_the_data_file(tmp_path, capsys):
    """A scope's export of the European kind (';', decimal commas, a units row, its time column
    'Zeit') beside a logic analyser's edge list ('Time [s]', ',', decimal points): the edge file's
    own delimiter / decimal / time_column in its [edges.*] table read it (before, [csv]'s decimal
    ',' applied to it and no delimiter could be found, with advice no mapping could follow); the
    cycles are those of the plain export bit for bit. Without its own keys the error names the
    edge table to put them in."""
    blocks = list(SimTestBed(CFG, speed_rpm=2600.0, load_nm=20.0, cycles=10, seed=5).blocks())
    raw, out = _pressure_case(tmp_path, blocks, cam=True, dead=False)
    assert main(["process", str(raw), "-o", str(out), "-q"]) == 0
    plain = open_recording(out).blocks("/derived/cycles")
    text = (tmp_path / "p.csv").read_text().splitlines()
    names = text[0].split(",")[1:]
    eu = [";".join(["Zeit", *names]), ";".join(["s"] + ["V"] * len(names))]
    eu += [line.replace(",", ";").replace(".", ",") for line in text[1:]]
    (tmp_path / "eu.csv").write_text("\n".join(eu) + "\n")
    cols = ", ".join(f'"{c}"' for c in ["Zeit", *names])
    m = (tmp_path / "m.toml").read_text().replace('[csv]\ntime_column = "Time [s]"\n',
                                                  f'[csv]\ntime_column = "Zeit"\ndecimal = ","\nskip_rows = 2\n'
                                                  f"columns = [{cols}]\n")
    (tmp_path / "eu_bare.toml").write_text(m)
    own = 'delimiter = ","\ndecimal = "."\ntime_column = "Time [s]"\n'
    m = m.replace('file = "la.csv"\n', 'file = "la.csv"\n' + own)
    (tmp_path / "eu.toml").write_text(m)
    capsys.readouterr()
    assert main(["import", str(tmp_path / "eu.csv"), "--map", str(tmp_path / "eu_bare.toml"),
                 "-o", str(tmp_path / "bare.mcap"), "-q"]) == 2
    err = capsys.readouterr().err  # [csv] decimal ',' excludes ',' there
    assert "la.csv: cannot tell the delimiter" in err and 'give it in the mapping: [edges.crank] delimiter = ","' in err
    assert main(["import", str(tmp_path / "eu.csv"), "--map", str(tmp_path / "eu.toml"),
                 "-o", str(tmp_path / "eu.mcap"), "-q"]) == 0
    assert main(["process", str(tmp_path / "eu.mcap"), "-o", str(tmp_path / "eu_p.mcap"), "-q"]) == 0
    got = open_recording(tmp_path / "eu_p.mcap").blocks("/derived/cycles")
    assert len(got) == len(plain) > 12
    assert [(m.cylinder, m.pmax_bar, m.theta_pmax_deg, m.imep_net_bar) for m in got] == \
        [(m.cylinder, m.pmax_bar, m.theta_pmax_deg, m.imep_net_bar) for m in plain]


@pytest.mark.parametrize("mode", ["test_point", "motored"])
def test_the_cam_decides_the_phase_and_agrees_with_the_pressure(tmp_path, mode):
    blocks = list(SimTestBed(CFG, speed_rpm=2600.0, load_nm=20.0, cycles=10, seed=5, mode=mode).blocks())
    results = []
    for cam in (False, True):
        raw, out = _pressure_case(tmp_path, blocks, cam=cam, dead=False)
        assert main(["process", str(raw), "-o", str(out), "-q"]) == 0
        results.append(open_recording(out).blocks("/derived/cycles"))
    a, b = results
    assert len(a) == len(b) > 12
    assert [m.pmax_bar for m in a] == [m.pmax_bar for m in b]
    assert [m.theta_pmax_deg for m in a] == [m.theta_pmax_deg for m in b]


def test_the_cam_fixes_the_phase_where_the_pressure_cannot(tmp_path, capsys):
    """Dead cylinder channels: without the cam processing stops (no firing TDC from the
    pressure); with it the cycles are cut and the kinematics is on the truth's angles, and every cycle
    is flagged for its dead channel (none usable: exit status 1, the derived file kept for its flags)."""
    blocks = list(SimTestBed(CFG, speed_rpm=2600.0, load_nm=20.0, cycles=10, seed=5).blocks())
    raw, out = _pressure_case(tmp_path, blocks, cam=False, dead=True)
    capsys.readouterr()
    assert main(["process", str(raw), "-o", str(out), "-q"]) != 0
    assert "cannot tell the firing TDC" in capsys.readouterr().err
    raw, out = _pressure_case(tmp_path, blocks, cam=True, dead=True)
    capsys.readouterr()
    assert main(["process", str(raw), "-o", str(out), "-q"]) == 1
    assert "no usable cycle" in capsys.readouterr().err
    cycles = open_recording(out).blocks("/derived/cycles")
    assert len(cycles) > 12 and all(m.flags & CycleFlag.PMAX_AT_PEGGING for m in cycles)
    assert _kinematics_vs_truth(out, truth_arrays(blocks))[2] < 0.01


@pytest.mark.parametrize("pattern", ["36-2-1", "60-2"])
def test_one_missing_edge_and_one_glitch_do_not_change_the_wheel(tmp_path, capsys, pattern):
    """One tooth edge missing mid-run (a period of two pitches, like a gap of one) and one
    extra pulse wider than ``glitch_us``: the wheel is the one most revolutions show (a
    36-2-1 was detected as 18-1 and no cycle was right), the two defective revolutions are
    flagged and the cycles of the others are the simulator's."""
    cfg = CFG.replace(adc={"sample_rate_hz": 50e3})  # at 20 kS/s a clean list's theta of Pmax is 0.11 deg off
    blocks = list(SimTestBed(cfg, speed_rpm=2600.0, load_nm=20.0, cycles=12, seed=5).blocks())
    wheel = ToothWheelConfig(pattern=pattern, first_tooth_deg=FIRST_TOOTH_DEG)
    rise, fall = wheel_edges(truth_arrays(blocks), wheel)
    n = len(wheel.present())
    k = 12 * n + 8  # the 9th tooth of the 13th revolution: not beside a gap
    rise, fall = np.delete(rise, k), np.delete(fall, k)
    j = 18 * n + 5  # an extra pulse in the low half of a pitch, five revolutions later
    low = rise[j + 1] - fall[j]
    rise, fall = np.insert(rise, j + 1, fall[j] + 0.25 * low), np.insert(fall, j + 1, fall[j] + 0.5 * low)
    raw, out = _pressure_case(tmp_path, blocks, cam=False, dead=False, crank=(rise, fall))
    rec = open_recording(raw)
    assert rec.metadata["csv"]["edges"]["crank"]["wheel"] == pattern
    kept = []  # (start, end) s of the valid revolutions; the ticks count from the first edge
    st = None
    for b in rec.blocks("/raw/teeth/crank"):
        st = st or teeth_init(wheel=b.wheel)
        st, revs = teeth_step(st, b)
        kept += [(a / b.timer_hz + rise[0], e / b.timer_hz + rise[0])
                 for a, e, ok in zip(revs.start_ticks, revs.end_ticks, revs.valid) if ok]
    defects = (rise[k - 1], rise[j])
    assert not any(a < t < e for a, e in kept for t in defects)  # flagged, or the sync lost there
    assert len(kept) >= 18
    assert main(["process", str(raw), "-o", str(out), "-q"]) == 0
    truth = [b for b in blocks if isinstance(b, TruthCycle)]
    got = open_recording(out).blocks("/derived/cycles")
    assert len(got) >= 12  # a 60-2 wheel kept 23 of 32, a 36-2-1 14: the defects, and each sync regained after them
    for m in got:
        tr = min(truth, key=lambda c: (c.cylinder != m.cylinder, abs(c.time_s - m.time_s)))
        assert tr.cylinder == m.cylinder and abs(tr.time_s - m.time_s) < 0.01
        assert m.flags == 0
        assert abs(m.pmax_bar - tr.pmax_bar) < 0.05 and abs(m.theta_pmax_deg - tr.theta_pmax_deg) < 0.1
    assert not any(abs(m.time_s - t) < 0.02 for m in got for t in defects)  # none over a defect


@pytest.mark.parametrize("cam_high_deg", [360.0, 12.0])  # a half-moon, a single tooth
def test_a_cam_in_small_blocks_decides_the_phase(truth, tmp_path, cam_high_deg):
    """The chain in 5 ms blocks; the cam stated 360 deg later gives the other phase (the cam decides)."""
    from crankpress.process.pipeline import PipelineConfig, run
    from crankpress.recording.info import RecordingInfo

    wheel = ToothWheelConfig(first_tooth_deg=FIRST_TOOTH_DEG)
    write_logic_csv(tmp_path / "la.csv", {"crank": wheel_edges(truth, wheel),
                                          "cam": half_moon_edges(truth, CAM_DEG, cam_high_deg)})
    (tmp_path / "la.toml").write_text('[csv]\ntime_column = "Time [s]"\n[edges.crank]\ncolumn = "crank"\n'
                                      f'[edges.cam]\ncolumn = "cam"\nedge_deg = {CAM_DEG + 360.0}\n'
                                      + ENGINE_TOML)
    src = CsvSource(tmp_path / "la.csv", tmp_path / "la.toml", block_s=0.005)
    blocks = list(src.blocks())
    assert sum(isinstance(b, ToothBlock) for b in blocks) > 100
    info = RecordingInfo.from_metadata(src.recording_metadata())
    cfg = PipelineConfig.for_recording(info)
    assert cfg.cam is not None and cfg.cam.edge_deg == CAM_DEG + 360.0
    offsets = {d.frame_offset_deg for d in run(blocks, cfg) if type(d).__name__ == "Kinematics"}
    assert offsets == {0.0}  # the cam stated 360 deg later: the other revolution


def test_a_sampled_cam_fixes_the_phase(truth, tmp_path):
    """``[sampled.crank]`` and ``[sampled.cam]``: Hall signals sampled at 200 kS/s in one CSV."""
    fs = 200e3
    t = np.arange(int(0.45 * fs)) / fs

    def level(rise, fall):
        k = np.searchsorted(rise, t, side="right") - 1  # last rise before each sample
        high = (k >= 0) & (t < fall[np.clip(k, 0, fall.size - 1)])
        return np.where(high, 4.8, 0.2)

    crank = level(*wheel_edges(truth, ToothWheelConfig(first_tooth_deg=FIRST_TOOTH_DEG)))
    cam = level(*half_moon_edges(truth, CAM_DEG))
    np.savetxt(tmp_path / "hall.csv", np.stack([t, crank, cam], axis=1), fmt="%.7f", delimiter=",",
               header="Time [s],Crank [V],Cam [V]", comments="")
    (tmp_path / "hall.toml").write_text(
        '[csv]\ntime_column = "Time [s]"\n[sampled.crank]\ncolumn = "Crank [V]"\nlow = 1.0\nhigh = 4.0\n'
        f'[sampled.cam]\ncolumn = "Cam [V]"\nlow = 1.0\nhigh = 4.0\nedge_deg = {CAM_DEG}\n' + ENGINE_TOML)
    raw = tmp_path / "hall.mcap"
    assert main(["import", str(tmp_path / "hall.csv"), "--map", str(tmp_path / "hall.toml"), "-o", str(raw), "-q"]) == 0
    rec = open_recording(raw)
    assert rec.metadata["sensors"]["cam"] == {"channel": "cam", "edge": "rising", "edge_deg": CAM_DEG}
    assert sum(len(b.ticks) for b in rec.blocks("/raw/encoder/cam")) >= 9
    assert main(["process", str(raw), "-o", str(tmp_path / "hall_p.mcap"), "-q"]) == 0
    mean_rel, _, angle_err = _kinematics_vs_truth(tmp_path / "hall_p.mcap", truth)
    assert abs(mean_rel) < 5e-4 and angle_err < 0.5  # edges to within a sample (5 us: 0.08 deg)


@pytest.mark.parametrize("pattern, rpm, first_tooth_deg", [("60-2", 2600.0, 81.0), ("36-2-1", 6000.0, 40.0)])
def test_a_unix_time_column_is_read_to_its_printed_nanoseconds(tmp_path, pattern, rpm, first_tooth_deg):
    """An edge list and the pressure rows stamped with a Unix time (1.7e9 s, printed to 1 ns):
    float64 resolves only 2.4e-7 s there, and every edge time (and the rate of the rows) was
    rounded to it: at 6000 rpm on a 36-2-1 wheel the crank speed's RMS error against the truth
    grew from 3.1e-5 to 2.6e-4 and the angle of Pmax moved up to 0.005 deg. The column is now
    read as its value minus a whole number of seconds, exactly: the edges to a tick of the
    80 MHz timer, the rate exact, the processed cycles the same as with times from 0."""
    cfg = CFG.replace(engine={"n_cylinders": 3, "firing_tdc_deg": (0.0, 240.0, 480.0)}, adc={"sample_rate_hz": 25e3})
    blocks = list(SimTestBed(cfg, speed_rpm=rpm, load_nm=20.0, cycles=8, seed=11).blocks())
    truth = truth_arrays(blocks)
    rise, fall = wheel_edges(truth, ToothWheelConfig(pattern=pattern, first_tooth_deg=first_tooth_deg))
    adc = [b for b in blocks if isinstance(b, AnalogBlock)]
    codes, chans, fs = np.concatenate([b.codes for b in adc]), adc[0].channels, adc[0].sample_rate_hz
    v = codes * np.array([c.volts_per_code for c in chans])
    engine = ENGINE_TOML.replace("cylinders = 4", "cylinders = 3").replace("[1, 3, 4, 2]", "[1, 2, 3]").replace(
        "81.0", str(first_tooth_deg))
    cycles = {}
    for epoch in (None, 1_700_000_123):
        d = tmp_path / str(epoch)
        d.mkdir()
        stamps = exact_stamps(np.arange(v.shape[0]) / fs, epoch or 0)
        with open(d / "p.csv", "w") as f:
            f.write("Time [s]," + ",".join(c.name for c in chans) + "\n")
            f.writelines(f"{t}," + ",".join(f"{x:.6f}" for x in row) + "\n" for t, row in zip(stamps, v))
        write_logic_csv(d / "la.csv", {"crank": (rise, fall)}, epoch_s=epoch)
        m = '[csv]\ntime_column = "Time [s]"\n[edges.crank]\nfile = "la.csv"\ncolumn = "crank"\n'
        for c in chans:
            m += (f'[analog.channels.{c.name}]\ncolumn = "{c.name}"\nunit = "{c.unit}"\nunit_per_volt = '
                  f"{c.unit_per_volt!r}\nunit_offset = {c.unit_offset!r}\n")
        (d / "m.toml").write_text(m + engine)
        src = CsvSource(d / "p.csv", d / "m.toml")
        got = np.concatenate([b.ticks for b in src.blocks() if isinstance(b, ToothBlock)]) / 80e6
        err = np.abs(got - rise)
        print(f"{pattern} at {rpm:g} rpm, epoch {epoch}: edges within {err.max() * 1e9:.1f} ns of the truth, "
              f"rate {src._fs!r} Hz")
        assert got.shape == rise.shape and err.max() <= 1 / 80e6 + 1.5e-9  # a timer tick and the printed ns
        assert src._fs == fs
        assert main(["import", str(d / "p.csv"), "--map", str(d / "m.toml"), "-o", str(d / "i.mcap"), "-q"]) == 0
        assert main(["process", str(d / "i.mcap"), "-o", str(d / "o.mcap"), "-q"]) == 0
        cycles[epoch] = [(c.cylinder, c.pmax_bar, c.theta_pmax_deg) for c in open_recording(d / "o.mcap").blocks(
            "/derived/cycles")]
    assert len(cycles[None]) > 12 and cycles[1_700_000_123] == cycles[None]
