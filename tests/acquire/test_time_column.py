"""Time columns as exports print them: a column rounded to its printed precision gives the
sample rate (72 kHz printed to 1 us: steps of 13 and 14 us); a real gap or a drifting rate is
still refused, naming ``sample_rate_hz``."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.own_data_files import bench_signals, write_bench_csv

from crankpress.acquire.csv_import import CsvSource, time_quantum
from crankpress.acquire.sources import SourceError
from crankpress.cli import main
from crankpress.process.offline import measured_speed_rpm
from crankpress.recording.reader import open_recording

FS = 72e3
RPM = 1200.0
MAPPING = """[csv]
time_column = "Time [s]"
{extra}
[sampled.rev]
kind = "encoder"
column = "TDC [V]"
low = 1.0
high = 4.0

[sampled.deg]
kind = "encoder"
column = "Encoder A [V]"
low = 1.0
high = 4.0

[analog.channels.p_cyl1]
column = "Pressure [V]"
unit = "bar"
unit_per_volt = 15.0

[engine]
tdc_offset_deg = -0.65                   # the bench engine's (BENCH_INDEX_DEG): its cycles are usable
"""


def _times(n, fs, decimals, scale=1.0):
    """Sample times ``i / fs`` in units of ``scale`` seconds, as ``%.{decimals}f`` prints them."""
    return [f"{x:.{decimals}f}" for x in np.arange(n) / fs / scale]


def _pressure_file(path, times, header="Time [s]"):
    rows = "".join(f"{t},{np.sin(i / 50):.5f}\n" for i, t in enumerate(times))
    path.write_text(f"{header},Pressure [V]\n" + rows)
    return path


def _map(path, unit="s", column="Time [s]"):
    path.write_text(f'[csv]\ntime_column = "{column}"\ntime_unit = "{unit}"\n'
                    '[analog.channels.p_cyl1]\ncolumn = "Pressure [V]"\n')
    return path


@pytest.fixture(scope="module")
def bench72(tmp_path_factory):
    """A 72 kHz bench export (sampled 1 ppr and 360 ppr tracks, cylinder 1's volts), time printed
    to 1 us, and the true crank speed (revolutions over time of the simulator's index edges)."""
    d = tmp_path_factory.mktemp("t72")
    t, enc, tdc, p_volts, rev = bench_signals(FS, speed_rpm=RPM, load_nm=25, cycles=6, seed=3, noise_seed=5)
    write_bench_csv(d / "bench72.csv", t, enc, tdc, p_volts, time_fmt="%.6f")
    inside = rev[(rev > 0) & (rev < t[-1])]
    return d, 60.0 * (inside.size - 1) / (inside[-1] - inside[0])


def test_printed_precision_of_a_time_column():
    i = np.arange(2000)
    assert time_quantum(np.array([float(f"{x:.6f}") for x in i / FS])) == 1e-6
    assert time_quantum(np.rint(i / FS * 1e6)) == 1.0  # whole microseconds
    assert time_quantum(np.array([float(f"{x:.3f}") for x in i / 30e3 * 1e3])) == 1e-3  # ms, 3 decimals
    ticks = np.rint(i / FS * 1.024e6) / 1.024e6  # a 1.024 MHz timer, printed in full
    assert time_quantum(ticks) == pytest.approx(1 / 1.024e6, rel=1e-9)
    assert time_quantum(i / FS) == 0.0  # printed in full: no quantum coarser than float64
    jitter = i / FS + np.random.default_rng(0).normal(0, 1e-8, i.size)
    assert time_quantum(jitter) == 0.0


def test_72_khz_printed_to_1_us_imports_with_its_rate(bench72, capsys):
    d, true_rpm = bench72
    data = d / "bench72.csv"
    dt_us = np.diff(np.loadtxt(data, delimiter=",", skiprows=1, usecols=0, max_rows=2000)) * 1e6
    assert set(np.rint(dt_us).astype(int)) == {13, 14}  # what the old 1 % rule refused
    (d / "m.toml").write_text(MAPPING.format(extra=""))
    src = CsvSource(data, d / "m.toml")
    assert src._fs == pytest.approx(FS, rel=1e-6)
    out = d / "imp.mcap"
    assert main(["import", str(data), "--map", str(d / "m.toml"), "-o", str(out), "--overwrite", "-q"]) == 0
    said = capsys.readouterr().out
    assert "csv.time_column 'Time [s]' is printed to 1e-06 s (steps of 1.3e-05 and 1.4e-05 s)" in said, said
    rec = open_recording(out)
    fs = rec.metadata["csv"]["sample_rate_hz"]
    assert abs(fs / FS - 1) < 1e-6, fs
    assert rec.blocks("/raw/adc")[0].sample_rate_hz == fs
    (d / "m_stated.toml").write_text(MAPPING.format(extra=f"sample_rate_hz = {FS!r}"))
    ref = d / "stated.mcap"
    assert main(["import", str(data), "--map", str(d / "m_stated.toml"), "-o", str(ref), "--overwrite", "-q"]) == 0
    rpm, rpm_stated = measured_speed_rpm(rec), measured_speed_rpm(open_recording(ref))
    print(f"72 kHz at 1 us: fs {fs:.6f} Hz ({fs / FS - 1:+.1e}), speed {rpm:.5f} rpm, stated rate {rpm_stated:.5f}, "
          f"truth {true_rpm:.5f}")
    assert abs(rpm / rpm_stated - 1) < 2e-6
    assert abs(rpm / true_rpm - 1) < 2e-4  # the edges of 10-sample pulses, not the rate
    speeds = []
    for raw in (out, ref):
        assert main(["process", str(raw), "-o", str(raw.with_name(raw.stem + "_p.mcap")), "-q", "--overwrite"]) == 0
        speeds.append(measured_speed_rpm(open_recording(raw.with_name(raw.stem + "_p.mcap"))))
    print(f"processed: {speeds[0]:.5f} rpm, with the rate stated {speeds[1]:.5f} rpm")
    assert abs(speeds[0] / speeds[1] - 1) < 2e-6


def test_a_real_gap_in_a_quantised_column_is_refused_naming_the_line(tmp_path):
    times = _times(3000, FS, 6)
    del times[1500]  # one sample lost: a step of 27 or 28 us
    p = _pressure_file(tmp_path / "gap.csv", times)
    with pytest.raises(SourceError, match=r"gap\.csv: line 1502: time column 'Time \[s\]' steps by 2\.[78]e-05 s, "
                                          r"not 1\.3888\d*e-05 s \(1 / 7200\d\.?\d* Hz, from its first rows\) within "
                                          r"its printed precision 1e-06 s: the samples are not uniform .*"
                                          r"state the rate: \[csv\] sample_rate_hz"):
        list(CsvSource(p, _map(tmp_path / "m.toml")).blocks())
    times = _times(3000, FS, 6)
    times[1000] = times[999]  # a repeated row
    p = _pressure_file(tmp_path / "repeat.csv", times)
    with pytest.raises(SourceError, match=r"repeat\.csv: line 1002: .*steps by 0 s.*sample_rate_hz"):
        list(CsvSource(p, _map(tmp_path / "m.toml")).blocks())


def test_a_drifting_rate_is_refused_naming_sample_rate_hz(tmp_path):
    """Every step within 1 us of 1 / 72 kHz, but the rate 1e-4 higher after the first
    100 001 rows: the mean rate over the file is not the rate of its start."""
    n = 130_000
    t = np.arange(n) / FS
    late = np.arange(n) >= 100_001
    t[late] = t[100_000] + (np.arange(n)[late] - 100_000) / (FS * (1 + 1e-4))
    p = _pressure_file(tmp_path / "drift.csv", [f"{x:.6f}" for x in t])
    with pytest.raises(SourceError, match=r"drift\.csv: line \d+: time column 'Time \[s\]' reads .* more than its "
                                          r"printed precision 1e-06 s allows: the mean rate over the file is not "
                                          r"that rate .*\[csv\] sample_rate_hz"):
        list(CsvSource(p, _map(tmp_path / "m.toml")).blocks())
    steps = np.diff([float(f"{x:.6f}") for x in t]) * 1e6
    assert np.all(np.abs(steps - 1e6 / FS) < 1.0 + 1e-6)  # no single step gives it away


@pytest.mark.parametrize("fs, decimals, unit, scale", [
    (100e3, 0, "us", 1e-6),    # whole microseconds, every step 10 us
    (10e3, 3, "ms", 1e-3),     # ms with 3 decimals, every step 0.100 ms
    (30e3, 3, "ms", 1e-3),     # ms with 3 decimals: steps of 0.033 and 0.034 ms
    (44.1e3, 5, "s", 1.0),     # s with 5 decimals: steps of 20 and 30 us
])
def test_other_rates_and_units(tmp_path, fs, decimals, unit, scale):
    n = 20_000
    header = f"Time [{unit}]"
    p = _pressure_file(tmp_path / "t.csv", _times(n, fs, decimals, scale), header=header)
    src = CsvSource(p, _map(tmp_path / "m.toml", unit=unit, column=header))
    rows = sum(len(b) for b in src.blocks())
    steps = np.unique(np.round(np.diff([float(x) for x in _times(n, fs, decimals, scale)]), 9))
    print(f"{fs:g} Hz printed to {10.0**-decimals:g} {unit} (steps {steps}): fs {src._fs:.6f} Hz "
          f"({src._fs / fs - 1:+.1e}); {src.time_notes}")
    assert rows == n
    assert abs(src._fs / fs - 1) < (1e-12 if steps.size == 1 else 1e-6)
    assert bool(src.time_notes) == (steps.size > 1)  # said only where the printed precision decided


def test_a_mappings_pegging_table_reaches_processing(bench72):
    """``[pegging] method = "absolute"`` in a time-domain mapping is the recording's pegging: the
    trace equals ``--pegging absolute`` on the same file and differs from the default pegging."""
    from crankpress.process.dataset import load_cycles

    d, _ = bench72
    data = d / "bench72.csv"
    (d / "m_abs.toml").write_text(MAPPING.format(extra="") + '\n[pegging]\nmethod = "absolute"\n')
    (d / "m_plain.toml").write_text(MAPPING.format(extra=""))
    runs = {"mapping": ("m_abs.toml", []), "option": ("m_plain.toml", ["--pegging", "absolute"]),
            "default": ("m_plain.toml", [])}
    p = {}
    for name, (mapping, opts) in runs.items():
        raw = d / f"peg_{name}.mcap"
        assert main(["import", str(data), "--map", str(d / mapping), "-o", str(raw), "--overwrite", "-q"]) == 0
        assert main(["process", str(raw), "-o", str(d / f"peg_{name}_p.mcap"), "--overwrite", "-q", *opts]) == 0
        p[name] = load_cycles(d / f"peg_{name}_p.mcap").metrics["pmax_bar"]
    assert np.isfinite(p["mapping"]).any()
    assert np.array_equal(p["mapping"], p["option"], equal_nan=True)
    assert not np.allclose(p["mapping"], p["default"], equal_nan=True)


def test_a_repeated_or_lost_row_of_an_exact_column_is_named(tmp_path):
    """100 kHz printed to 10 ns (``%.8f``): every time is a whole multiple of the 10 us step, so the
    digits' precision is the step itself and cannot tell a repeated row (a step of 0) or a lost
    one (a step of 2) from rounding. Both were taken for rounding: the repeated row was refused as
    'too coarse to give the sample rate' naming no line, the lost one imported at 99997.5 Hz."""
    times = _times(40_000, 100e3, 8)
    dup = _pressure_file(tmp_path / "dup.csv", times[:30_000] + [times[29_999]] + times[30_000:])
    with pytest.raises(SourceError, match=r"dup\.csv: line 30002: time column 'Time \[s\]' steps by 0 s \(the time "
                                          r"stamp of the line before repeated: a row written twice\?\).*"
                                          r"Correct the file there.*sample_rate_hz"):
        CsvSource(dup, _map(tmp_path / "m.toml"))
    lost = _pressure_file(tmp_path / "lost.csv", times[:30_000] + times[30_001:])
    with pytest.raises(SourceError, match=r"lost\.csv: line 30002: time column 'Time \[s\]' steps by 2e-05 s.*"
                                          r"sample_rate_hz"):
        list(CsvSource(lost, _map(tmp_path / "m.toml")).blocks())
    src = CsvSource(_pressure_file(tmp_path / "ok.csv", times), _map(tmp_path / "m.toml"))
    assert sum(len(b) for b in src.blocks()) == 40_000 and src._fs == 100e3


def test_a_unix_epoch_time_column(tmp_path):
    """1700000000.000010 ...: float64 resolves 2.4e-7 s there, 2.4 % of a 10 us step, which the
    1 % rule refused quoting 99864 Hz from its first rows. That resolution is a quantum of the
    column: 100 kHz is read within 1e-9. Printed to 1 us at 72 kHz the digits are lost to float64
    as well: refused, saying why and naming sample_rate_hz, which then reads the file."""
    p = _pressure_file(tmp_path / "epoch.csv", [f"{1_700_000_000 + x:.6f}" for x in np.arange(40_000) / 100e3])
    src = CsvSource(p, _map(tmp_path / "m.toml"))
    assert sum(len(b) for b in src.blocks()) == 40_000
    assert abs(src._fs / 100e3 - 1) < 1e-9, src._fs
    assert "float64 resolves only 2.38e-07 s" in src.time_notes[0]
    p72 = _pressure_file(tmp_path / "epoch72.csv", [f"{1_700_000_000 + x:.6f}" for x in np.arange(20_000) / FS])
    with pytest.raises(SourceError, match=r"float64 resolves only 2\.38e-07 s at its values: an absolute time .*"
                                          r"sample_rate_hz"):
        list(CsvSource(p72, _map(tmp_path / "m.toml")).blocks())
    m = tmp_path / "stated.toml"
    m.write_text(_map(tmp_path / "m.toml").read_text().replace("[analog", f"sample_rate_hz = {FS}\n[analog"))
    assert sum(len(b) for b in CsvSource(p72, m).blocks()) == 20_000


@pytest.mark.parametrize("fs, decimals", [(100e3, 6), (72e3, 6), (44.1e3, 7)])
def test_a_stated_rate_is_checked_against_the_whole_time_column(tmp_path, fs, decimals):
    """``sample_rate_hz`` beside a time column: the column was compared with it over its first
    100 001 rows only, so 10 rows lost at row 120 000, or the clock 1e-3 slower after it, imported
    at the stated rate without a word (the pressure then lies 10 samples, or 0.1 % of the time,
    off the time column's). Every row is now checked to within half a sample plus its printed
    precision, naming the first line that departs; a column that only rounds its times, and a
    single time stamp printed wrong, pass."""
    n, k = 140_000, 120_000
    i = np.arange(n, dtype=np.float64)
    m = tmp_path / "m.toml"
    m.write_text(_map(tmp_path / "m0.toml").read_text().replace("[analog", f"sample_rate_hz = {fs!r}\n[analog"))
    ok = i / fs
    src = CsvSource(_pressure_file(tmp_path / "ok.csv", [f"{x:.{decimals}f}" for x in ok]), m)
    assert sum(len(b) for b in src.blocks()) == n
    one = [f"{x:.{decimals}f}" for x in ok]
    one[k] = one[k - 1]  # one time stamp printed wrong, the samples uniform
    assert sum(len(b) for b in CsvSource(_pressure_file(tmp_path / "one.csv", one), m).blocks()) == n
    lost = ok.copy()
    lost[k:] += 10 / fs
    with pytest.raises(SourceError, match=rf"lost\.csv: line {k + 2}: time column 'Time \[s\]' reads .*\(\+10 "
                                          rf"samples\) off row {k} / {fs:.9g} Hz \(csv\.sample_rate_hz.*rows are "
                                          r"lost or repeated there.*leave out sample_rate_hz"):
        list(CsvSource(_pressure_file(tmp_path / "lost.csv", [f"{x:.{decimals}f}" for x in lost]), m).blocks())
    slow = ok.copy()
    slow[k:] = ok[k] + (i[k:] - k) / (fs * (1 - 1e-3))
    q = time_quantum(np.array([float(x) for x in one[:100_001]]))  # the printed precision (100 kHz: the step)
    # the rows between which the clock's lag passes half a sample plus the precision, printed rounding either way
    first, last = (k + (0.5 / fs + q + r * q / 2) / (1e-3 / fs) for r in (-1, 1))
    with pytest.raises(SourceError, match=r"slow\.csv: line (\d+): .*the clock does not run at the stated rate") as e:
        list(CsvSource(_pressure_file(tmp_path / "slow.csv", [f"{x:.{decimals}f}" for x in slow]), m).blocks())
    line = int(str(e.value).split("line ")[1].split(":")[0])
    print(f"{fs:g} Hz: the slow clock refused at row {line - 2}, expected from {first:.0f} to {last:.0f}")
    assert first - 2 <= line - 2 <= last + 2
