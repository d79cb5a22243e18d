"""What a mapping states is checked at import: pressure units converted or refused, gains and
offsets finite and giving a plausible pressure, stated rates agreeing with the file's own, and a
crank speed a running engine can have."""

import numpy as np
import pytest
from helpers.own_data_files import SCOPE_FS, angle_csv, bench_signals, doc_files, scope_txt, write_bench_csv
from helpers.tdms import MAP, _write_tdms

from crankpress.acquire.capture import record
from crankpress.acquire.csv_import import CsvSource
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.acquire.sources import SourceError
from crankpress.acquire.tdms_import import TdmsSource
from crankpress.cli import main
from crankpress.plausibility import PRESSURE_UNITS, PressureSpan, median_speed_rpm, span_problem
from crankpress.recording.reader import open_recording

SCOPE_MAP = doc_files()["scope.toml"]
BENCH_MAP = doc_files()["bench.toml"]


@pytest.fixture(scope="module")
def scope(tmp_path_factory):
    """The walk-through's single-cylinder 60-2 scope export (1500 rpm, 50 kS/s, a time column in s)."""
    d = tmp_path_factory.mktemp("plaus_scope")
    scope_txt(d / "scope.txt")
    return d


@pytest.fixture(scope="module")
def bed(tmp_path_factory):
    """A three-cylinder simulated run at 1300 rpm (360 ppr encoder) and its TDMS export."""
    d = tmp_path_factory.mktemp("plaus_bed")
    cfg = SimConfig().replace(adc={"sample_rate_hz": 20e3})
    record(SimTestBed(cfg, speed_rpm=1300.0, load_nm=12.0, cycles=6, seed=3), d / "run.mcap", progress=False)
    _write_tdms(d / "run.tdms", open_recording(d / "run.mcap"))
    return d


def _import(d, mapping, capsys, data="scope.txt"):
    (d / "m.toml").write_text(mapping)
    out = d / "out.mcap"
    out.unlink(missing_ok=True)
    rc = main(["import", str(d / data), "--map", str(d / "m.toml"), "-o", str(out), "-q", "--overwrite"])
    return rc, capsys.readouterr().err, out


def _scaled(text, old, new):
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize("gain, words", [("1500.0", "beyond the 500 bar"), ("1e12", "beyond the 500 bar"),
                                         ("-15.0", "peak downwards")])
def test_a_gain_that_puts_the_pressure_out_of_range_is_refused(scope, capsys, gain, words):
    rc, err, out = _import(scope, _scaled(SCOPE_MAP, "unit_per_volt = 15.0", f"unit_per_volt = {gain}"), capsys)
    assert rc == 2 and not out.exists()
    assert "scope.txt: analog.channels.p_cyl1:" in err and words in err and "unit_per_volt" in err, err


def test_a_non_finite_gain_is_refused_at_import_naming_the_key(scope, capsys):
    rc, err, _ = _import(scope, _scaled(SCOPE_MAP, "unit_per_volt = 15.0", "unit_per_volt = nan"), capsys)
    assert rc == 2 and "analog.channels.p_cyl1.unit_per_volt = nan" in err and "finite" in err, err


def test_the_good_scope_export_imports_in_bar(scope, capsys):
    rc, err, out = _import(scope, SCOPE_MAP, capsys)
    assert rc == 0, err
    ch = open_recording(out).blocks("/raw/adc")[0].channels[0]
    assert (ch.unit, ch.unit_per_volt) == ("bar", 15.0)


def test_a_psi_channel_is_recorded_in_bar(scope):
    (scope / "psi.toml").write_text(_scaled(SCOPE_MAP, 'unit = "bar"', 'unit = "psi"')
                                    .replace("unit_per_volt = 15.0", "unit_per_volt = 217.5"))
    blocks = [b for b in CsvSource(scope / "scope.txt", scope / "psi.toml").blocks() if hasattr(b, "channels")]
    ch = blocks[0].channels[0]
    assert ch.unit == "bar" and ch.unit_per_volt == pytest.approx(217.5 * 0.0689475729, rel=1e-12)
    assert PRESSURE_UNITS["psi"] * 14.5037738 == pytest.approx(1.0, rel=1e-8)  # 1 bar = 14.5038 psi


def test_an_unknown_pressure_unit_is_refused_naming_the_units(scope, capsys):
    rc, err, _ = _import(scope, _scaled(SCOPE_MAP, 'unit = "bar"', 'unit = "atm"'), capsys)
    assert rc == 2 and "analog.channels.p_cyl1: unit = 'atm' is not a pressure unit" in err
    assert "bar, mbar, kPa, MPa, Pa, psi" in err


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """The walk-through's four-cylinder bench CSV (sampled TDC pulse and A track) at 1300 rpm, 100 kS/s."""
    d = tmp_path_factory.mktemp("plaus_bench")
    write_bench_csv(d / "bench.csv", *bench_signals(100e3, speed_rpm=1300, load_nm=30, cycles=4, seed=6,
                                                    noise_seed=1)[:4])
    return d


def test_a_time_unit_that_makes_the_speed_implausible_is_refused(bench, capsys):
    rc, err, _ = _import(bench, BENCH_MAP, capsys, data="bench.csv")
    assert rc == 0, err  # as the bench wrote it
    rc, err, out = _import(bench, _scaled(BENCH_MAP, 'time_column = "Time [s]"',
                                          'time_column = "Time [s]"\ntime_unit = "ms"'), capsys, data="bench.csv")
    assert rc == 2 and not out.exists()
    assert "bench.csv: sampled.rev: its edges give a crank speed of 1,3" in err, err  # 1000 x 1300 rpm
    assert "rpm, outside 10 .. 20,000 rpm" in err and "time unit" in err


def test_a_stated_rate_that_disagrees_with_the_time_column_is_refused(scope, capsys):
    rc, err, _ = _import(scope, _scaled(SCOPE_MAP, 'time_column = "Time [s]"',
                                        f'time_column = "Time [s]"\nsample_rate_hz = {2 * SCOPE_FS}'), capsys)
    assert rc == 2 and f"csv.sample_rate_hz = {2 * SCOPE_FS:.9g} Hz disagrees with the time column" in err, err
    assert f"{SCOPE_FS:.9g} Hz" in err and "+100.0 %" in err


def test_the_stated_rate_of_the_time_column_is_accepted(scope, capsys):
    rc, err, _ = _import(scope, _scaled(SCOPE_MAP, 'time_column = "Time [s]"',
                                        f'time_column = "Time [s]"\nsample_rate_hz = {SCOPE_FS}'), capsys)
    assert rc == 0, err


def test_tdms_rate_that_disagrees_with_wf_increment_is_refused(bed, capsys):
    rc, err, _ = _import(bed, "[analog]\nsample_rate_hz = 40000.0\n" + MAP, capsys, data="run.tdms")
    assert rc == 2 and "analog.sample_rate_hz = 40000 Hz disagrees with the file's own rate" in err, err
    assert "(20000 Hz)" in err


def test_tdms_rate_a_little_off_wf_increment_is_refused(bed, capsys):
    """1.7 % off (48 kHz stated for a DSA card's 48828.125 Hz): within the 2 % a printed time column
    needs, but wf_increment is exact, and the stated rate, which wins, moves the pressure against
    the counters (the angle of Pmax 76 deg off after 1.4 s at 1400 rpm). A rate typed to 7 digits
    passes."""
    rc, err, out = _import(bed, "[analog]\nsample_rate_hz = 20340.0\n" + MAP, capsys, data="run.tdms")
    assert rc == 2 and not out.exists()
    assert "analog.sample_rate_hz = 20340 Hz disagrees with the file's own rate" in err and "(20000 Hz)" in err, err
    assert "+1.7 %" in err and "remove it or correct it" in err, err
    rc, err, _ = _import(bed, "[analog]\nsample_rate_hz = 20000.05\n" + MAP, capsys, data="run.tdms")  # 2.5e-6
    assert rc == 2 and "by +0.00025 %, more than the 1e-06 of a rate the file stores" in err, err
    rc, err, _ = _import(bed, "[analog]\nsample_rate_hz = 20000.01\n" + MAP, capsys, data="run.tdms")  # 5e-7
    assert rc == 0, err


def test_tdms_good_file_imports(bed, capsys):
    rc, err, _ = _import(bed, "[analog]\nsample_rate_hz = 20000.0\n" + MAP, capsys, data="run.tdms")
    assert rc == 0, err


def test_spans_of_edges_and_samples_at_the_ends_of_a_normal_capture_agree():
    """Counters free-running 30 ms before the trigger, a train that stops before the last samples,
    a 0.2 s capture whose counters start 40 ms late, an edge list of a whole 60 s run beside 10 s of
    pressure in it: one recording. A time axis in ms read as s (1000x), in s read as ms, or in minutes
    read as s (1/60) is not."""
    assert span_problem((-0.03, 1.2), (0.0, 1.15), "e", "s", "c") is None
    assert span_problem((0.0, 1.1), (0.0, 1.2), "e", "s", "c") is None
    assert span_problem((0.04, 0.2), (0.0, 0.2), "e", "s", "c") is None
    why = span_problem((0.0, 1.2), (0.0, 1200.0), "the edges", "the samples", "the master's unit")
    assert why is not None and "the samples span 0 .. 1200 s, the edges 0 .. 1.2 s" in why
    assert "1000 times as long, as if the samples' times were in ms and read as s" in why
    assert why.endswith("check the master's unit")
    why = span_problem((0.0, 1.2), (0.0, 0.0012), "e", "s", "c")
    assert why is not None and "in s and read as ms" in why
    assert span_problem((0.0, 60.0), (20.0, 30.0), "e", "s", "c") is None
    assert span_problem((0.0, 60.0), (0.0, 1.0), "e", "s", "c") is not None


def test_tdms_wf_increment_in_ms_is_refused_naming_both_spans(bed, capsys):
    """wf_increment written in ms (0.05 for a 20 kHz channel): the samples span 1000 times the
    edges; it imported without a word and process failed with 'cannot tell the firing TDC'."""
    (bed / "ms.tdms").unlink(missing_ok=True)
    _write_tdms(bed / "ms.tdms", open_recording(bed / "run.mcap"),
                channel_props=lambda j, ch, p: {**p, "wf_increment": p["wf_increment"] * 1e3})
    rc, err, out = _import(bed, MAP, capsys, data="ms.tdms")
    assert rc == 2 and not out.exists(), err
    assert "ms.tdms: the analogue samples span 0 .. " in err and "the edges of counters.rev, counters.deg 0 .. " in err
    assert "1000 times as long, as if the samples' times were in ms and read as s" in err, err
    assert "check the channels' wf_increment (s per sample) or [analog] sample_rate_hz" in err, err


def test_tdms_scale_slope_that_puts_the_pressure_out_of_range_is_refused(bed):
    """A DAQmx NI_Scale slope of 1e6 (volts per code, 1e6 times too large)."""
    def scaled_by_slope(j, ch, props):
        slope = 1e6 if ch.name == "p_cyl2" else ch.volts_per_code
        return {"wf_increment": props["wf_increment"], "unit_string": "V", "NI_Number_Of_Scales": np.int32(1),
                "NI_Scale[0]_Scale_Type": "Linear", "NI_Scale[0]_Linear_Slope": slope,
                "NI_Scale[0]_Linear_Y_Intercept": ch.volts_offset, "unit_per_volt": ch.unit_per_volt}

    _write_tdms(bed / "slope.tdms", open_recording(bed / "run.mcap"), channel_props=scaled_by_slope)
    good = TdmsSource(bed / "slope.tdms", _write(bed, "g.toml", MAP.replace('channel = "Cylinder 2"',
                                                                            'channel = "Cylinder 1"')))
    assert sum(1 for _ in good.blocks()) > 0  # the other channels, the same chain: accepted
    with pytest.raises(SourceError, match=r"slope\.tdms: analog\.channels\.p_cyl2: the scaled samples span .* "
                                          r"beyond the 500 bar"):
        list(TdmsSource(bed / "slope.tdms", _write(bed, "s.toml", MAP)).blocks())


def _write(d, name, text):
    (d / name).write_text(text)
    return d / name


def test_a_relative_trace_with_an_amplifier_offset_is_accepted():
    """A piezo trace 14 bar below zero (the simulator's charge amplifier) peaks upwards: accepted."""
    theta = np.linspace(-360, 360, 7200, endpoint=False)
    p = 1.0 + 40.0 * np.exp(-(theta / 40.0) ** 2) - 14.0
    span = PressureSpan()
    span.add(p)
    assert span.problem(cylinder=True) is None
    span_inverted = PressureSpan()
    span_inverted.add(-p)
    assert "peak downwards" in span_inverted.problem(cylinder=True)
    assert span_inverted.problem(cylinder=False) is None  # a manifold pressure has no direction rule


def test_median_speed_of_a_wheel_with_a_gap_and_a_standstill():
    pitch_s = 60.0 / 1300.0 / 60  # 60 positions at 1300 rpm
    k = np.arange(600)
    edges = np.sort(np.concatenate([(k[(k % 60) < 58]) * pitch_s, 50.0 + (k[(k % 60) < 58]) * pitch_s]))
    assert median_speed_rpm(edges, 58) == pytest.approx(1300.0, rel=1e-9)


@pytest.mark.parametrize("speed, ok", [("1600", True), ("1600000", False)])
def test_an_angle_export_at_an_implausible_speed_is_refused(tmp_path, capsys, speed, ok):
    angle_csv(tmp_path / "export.csv")
    mapping = _scaled(doc_files()["angle.toml"], "speed_rpm = 1600", f"speed_rpm = {speed}")
    rc, err, _ = _import(tmp_path, mapping, capsys, data="export.csv")
    if ok:
        assert rc == 0, err
    else:
        assert rc == 2 and "the speed from mapping [angle] speed_rpm is 1,600,000 rpm, outside" in err, err


def test_a_tdms_unit_string_is_read_as_a_daq_spells_it(bed):
    """unit_string "PSI" (the channel's scaled unit) converts; "deg C" is refused naming the property."""
    psi_bar = PRESSURE_UNITS["psi"]

    def in_psi(j, ch, props):
        return {**props, "unit_per_volt": ch.unit_per_volt / psi_bar, "unit_offset": ch.unit_offset / psi_bar,
                "unit_string": "PSI" if j < 3 else "deg C"}

    rec = open_recording(bed / "run.mcap")
    adc = rec.blocks("/raw/adc")
    _write_tdms(bed / "psi.tdms", rec, channel_props=in_psi)
    cyl = MAP[:MAP.index("[analog.channels.p_man]")]
    blocks = [b for b in TdmsSource(bed / "psi.tdms", _write(bed, "c.toml", cyl)).blocks() if hasattr(b, "channels")]
    got = blocks[0].channels[0]
    want = adc[0].channels[0]
    assert got.unit == "bar" and got.unit_per_volt == pytest.approx(want.unit_per_volt, rel=1e-12)
    with pytest.raises(SourceError, match=r"analog\.channels\.p_man: the channel property unit_string = 'deg C' is "
                                          r"not a pressure unit; state the unit"):
        list(TdmsSource(bed / "psi.tdms", _write(bed, "a.toml", MAP)).blocks())


def test_a_stated_rate_of_a_coarsely_printed_time_column_is_accepted(tmp_path):
    """150 kS/s printed to 10 us (steps of 0 and 10 us, median 10 us): the mean step agrees."""
    fs = 150e3
    t = np.arange(30000) / fs
    p = 1.0 + 30.0 * np.exp(-((np.mod(t, 0.08) - 0.04) / 0.002) ** 2)  # bar, one peak per 80 ms cycle
    rows = np.column_stack([np.round(t, 5), p])
    with open(tmp_path / "coarse.csv", "w") as f:
        f.write("t,p\n")
        np.savetxt(f, rows, delimiter=",", fmt=("%.5f", "%.4f"))
    for stated, ok in ((fs, True), (2 * fs, False)):
        _write(tmp_path, "m.toml", f'[csv]\ntime_column = "t"\nsample_rate_hz = {stated}\n'
                                   '[analog.channels.p_cyl1]\ncolumn = "p"\nunit = "bar"\nunit_per_volt = 1.0\n')
        if ok:
            assert sum(1 for _ in CsvSource(tmp_path / "coarse.csv", tmp_path / "m.toml").blocks()) > 0
        else:
            with pytest.raises(SourceError, match=r"csv\.sample_rate_hz = 300000 Hz disagrees with the time column"):
                CsvSource(tmp_path / "coarse.csv", tmp_path / "m.toml")


def test_an_angle_export_offset_is_in_the_channels_unit(tmp_path):
    """unit = "kPa" with unit_offset = 100 (kPa): the recording's offset is 1 bar."""
    from crankpress.acquire.angle_import import AngleSource

    angle_csv(tmp_path / "export.csv")
    mapping = doc_files()["angle.toml"].replace('column = "P1 [bar]"\n',
                                                 'column = "P1 [bar]"\nunit = "kPa"\nunit_offset = 100.0\n')
    ch = next(iter(AngleSource(tmp_path / "export.csv", _write(tmp_path, "a.toml", mapping)).blocks())).channels[0]
    assert (ch.unit, ch.unit_per_volt, ch.unit_offset) == ("bar", pytest.approx(0.01), pytest.approx(1.0))


def test_a_column_named_in_psi_without_a_unit_is_refused(tmp_path, capsys):
    """An angle export's 'P1 [psi]' columns mapped without unit: read as bar, a 23 bar peak
    became 340 bar (within every range check). Refused, naming the unit to state; with it, the
    recording holds the bar values."""
    angle_csv(tmp_path / "bar.csv")
    text = (tmp_path / "bar.csv").read_text().splitlines()
    psi = ["cycle,Crank angle [deg],P1 [psi],P2 [psi],P3 [psi]"]
    for line in text[1:]:
        c, a, *p = line.split(",")
        psi.append(",".join([c, a, *(f"{float(x) * 14.5037738:.5f}" for x in p)]))
    (tmp_path / "psi.csv").write_text("\n".join(psi) + "\n")
    mapping = doc_files()["angle.toml"].replace(" [bar]", " [psi]")
    rc, err, out = _import(tmp_path, mapping, capsys, data="psi.csv")
    assert rc == 2 and not out.exists()
    assert ("angle.channels.p_cyl1.column: 'P1 [psi]' names psi, but the mapping gives no unit, so its values would "
            'be read as bar; state unit = "psi"') in err, err
    rc, err, out = _import(tmp_path, mapping.replace('[psi]"\n', '[psi]"\nunit = "psi"\n'), capsys, data="psi.csv")
    assert rc == 0, err
    ch = next(b for b in open_recording(out).blocks("/raw/adc")).channels[0]
    assert ch.unit == "bar" and ch.unit_per_volt == pytest.approx(1 / 14.5037738, rel=1e-6)
    # a column in V scaled by the mapping, or one without a unit in its name, is read as before
    rc, err, _ = _import(tmp_path, doc_files()["angle.toml"], capsys, data="bar.csv")
    assert rc == 0, err
