"""Text and CSV exports: float pressure volts, counters, edge lists; chunked, bounded reading."""

import tracemalloc

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.csv_import import CsvSource
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.acquire.sources import SourceError
from crankpress.acquire.text_table import TextTable
from crankpress.cli import main
from crankpress.process.dataset import load_cycles
from crankpress.recording.blocks import Marker
from crankpress.recording.reader import open_recording

CFG = SimConfig().replace(engine={"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5},
                          crank_train={"j0_kg_m2": 0.09}, encoder={"index_angle_deg": 0.8},
                          counters={"start_ticks": 2**32 - 3_000_000}, adc={"sample_rate_hz": 20e3})
NAMES = {"p_cyl1": "Pressure 1 [V]", "p_cyl2": "Pressure 2 [V]", "p_cyl3": "Pressure 3 [V]", "p_man": "MAP [V]"}


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    d = tmp_path_factory.mktemp("text")
    record(SimTestBed(CFG, speed_rpm=1500.0, load_nm=12.0, cycles=8, seed=4), d / "run.mcap", progress=False)
    assert main(["process", str(d / "run.mcap"), "-o", str(d / "run_p.mcap"), "-q"]) == 0
    return d, open_recording(d / "run.mcap")


def _cat(blocks, field):
    return np.concatenate([getattr(b, field) for b in blocks])


def _volts(rec, noise_v=0.0, seed=0):
    adc = rec.blocks("/raw/adc")
    codes = _cat(adc, "codes")
    chans = adc[0].channels
    v = np.stack([codes[:, j] * c.volts_per_code + c.volts_offset for j, c in enumerate(chans)], axis=1)
    v += np.random.default_rng(seed).normal(0.0, noise_v, v.shape)
    return v, chans, adc[0].sample_rate_hz, codes


def _write(path, header, cols, delimiter, decimal=".", fmt="%.17g"):
    """Columns (NaN = empty cell) as text, ``decimal`` as the decimal mark."""
    n = max(c.shape[0] for c in cols)
    with open(path, "w") as f:
        if header is not None:
            f.write(delimiter.join(header) + "\n")
        for i in range(n):
            cells = ["" if i >= c.shape[0] or np.isnan(c[i]) else (fmt % c[i]) for c in cols]
            f.write(delimiter.join(cells).replace(".", decimal) + "\n")
    return path


def _ticks(rec, role):
    return _cat(rec.blocks(f"/raw/encoder/{role}"), "ticks")


def _mapping(chans, extra=""):
    text = extra
    for c in chans:
        text += (f'[analog.channels.{c.name}]\ncolumn = "{NAMES[c.name]}"\nunit = "{c.unit}"\n'
                 f"unit_per_volt = {c.unit_per_volt!r}\nunit_offset = {c.unit_offset!r}\n")
    text += '[counters.rev]\ncolumn = "rev ticks"\ntimebase_hz = 80e6\n'
    text += '[counters.deg]\ncolumn = "deg ticks"\ntimebase_hz = 80e6\n'
    return text


@pytest.mark.parametrize("suffix, delimiter, decimal", [(".txt", "\t", "."), (".csv", ";", ",")])
@pytest.mark.slow
def test_export_with_pressure_volts_processes_like_the_original(sim, suffix, delimiter, decimal):
    d, rec = sim
    v, chans, fs, _ = _volts(rec, noise_v=0.4e-3, seed={".txt": 1, ".csv": 2}[suffix])
    t = np.arange(v.shape[0]) / fs
    header = ["Time [s]", *[NAMES[c.name] for c in chans], "rev ticks", "deg ticks"]
    cols = [t, *v.T, _ticks(rec, "rev").astype(float), _ticks(rec, "deg").astype(float)]
    path = _write(d / f"export{suffix}", header, cols, delimiter, decimal)
    extra = '[csv]\ntime_column = "Time [s]"\n' + ('decimal = ","\n' if decimal == "," else "")
    offset_deg = rec.metadata["sensors"]["encoder"]["index_angle_deg"]  # stated, as the original states it
    extra += f"[engine]\ntdc_offset_deg = {offset_deg!r}\n"
    (d / "m.toml").write_text(_mapping(chans, extra))
    out = d / f"imp{suffix}.mcap"
    assert main(["import", str(path), "--map", str(d / "m.toml"), "-o", str(out), "-q", "--overwrite"]) == 0
    imp = open_recording(out)
    adc = imp.blocks("/raw/adc")
    assert adc[0].codes.dtype == np.float64 and adc[0].sample_rate_hz == pytest.approx(fs, rel=1e-9)
    assert np.array_equal(_cat(adc, "codes"), v)  # the volts as written, bit for bit
    assert imp.metadata["csv"]["delimiter"] == {"\t": "tab", ";": "semicolon"}[delimiter]
    for role in ("rev", "deg"):
        assert np.array_equal(_ticks(imp, role), _ticks(rec, role))  # across the 32-bit wrap
    assert main(["process", str(out), "-o", str(d / f"imp{suffix}_p.mcap"), "-q", "--overwrite"]) == 0
    ref, got = load_cycles(d / "run_p.mcap"), load_cycles(d / f"imp{suffix}_p.mcap")
    assert got.metrics["pmax_bar"].shape == ref.metrics["pmax_bar"].shape
    r, g = ref.metrics["pmax_bar"], got.metrics["pmax_bar"]
    assert np.array_equal(np.isnan(r), np.isnan(g)) and np.isfinite(r).sum() >= 12
    err = np.nanmax(np.abs(g / r - 1))
    print(f"{suffix}: Pmax max relative difference to the original {err:.2e}")
    assert 0 < err < 0.005, err  # within 0.5 %, and the noise added is there


def test_headerless_file_with_columns_quantised_back_to_the_codes(sim, tmp_path):
    _, rec = sim
    v, chans, fs, codes = _volts(rec)
    path = _write(tmp_path / "raw.tsv", None, list(v.T), "\t")
    step = chans[0].volts_per_code
    mapping = f'[csv]\ncolumns = {[NAMES[c.name] for c in chans]!r}\nsample_rate_hz = {fs!r}\n'.replace("'", '"')
    for c in chans:
        mapping += f'[analog.channels.{c.name}]\ncolumn = "{NAMES[c.name]}"\nquantise_step = {step!r}\n'
    (tmp_path / "m.toml").write_text(mapping)
    src = CsvSource(path, tmp_path / "m.toml")
    adc = [b for b in src.blocks()]
    assert adc[0].codes.dtype == np.int16 and adc[0].channels[0].volts_per_code == step
    assert np.array_equal(_cat(adc, "codes"), codes)
    assert [b.first_sample for b in adc] == list(range(0, codes.shape[0], int(round(0.1 * fs))))


def test_column_names_are_used_as_written(tmp_path):
    p = tmp_path / "scope.csv"
    p.write_text('"Time [s]","Pressure [V]",Speed (rpm)\n0,1.5,1000\n1e-4,1.25,1001\n2e-4,-0.5,1002\n')
    table = TextTable(p)
    assert table.columns == ["Time [s]", "Pressure [V]", "Speed (rpm)"] and table.delimiter_name == "comma"
    assert np.array_equal(table.read(["Pressure [V]"])["Pressure [V]"], [1.5, 1.25, -0.5])
    p.write_text("Logger X v2.1\nexported 2026-12-17\n" + p.read_text().replace(",", ";").replace(".", ","))
    table = TextTable(p, skip_rows=2, decimal=",")
    assert table.columns == ["Time [s]", "Pressure [V]", "Speed (rpm)"] and table.delimiter_name == "semicolon"
    assert np.array_equal(table.read(["Time [s]"])["Time [s]"], [0.0, 1e-4, 2e-4])


def test_a_windows_1252_export_is_read_and_a_later_foreign_byte_named(tmp_path):
    """German DAQ software writes its header in Windows-1252 ('Öltemp [°C]', 'Druck [µV]'): the
    table reads it (it had been refused: "'utf-8' codec can't decode byte 0xd6"), its columns
    named as written and its values those of the same table in UTF-8, bit for bit, through the
    mapping's own (UTF-8) column names; an import records the encoding. A byte that is not text
    in the encoding of the first lines, further down, is named by its line and byte offset."""
    rng = np.random.default_rng(3)
    x = rng.standard_normal((3000, 3)) * np.array([1.0, 0.2, 5.0])
    t = np.arange(3000) / 20e3
    head = "Zeit [s];Druck Zyl. 1 [µV];Öltemp [°C];Drehzahl [1/min]\n"
    body = "".join(f"{a:.8f};{float(b)!r};{float(c)!r};{float(d)!r}\n".replace(".", ",") for a, (b, c, d) in zip(t, x))
    (tmp_path / "u.csv").write_text(head + body, encoding="utf-8")
    (tmp_path / "w.csv").write_bytes((head + body).encode("cp1252"))
    got = {}
    for name in ("u", "w"):
        table = TextTable(tmp_path / f"{name}.csv", decimal=",")
        assert table.columns == ["Zeit [s]", "Druck Zyl. 1 [µV]", "Öltemp [°C]", "Drehzahl [1/min]"]
        got[name] = table.read(["Druck Zyl. 1 [µV]", "Öltemp [°C]"])
        assert table.encoding == {"u": "utf-8-sig", "w": "cp1252"}[name]
    for k in got["u"]:
        assert got["u"][k].tobytes() == got["w"][k].tobytes()
    assert np.array_equal(got["w"]["Öltemp [°C]"], x[:, 1])
    (tmp_path / "w.toml").write_text('[csv]\ntime_column = "Zeit [s]"\ndecimal = ","\n[analog.channels.p_cyl1]\n'
                                     'column = "Druck Zyl. 1 [µV]"\nunit = "bar"\nunit_per_volt = 15.0\n',
                                     encoding="utf-8")
    assert main(["import", str(tmp_path / "w.csv"), "--map", str(tmp_path / "w.toml"),
                 "-o", str(tmp_path / "w.mcap"), "-q"]) == 0
    rec = open_recording(tmp_path / "w.mcap")
    assert rec.metadata["csv"]["encoding"] == "cp1252"
    assert np.array_equal(np.concatenate([b.codes for b in rec.blocks("/raw/adc")])[:, 0], x[:, 0])
    lines = (head + body).splitlines(keepends=True)
    lines[2000] = lines[2000].replace("\n", "µ\n")  # a foreign byte on line 2001, after 20 clean lines
    data = b"".join(ln.encode("utf-8") if k != 2000 else ln.encode("cp1252") for k, ln in enumerate(lines))
    (tmp_path / "late.csv").write_bytes(data)
    offset = len(b"".join(ln.encode("utf-8") for ln in lines[:2000])) + len(lines[2000]) - 2
    with pytest.raises(SourceError, match=rf"late\.csv: line 2001 \(byte {offset}\) holds the byte 0xb5, not text "
                                          r"in utf-8-sig .*; correct or delete that line"):
        TextTable(tmp_path / "late.csv", decimal=",").read(["Öltemp [°C]"])


def _table_file(path, rng, n, delimiter=",", decimal="."):
    x = rng.standard_normal((n, 3)) * np.array([1e-3, 10.0, 1e5])
    return _write(path, ["a[V]", "b", "c"], list(x.T), delimiter, decimal), x


@pytest.mark.parametrize("delimiter, decimal", [(",", "."), ("\t", ","), (" ", ".")])
def test_chunked_reader_equals_one_shot_and_python(tmp_path, delimiter, decimal):
    path, x = _table_file(tmp_path / "t.txt", np.random.default_rng(1), 5000, delimiter, decimal)
    whole = TextTable(path, decimal=decimal, chunk_bytes=10**9).read(["c", "a[V]"])
    for rows in (1, 7, 1000):
        part = TextTable(path, decimal=decimal, chunk_bytes=rows).read(["c", "a[V]"])
        assert all(part[k].tobytes() == whole[k].tobytes() for k in whole)
    lines = path.read_text().splitlines()[1:]
    py = np.array([[float(f.replace(",", ".")) for f in (ln.split() if delimiter == " " else ln.split(delimiter))]
                   for ln in lines])
    assert whole["c"].tobytes() == py[:, 2].tobytes() and np.array_equal(py, x)


def test_import_blocks_do_not_depend_on_the_chunk_size(sim, tmp_path):
    _, rec = sim
    v, chans, fs, _ = _volts(rec, noise_v=1e-3)
    t = np.arange(v.shape[0]) / fs
    path = _write(tmp_path / "e.csv", ["Time [s]", *[NAMES[c.name] for c in chans]], [t, *v.T], ",")
    got = []
    for rows in (4099, 1 << 26):  # csv.chunk_bytes from 4 KiB to 64 MiB
        m = tmp_path / f"m{rows}.toml"
        m.write_text(f'[csv]\ntime_column = "Time [s]"\nchunk_bytes = {rows}\n' + "".join(
            f'[analog.channels.{c.name}]\ncolumn = "{NAMES[c.name]}"\n' for c in chans))
        got.append(list(CsvSource(path, m).blocks()))
    assert len(got[0]) == len(got[1]) > 5
    for a, b in zip(*got):
        assert a.first_sample == b.first_sample and a.codes.tobytes() == b.codes.tobytes()
        assert a.sample_rate_hz == b.sample_rate_hz


@pytest.mark.slow
def test_large_file_is_read_in_bounded_memory(tmp_path):
    n = 2_000_000
    path = tmp_path / "big.csv"
    pool = [f"{x:.6f}" for x in np.random.default_rng(2).standard_normal(4096)]
    with open(path, "w") as f:
        f.write("Time [us],Pressure [V],MAP [V]\n")
        f.writelines(f"{10 * i},{pool[i & 4095]},{pool[(7 * i) & 4095]}\n" for i in range(n))
    size = path.stat().st_size
    m = tmp_path / "m.toml"
    m.write_text('[csv]\ntime_column = "Time [us]"\ntime_unit = "us"\n[analog.channels.p_cyl1]\n'
                 'column = "Pressure [V]"\n[analog.channels.p_man]\ncolumn = "MAP [V]"\n')
    tracemalloc.start()
    rows, last, check = 0, None, 0.0
    for b in CsvSource(path, m).blocks():
        rows += len(b)
        check += float(b.codes[:, 1].sum())
        last = b
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert rows == n and last.first_sample + len(last) == n and last.sample_rate_hz == pytest.approx(1e5, rel=1e-12)
    expect = sum(float(pool[(7 * i) & 4095]) for i in range(4096)) * (n // 4096) + sum(
        float(pool[(7 * i) & 4095]) for i in range(n - n % 4096, n))
    assert check == pytest.approx(expect, rel=1e-9)
    print(f"file {size / 1e6:.1f} MB, traced peak {peak / 1e6:.1f} MB")
    assert size > 40e6 and peak < size / 5, (size, peak)


def test_bad_files_are_refused_naming_file_line_and_column(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text('[csv]\ntime_column = "Time [s]"\n[analog.channels.p_cyl1]\ncolumn = "Pressure [V]"\n')
    rows = "".join(f"{i * 1e-4:.4f},{np.sin(i):.5f}\n" for i in range(40))
    cases = {
        "word.csv": (rows + "0.0040,high\n", r"word\.csv: line 42, column 'Pressure \[V\]': 'high' is not a number"),
        "gap.csv": (rows + "0.0050,0.1\n",
                    r"gap\.csv: line 42: time column 'Time \[s\]' steps by 0\.0011 s, not 0\.0001 s"),
        "short.csv": (rows + "0.0040\n", r"short\.csv: line 42 has 1 fields, but the header row declares 2"),
        "empty.csv": (rows + "0.0040,\n", r"empty\.csv: line 42, column 'Pressure \[V\]': '' is not a number"),
        "nan.csv": (rows + "0.0040,nan\n", r"nan\.csv: line 42, column 'Pressure \[V\]': nan is not a finite number "
                                        r"\(analog.channels.p_cyl1\); correct or delete that line"),
        # a wild time (a fuzzed digit) set the printed precision alone: 'the arithmetic divided by zero' before
        "huge.csv": ("".join(r if i != 20 else "1e308," + r.split(",")[1] for i, r in enumerate(rows.splitlines(True))),
                     r"huge\.csv: line 22: time column 'Time \[s\]' steps by 1e\+308 s, not 0\.0001 s"),
    }
    _each_refused(tmp_path, m, "Time [s],Pressure [V]\n", cases)
    p = tmp_path / "names.csv"
    p.write_text("Time [s],P [V]\n" + rows)
    with pytest.raises(SourceError, match=r"mapped column 'Pressure \[V\]' \(analog.channels.p_cyl1\) is not in the "
                                          r"file; name one of its columns: 'Time \[s\]', 'P \[V\]'"):
        CsvSource(p, m)
    m.write_text('[csv]\ntime_column = "Time [s]"\n[analog.channels.p_cyl1]\ncolumn = "P [V]"\nquantise_step = 1e-5\n')
    with pytest.raises(SourceError, match=r"analog.channels.p_cyl1: quantise_step = 1e-05 gives codes from -99999 to "
                                          r"99991, outside int16"):
        list(CsvSource(p, m).blocks())
    m.write_text('[csv]\ndelimiter = "|"\n[analog.channels.p_cyl1]\ncolumn = "P [V]"\n')
    with pytest.raises(SourceError, match=r"csv.delimiter = '\|'; use one of"):
        CsvSource(p, m)
    m.write_text('[csv]\ntime_column = "Time [s]"\nseparator = ";"\n[analog.channels.p_cyl1]\ncolumn = "P [V]"\n')
    with pytest.raises(SourceError, match=r"unknown key\(s\) separator in \[csv\]"):
        CsvSource(p, m)
    assert main(["import", str(tmp_path / "word.csv"), "--map", str(tmp_path / "m.toml"), "-o",
                 str(tmp_path / "o.mcap"), "-q"]) == 2


def test_a_units_row_under_the_header_is_named_with_the_mapping_that_skips_it(tmp_path):
    """DIAdem, catman, LabVIEW's spreadsheet export: a row of units under the header. The error
    gives the skip_rows and columns that read the file, and they do."""
    rows = "".join(f"{i * 1e-4:.4f};{np.sin(i):.5f}\n".replace(".", ",") for i in range(40))
    p = tmp_path / "units.csv"
    p.write_text("Time;Pressure\n[s];\n" + rows)
    m = tmp_path / "m.toml"
    m.write_text('[csv]\ntime_column = "Time"\ndecimal = ","\n[analog.channels.p_cyl1]\ncolumn = "Pressure"\n')
    with pytest.raises(SourceError, match=r"units\.csv: line 2, column 'Time': '\[s\]' is not a number; no field of "
                                          r"line 2 is a number: a units row under the header\? Skip it: \[csv\] "
                                          r'skip_rows = 2 with columns = \["Time", "Pressure"\]$'):
        CsvSource(p, m)
    m.write_text(m.read_text().replace("[csv]\n", '[csv]\nskip_rows = 2\ncolumns = ["Time", "Pressure"]\n'))
    got = np.concatenate([b.codes[:, 0] for b in CsvSource(p, m).blocks()])
    assert np.array_equal(got, np.round(np.sin(np.arange(40)), 5))
    p.write_text("Time;Pressure\n0,0;high\n" + rows)  # a first row with a number: a cell to correct
    with pytest.raises(SourceError, match=r"line 2, column 'Pressure': 'high' is not a number; correct it"):
        TextTable(p, delimiter=";", decimal=",").read(["Time", "Pressure"])


@pytest.mark.parametrize("cell", ["1_000", "0x10", "\u0661", "1.0.0", "1e", "--1"])
@pytest.mark.parametrize("chunk_bytes", [7, 1 << 19])
def test_a_number_outside_the_documented_format_is_refused(tmp_path, cell, chunk_bytes):
    path = tmp_path / "n.csv"
    path.write_text("t,p\n" + "".join(f"{i},{i * 0.5}\n" for i in range(30)) + f"30,{cell}\n31,2.0\n",
                    encoding="utf-8")
    with pytest.raises(SourceError, match=rf"n\.csv: line 32, column 'p': '{cell}' is not a number"):
        TextTable(path, chunk_bytes=chunk_bytes).read(["t", "p"])


def _each_refused(tmp_path, mapping, header, cases):
    """Every file ``header + body`` of ``cases`` (name -> (body, message pattern)) is refused on reading
    with a SourceError matching its message."""
    for name, (body, msg) in cases.items():
        p = tmp_path / name
        p.write_text(header + body)
        with pytest.raises(SourceError, match=msg):
            list(CsvSource(p, mapping).blocks())


@pytest.mark.parametrize("chunk_bytes", [None, 4096])
def test_a_file_cut_inside_its_last_line_is_refused_as_truncated(tmp_path, chunk_bytes):
    """A file whose last line has no line end and too few fields (or a last field cut to a non-number)
    ends there: the error says the file is truncated, not that a line is to be corrected; the same
    short line with its line end is an ordinary bad line, and a whole last line without one is read."""
    m = tmp_path / "m.toml"
    extra = "" if chunk_bytes is None else f"chunk_bytes = {chunk_bytes}\n"
    m.write_text(f'[csv]\ntime_column = "t"\n{extra}[analog.channels.p_cyl1]\ncolumn = "p1"\n'
                 '[analog.channels.p_cyl2]\ncolumn = "p2"\n')
    rows = "".join(f"{i * 1e-4:.4f},{np.sin(i):.5f},{np.cos(i):.5f}\n" for i in range(600))
    cases = {
        "cut2.csv": (rows + "0.0600,0.12", r"cut2\.csv: the file ends inside line 602: it has 2 of the 3 fields the "
                                          r"header row declares and no line end, so the file is truncated there"),
        "cut1.csv": (rows + "0.06", r"cut1\.csv: the file ends inside line 602: it has 1 of the 3 fields"),
        "cutsign.csv": (rows + "0.0600,0.12,-", r"cutsign\.csv: the file ends inside line 602: its last field, '-', is "
                                                r"not a number and no line end, so the file is truncated there"),
        "short.csv": (rows + "0.0600,0.12\n", r"short\.csv: line 602 has 2 fields, but the header row declares 3 "
                                             r".*; correct or delete that line"),
    }
    _each_refused(tmp_path, m, "t,p1,p2\n", cases)
    whole = tmp_path / "whole.csv"
    whole.write_text("t,p1,p2\n" + rows + "0.0600,0.12000,0.5")
    assert sum(len(b) for b in CsvSource(whole, m).blocks()) == 601



def test_every_documented_number_spelling_reads_as_python_does(tmp_path):
    cells = ["1", "+1", "-1", "1.", ".5", "-.5", "1e5", "1E+05", "2.5e-3", "007", "nan", "NaN", "-inf", "Infinity"]
    for i, quoted in enumerate((False, True)):  # the fast path, and the slow one (quotes)
        path = tmp_path / f"ok{i}.csv"
        path.write_text("a,b\n" + "".join((f'"{c}",1\n' if quoted else f"{c},1\n") for c in cells))
        got = TextTable(path).read(["a"])["a"]
        assert np.array_equal(got, [float(c) for c in cells], equal_nan=True)


@pytest.mark.parametrize("delimiter", [",", "\t", " "])
@pytest.mark.parametrize("chunk_bytes", [7, 1 << 19])
def test_a_row_wider_or_narrower_than_the_header_is_refused_naming_both_counts(tmp_path, delimiter, chunk_bytes):
    rows = [[str(i), str(i + 1), str(2 * i), str(3 * i)] for i in range(30)]
    for extra, n in ((["9"], 5), ([], 3)):
        bad = [*rows[:20], [*rows[20], *extra] if extra else rows[20][:3], rows[21][:3] if extra else [*rows[21], "9"]]
        path = tmp_path / f"w{n}.txt"
        path.write_text("\n".join(delimiter.join(r) for r in [["a", "b", "c", "d"], *bad, *rows[22:]]) + "\n")
        # the two bad rows together hold as many values as two good ones: not a reason to accept them
        with pytest.raises(SourceError, match=rf"w{n}\.txt: line 22 has {n} fields, but the header row declares 4 "
                                              r"\('a', 'b', 'c', 'd'\)"):
            TextTable(path, delimiter="whitespace" if delimiter == " " else delimiter,
                      chunk_bytes=chunk_bytes).read(["a", "d"])


def test_a_space_inside_a_cell_is_not_two_cells(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text("a,b\n" + "1,2\n" * 25 + "1 2,3\n,4\n", encoding="utf-8")
    with pytest.raises(SourceError, match=r"s\.csv: line 27, column 'a': '1 2' is not a number"):
        TextTable(path).read(["a", "b"])


def test_a_trailing_delimiter_is_consistent_width_only_when_the_header_has_it(tmp_path):
    body = "".join(f"{i},{i * 0.25},\n" for i in range(30))
    both = tmp_path / "both.csv"
    both.write_text("t,p,\n" + body)  # a logger writing a delimiter after every field, header included
    table = TextTable(both)
    assert table.columns == ["t", "p", ""]
    assert np.array_equal(table.read(["p"])["p"], np.arange(30) * 0.25)
    rows_only = tmp_path / "rows.csv"
    rows_only.write_text("t,p\n" + body)
    with pytest.raises(SourceError, match=r"rows\.csv: line 2 has 3 fields, but the header row declares 2 .*"
                                          r'name the empty last field: \[csv\] columns = \[\.\.\., ""\] with '
                                          r"skip_rows = 1"):
        TextTable(rows_only, delimiter=",").read(["p"])
    named = TextTable(rows_only, delimiter=",", columns=["t", "p", ""], skip_rows=1)
    assert np.array_equal(named.read(["p"])["p"], np.arange(30) * 0.25)


def _edge_list(times_by_channel, t_end):
    """A logic analyser's export: a row at every change of any channel, 0/1 levels of all.

    Each channel rises at its edge times and falls half way to its next edge."""
    events = []
    for c, t in enumerate(times_by_channel):
        fall = np.concatenate([(t[:-1] + t[1:]) / 2, [min(t[-1] + 1e-4, t_end)]])
        events += [(x, c, 1) for x in t] + [(x, c, 0) for x in fall]
    events.sort()
    level = [0] * len(times_by_channel)
    rows = [(0.0, *level)]
    for x, c, lv in events:
        level[c] = lv
        rows.append((x, *level))
    return rows


def test_logic_analyser_edge_list_gives_the_counter_kinematics(sim, tmp_path):
    d, rec = sim
    tb = 80e6
    trig = int(_ticks(rec, "rev")[0])
    t_edges = {r: np.mod(_ticks(rec, r).astype(np.int64) - trig, 2**32) / tb for r in ("rev", "deg")}
    q = 2e-9  # a 500 MS/s analyser
    t_q = {r: np.round(t / q) * q for r, t in t_edges.items()}
    rows = _edge_list([t_q["rev"]], t_q["deg"][-1] + 1e-3)
    with open(tmp_path / "index.csv", "w") as f:  # the 1 ppr channel: one file
        f.write("Time [s],Channel 0\n" + "".join(f"{r[0]:.9f},{r[1]}\n" for r in rows))
    rows = _edge_list([t_q["deg"]], t_q["deg"][-1] + 1e-3)
    with open(tmp_path / "marks.csv", "w") as f:  # the 360 ppr channel: a file beside it
        f.write("Time [s],Channel 1\n" + "".join(f"{r[0]:.9f},{r[1]}\n" for r in rows))
    (tmp_path / "m.toml").write_text(
        '[csv]\ntime_column = "Time [s]"\n'
        '[edges.rev]\ncolumn = "Channel 0"\nkind = "encoder"\n'
        '[edges.deg]\ncolumn = "Channel 1"\nkind = "encoder"\nfile = "marks.csv"\n')
    out = tmp_path / "la.mcap"
    assert main(["import", str(tmp_path / "index.csv"), "--map", str(tmp_path / "m.toml"), "-o", str(out), "-q"]) == 0
    imp = open_recording(out)
    for r in ("rev", "deg"):
        got = np.mod(_ticks(imp, r).astype(np.int64) - int(_ticks(imp, "rev")[0]), 2**32) / tb
        assert got.shape == t_edges[r].shape
        assert np.abs(got - t_edges[r]).max() <= 1 / tb + q  # counter tick + analyser quantisation
    # the simulator states its index angle; the edge list does not: process it in the same frame
    (tmp_path / "e.toml").write_text(f"[engine]\ntdc_offset_deg = {CFG.encoder.index_angle_deg}\n")
    assert main(["process", str(out), "-o", str(tmp_path / "la_p.mcap"), "--engine", str(tmp_path / "e.toml"),
                 "-q"]) == 0
    a = open_recording(d / "run_p.mcap").blocks("/derived/kinematics")
    b = open_recording(tmp_path / "la_p.mcap").blocks("/derived/kinematics")
    wa, wb = _cat(a, "omega_rad_s"), _cat(b, "omega_rad_s")
    assert wa.shape == wb.shape and wa.size > 3000
    rel = np.abs(wb / wa - 1)
    print(f"edge list: crank speed max relative difference {rel.max():.2e}")
    assert rel.max() < 2e-4 and rel.max() > 0, rel.max()


def test_double_edges_of_an_encoder_edge_list_are_counted_and_flagged(sim, tmp_path):
    """An encoder edge list (no glitch_us: not filtered) with a double edge 3 us after every 500th
    360 ppr mark: it imported without a word and process excluded every revolution but said only
    "361 marks instead of 360". Now the import counts them (note, csv.edges.deg.close_edges, a
    double_edge marker each, at the extra edge) and says which glitch_us drops them; process's
    advice names glitch_us. With it the edges are those of the clean list."""
    from crankpress.process.offline import ENCODER_EDGE_LIST_ADVICE, exclusion_advice
    from crankpress.recording.info import RecordingInfo

    d, rec = sim
    trig = int(_ticks(rec, "rev")[0])
    t = {r: np.mod(_ticks(rec, r).astype(np.int64) - trig, 2**32) / 80e6 for r in ("rev", "deg")}
    extra = t["deg"][499::500] + 3e-6  # 11 of the 5760 marks of 8 cycles at 1500 rpm
    for name, e in (("rev", t["rev"]), ("deg", np.sort(np.concatenate([t["deg"], extra])))):
        rows = _edge_list([e], t["deg"][-1] + 1e-3)  # the double edge: high again 3 us after the mark
        (tmp_path / f"{name}.csv").write_text("t,ch\n" + "".join(f"{x[0]:.9f},{x[1]}\n" for x in rows))
    for glitch in ("", "glitch_us = 10\n"):
        (tmp_path / "m.toml").write_text(
            '[csv]\ntime_column = "t"\n'
            f'[edges.rev]\ncolumn = "ch"\nkind = "encoder"\n{glitch}'
            f'[edges.deg]\ncolumn = "ch"\nkind = "encoder"\nfile = "deg.csv"\n{glitch}')
        src = CsvSource(tmp_path / "rev.csv", tmp_path / "m.toml")
        blocks = list(src.blocks())
        meta = src.metadata()["csv"]["edges"]["deg"]
        marks = [b for b in blocks if isinstance(b, Marker) and b.kind == "double_edge"]
        deg = _cat([b for b in blocks if getattr(b, "channel", "") == "deg"], "ticks")
        if not glitch:
            assert meta["close_edges"] == extra.size == len(marks) == 11
            np.testing.assert_allclose([m.time_s for m in marks], extra, atol=1e-9)
            assert deg.size == t["deg"].size + extra.size  # kept
            note = next(n for n in src.notes() if n.startswith("edges.deg: "))
            assert "11 edges follow the one before within 0.2 of the median period (111 us; the closest 3 us" in note
            assert note.endswith("set glitch_us = 20 in [edges.deg] to drop them"), note  # 0.2 x 111 us, down
            assert not any(n.startswith("edges.rev: ") and "double" in n for n in src.notes())
        else:
            assert "close_edges" not in meta and meta["glitches_dropped"] == 11 and not marks
            assert deg.size == t["deg"].size
    out = tmp_path / "e.mcap"
    (tmp_path / "m.toml").write_text('[csv]\ntime_column = "t"\n[edges.rev]\ncolumn = "ch"\nkind = "encoder"\n'
                                     '[edges.deg]\ncolumn = "ch"\nkind = "encoder"\nfile = "deg.csv"\n')
    assert main(["import", str(tmp_path / "rev.csv"), "--map", str(tmp_path / "m.toml"), "-o", str(out), "-q"]) == 0
    assert exclusion_advice(RecordingInfo.from_recording(open_recording(out))) == ENCODER_EDGE_LIST_ADVICE
    assert exclusion_advice(RecordingInfo.from_recording(rec)) == ""  # counters: nothing to state


def test_tooth_edges_of_a_60_2_wheel_edge_list(tmp_path):
    rpm = 2400.0
    pitch_s = 60.0 / rpm / 60  # 6 deg
    k = np.arange(60 * 20)
    present = k[(k % 60) < 58]  # teeth 58, 59 missing
    t = 1e-3 + present * pitch_s * (1 + 0.02 * np.sin(2 * np.pi * present / 600))
    rows = _edge_list([t], t[-1] + 1e-3)
    p = tmp_path / "crank.txt"
    p.write_text("t\tch\n" + "".join(f"{r[0]:.9f}\t{r[1]}\n" for r in rows))
    m = tmp_path / "m.toml"
    m.write_text('[csv]\ntime_column = "t"\nchunk_bytes = 4096\n'
                 '[edges.crank]\ncolumn = "ch"\nteeth = 60\nmissing = 2\n')
    blocks = list(CsvSource(p, m, block_s=0.01).blocks())
    ticks = _cat(blocks, "ticks")
    gap = _cat(blocks, "gap")
    assert ticks.size == present.size and [b.first_tooth for b in blocks] == list(
        np.cumsum([0] + [len(b) for b in blocks[:-1]]))
    assert np.array_equal(np.flatnonzero(gap), np.flatnonzero(present % 60 == 0)[1:])
    assert np.abs(ticks / 80e6 - t).max() <= 1 / 80e6 + 1e-9


def _doc_tomls(section):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "importing.md").read_text()
    body = text.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```toml\n(.*?)```", body, re.S)


def test_the_text_mappings_of_the_docs_work(tmp_path):
    bench, edges, *_ = _doc_tomls("Text and CSV exports")  # then the edge-list case (tests/cli/test_edge_lists.py)
    n = 4000
    t = np.arange(n) * 5e-5
    deg = (4291967296 + np.arange(n // 2) * 13333) % 2**32
    rev = deg[::360]
    cols = [t, np.sin(t * 100), 1.6 + 0 * t, rev.astype(float), deg.astype(float)]
    path = _write(tmp_path / "export.txt", ["Time [s]", "Pressure 1 [V]", "MAP [V]", "rev ticks", "deg ticks"],
                  cols, "\t", fmt="%.10g")
    (tmp_path / "bench.toml").write_text(bench)
    blocks = list(CsvSource(path, tmp_path / "bench.toml").blocks())
    adc = [b for b in blocks if type(b).__name__ == "AnalogBlock"]
    assert np.array_equal(_cat(adc, "codes")[:, 0], np.array([float(f"{v:.10g}") for v in cols[1]]))
    assert adc[0].channels[0].unit_per_volt == 15.0 and adc[0].sample_rate_hz == pytest.approx(2e4)
    ticks = _cat([b for b in blocks if getattr(b, "channel", "") == "deg"], "ticks")
    assert np.array_equal(ticks, deg.astype(np.uint32))
    tooth = 1e-3 + np.arange(200) * 4e-4
    tooth = tooth[(np.arange(200) % 60) < 58]
    rows = _edge_list([tooth], tooth[-1] + 1e-3)
    (tmp_path / "wheel.csv").write_text("Time [s],Channel 1\n" + "".join(f"{r[0]:.9f},{r[1]}\n" for r in rows))
    rows = _edge_list([tooth[::58]], tooth[-1] + 1e-3)
    (tmp_path / "index.csv").write_text("Time [s],Channel 0\n" + "".join(f"{r[0]:.9f},{r[1]}\n" for r in rows))
    (tmp_path / "edges.toml").write_text(edges)
    blocks = list(CsvSource(tmp_path / "wheel.csv", tmp_path / "edges.toml").blocks())
    teeth = [b for b in blocks if type(b).__name__ == "ToothBlock"]
    assert sum(len(b) for b in teeth) == tooth.size and _cat(teeth, "gap").sum() == 3
    assert sum(len(b) for b in blocks if type(b).__name__ == "CounterBlock") == tooth[::58].size


@pytest.mark.parametrize("chunk_bytes, ok", [(1, False), (4095, False), (4096, True), (1 << 26, True),
                                             ((1 << 26) + 1, False), (10**18, False), (1.5e6, False)])
def test_the_mappings_chunk_bytes_is_refused_outside_its_range(tmp_path, chunk_bytes, ok):
    path = tmp_path / "e.csv"
    path.write_text("Time [s],P [V]\n" + "".join(f"{i * 1e-4:.4f},{np.sin(i):.5f}\n" for i in range(500)))
    m = tmp_path / "m.toml"
    m.write_text(f'[csv]\ntime_column = "Time [s]"\nchunk_bytes = {chunk_bytes!r}\n[analog.channels.p_cyl1]\n'
                 'column = "P [V]"\n')
    if ok:
        assert sum(len(b) for b in CsvSource(path, m).blocks()) == 500
        return
    with pytest.raises(SourceError, match=rf"mapping: csv\.chunk_bytes = {chunk_bytes!r}; it must be a whole number "
                                          r"of bytes from 4096 to 67108864"):
        list(CsvSource(path, m).blocks())


def test_a_time_unit_that_puts_the_samples_beside_the_counters_is_refused(sim, tmp_path, capsys):
    """Counter columns with pressure rows whose time column is in s, mapped with time_unit = "ms":
    the rows span 1/1000 of the edges (the crank speed, from the counters alone, is fine); it
    imported and processed to nothing. Refused, naming both spans and time_unit."""
    d, rec = sim
    v, chans, fs, _ = _volts(rec)
    header = ["Time [s]", *[NAMES[c.name] for c in chans], "rev ticks", "deg ticks"]
    cols = [np.arange(v.shape[0]) / fs, *v.T, _ticks(rec, "rev").astype(float), _ticks(rec, "deg").astype(float)]
    path = _write(tmp_path / "ms.csv", header, cols, ",")
    for unit, rc in (("ms", 2), ("s", 0)):
        (tmp_path / "m.toml").write_text(_mapping(chans, f'[csv]\ntime_column = "Time [s]"\ntime_unit = "{unit}"\n'))
        got = main(["import", str(path), "--map", str(tmp_path / "m.toml"), "-o", str(tmp_path / "o.mcap"), "-q",
                    "--overwrite"])
        err = capsys.readouterr().err
        assert got == rc, err
    (tmp_path / "m.toml").write_text(_mapping(chans, '[csv]\ntime_column = "Time [s]"\ntime_unit = "ms"\n'))
    main(["import", str(path), "--map", str(tmp_path / "m.toml"), "-o", str(tmp_path / "o2.mcap"), "-q"])
    err = capsys.readouterr().err
    n = v.shape[0]
    assert f"ms.csv: the analogue samples span 0 .. {n / fs / 1e3:.6g} s, the edges of counters.rev" in err, err
    assert "times as long, as if the samples' times were in s and read as ms" in err, err
    assert "check csv.time_unit = 'ms' of the time column 'Time [s]' and the counters' timebase_hz" in err, err
    assert not (tmp_path / "o2.mcap").exists()


def test_an_edge_list_beside_pressure_rows_in_another_time_unit_is_refused(sim, tmp_path, capsys):
    """A logic analyser's edge list of the encoder (in s) beside a pressure export whose time column
    is in ms, one time_unit for both: the pressure rows spanned 1000 times the edges and imported
    without a word (the crank speed comes from the edges alone). Refused naming both spans."""
    d, rec = sim
    v, chans, fs, _ = _volts(rec)
    trig = int(_ticks(rec, "rev")[0])
    t_edges = {r: np.mod(_ticks(rec, r).astype(np.int64) - trig, 2**32) / 80e6 for r in ("rev", "deg")}
    for r in ("rev", "deg"):
        rows = _edge_list([t_edges[r]], t_edges["deg"][-1] + 1e-3)
        (tmp_path / f"{r}.csv").write_text("Time [s],ch\n" + "".join(f"{x[0]:.9f},{x[1]}\n" for x in rows))
    header = ["Time [s]", *[NAMES[c.name] for c in chans]]
    t = np.arange(v.shape[0]) / fs
    edges = ('[edges.rev]\ncolumn = "ch"\nkind = "encoder"\nfile = "rev.csv"\n'
             '[edges.deg]\ncolumn = "ch"\nkind = "encoder"\nfile = "deg.csv"\n')
    m = _mapping(chans, '[csv]\ntime_column = "Time [s]"\n' + edges).split("[counters.rev]")[0]
    (tmp_path / "m.toml").write_text(m)
    for scale, rc in ((1.0, 0), (1e3, 2)):  # the pressure's time column in s, then in ms
        path = _write(tmp_path / "p.csv", header, [t * scale, *v.T], ",")
        out = tmp_path / f"o{rc}.mcap"
        assert main(["import", str(path), "--map", str(tmp_path / "m.toml"), "-o", str(out), "-q"]) == rc
        assert out.exists() == (rc == 0)
    err = capsys.readouterr().err
    assert f"p.csv: the analogue samples span 0 .. {v.shape[0] / fs * 1e3:.6g} s, the edges of edges.rev, edges.deg" \
        in err, err
    assert "times as long, as if the samples' times were in ms and read as s" in err, err
    assert "check csv.time_unit = 's' of the time column 'Time [s]' and the edge files' time columns" in err, err


def test_a_capture_starting_mid_cycle_is_placed_by_its_trigger_ticks(sim, tmp_path):
    """Free-running counter columns of a capture whose ADC started 417 samples (188 deg) after the
    first index edge: ``[counters] trigger_ticks`` places them, so the pressure lies where it did
    in the original (before the fix the CSV import dropped it from the metadata, processing took the
    first index edge as the trigger, and every cycle was flagged or 188 deg off)."""
    d, rec = sim
    v, chans, fs, _ = _volts(rec)
    skip = 417
    rev, deg = _ticks(rec, "rev"), _ticks(rec, "deg")
    trigger = (int(rev[0]) + skip * 80_000_000 // int(fs)) % 2**32  # the counter at the capture's sample 0
    t = np.arange(v.shape[0] - skip) / fs
    header = ["Time [s]", *[NAMES[c.name] for c in chans], "rev ticks", "deg ticks"]
    path = _write(tmp_path / "late.csv", header, [t, *v[skip:].T, rev.astype(float), deg.astype(float)], ",")
    offset_deg = rec.metadata["sensors"]["encoder"]["index_angle_deg"]
    extra = (f'[csv]\ntime_column = "Time [s]"\n[counters]\ntrigger_ticks = {trigger}\n'
             f"[engine]\ntdc_offset_deg = {offset_deg!r}\n")
    (tmp_path / "m.toml").write_text(_mapping(chans, extra))
    out = tmp_path / "late.mcap"
    assert main(["import", str(path), "--map", str(tmp_path / "m.toml"), "-o", str(out), "-q"]) == 0
    assert open_recording(out).metadata["sensors"]["counters"]["trigger_ticks"] == trigger
    assert main(["process", str(out), "-o", str(tmp_path / "late_p.mcap"), "-q"]) == 0
    ref = {(m.cylinder, round(m.time_s - skip / fs, 4)): m for m in open_recording(d / "run_p.mcap").blocks(
        "/derived/cycles")}
    got = open_recording(tmp_path / "late_p.mcap").blocks("/derived/cycles")
    pairs = [(m, ref[(m.cylinder, round(m.time_s, 4))]) for m in got if not m.flags]
    assert len(pairs) >= 12 and len(pairs) == len(got)
    for m, r in pairs:
        assert m.firing_tdc_deg % 720.0 == r.firing_tdc_deg % 720.0
        assert m.pmax_bar == pytest.approx(r.pmax_bar, rel=2e-3) and abs(m.theta_pmax_deg - r.theta_pmax_deg) < 0.05


def _with_bounces(ticks, every, width_ticks):
    """``ticks`` (uint32, wrapping) with a second edge ``width_ticks`` after every ``every``-th one."""
    t = ticks.astype(np.int64)
    at = np.arange(every - 1, t.size, every)
    out = np.insert(t, at + 1, np.mod(t[at] + width_ticks, 2**32))
    return out, at.size


@pytest.mark.parametrize("kind", ["edge_timestamp", "period"])
def test_double_edges_of_counter_ticks_are_dropped_or_counted(sim, tmp_path, kind):
    """Counter ticks exported as columns (80 MHz, wrapping past 2**32) with a bounce 3 us (240
    ticks) after every 500th 360 ppr mark and every 3rd index edge: the import took them without
    a word (glitch_us was an unknown key of [counters.*]) and process excluded 13 of 16
    revolutions saying only "361 marks instead of 360". Now, as for an encoder edge list, without
    glitch_us they are kept and counted (note, sensors.counters.<role>.close_edges, a double_edge
    marker each, process names glitch_us); with it they are dropped and counted, and the ticks
    (or periods) are the clean train's, bit for bit."""
    from crankpress.process.offline import COUNTER_GLITCH_ADVICE, exclusion_advice
    from crankpress.recording.info import RecordingInfo

    _, rec = sim
    clean = {r: _ticks(rec, r).astype(np.int64) for r in ("rev", "deg")}
    trigger = int(clean["rev"][0]) - 1000  # the period trains open 1000 ticks before the first index edge
    cols, added = {}, {}
    for role, every in (("rev", 3), ("deg", 500)):
        ticks, added[role] = _with_bounces(clean[role], every, 240)
        cols[role] = ticks if kind == "edge_timestamp" else np.diff(np.concatenate([[trigger], ticks])) % 2**32
    assert added["deg"] == 11 and added["rev"] >= 4
    n = max(c.size for c in cols.values())
    pad = [np.concatenate([c.astype(float), np.full(n - c.size, np.nan)]) for c in cols.values()]
    p = _write(tmp_path / "ticks.csv", ["rev ticks", "deg ticks"], pad, ",", fmt="%.0f")
    first = "first_edge_ticks = 0\n" if kind == "period" else ""
    for glitch in ("", "glitch_us = 10\n"):
        (tmp_path / "m.toml").write_text(
            f'[counters.rev]\ncolumn = "rev ticks"\ntimebase_hz = 80e6\nkind = "{kind}"\n{first}{glitch}'
            f'[counters.deg]\ncolumn = "deg ticks"\ntimebase_hz = 80e6\nkind = "{kind}"\n{first}{glitch}')
        src = CsvSource(p, tmp_path / "m.toml")
        blocks = list(src.blocks())
        meta = src.metadata()["sensors"]["counters"]
        for role in ("rev", "deg"):
            got = _cat([b for b in blocks if getattr(b, "channel", "") == role], "ticks").astype(np.int64)
            marks = [b for b in blocks if isinstance(b, Marker) and b.topic == f"/raw/encoder/{role}"]
            if not glitch:
                assert meta[role]["close_edges"] == added[role] == len(marks)
                assert all(m.kind == "double_edge" for m in marks)
                assert got.size == cols[role].size  # kept
                note = next(x for x in src.notes() if x.startswith(f"counters.{role}: "))
                assert f"{added[role]} edges follow the one before within 0.2 of the median period" in note
                assert "closest 3 us after" in note and f"in [counters.{role}] to drop them" in note
            else:
                assert meta[role]["glitches_dropped"] == added[role] == len(marks)
                assert all(m.kind == "glitch" for m in marks)
                want = clean[role] if kind == "edge_timestamp" else np.diff(
                    np.concatenate([[trigger], clean[role]])) % 2**32
                assert np.array_equal(got, want)  # the clean train, across the wrap
                said = f"counters.{role}: {added[role]} edges dropped in {added[role]} glitches"
                assert said in " ".join(src.notes())
        out = tmp_path / f"c{bool(glitch):d}.mcap"
        assert main(["import", str(p), "--map", str(tmp_path / "m.toml"), "-o", str(out), "-q"]) == 0
        advice = exclusion_advice(RecordingInfo.from_recording(open_recording(out)))
        assert advice == ("" if glitch else COUNTER_GLITCH_ADVICE)


@pytest.mark.slow
def test_counter_double_edges_beside_pressure_process_as_the_original_with_glitch_us(sim, tmp_path, capsys):
    """The pressure volts and the counters with a bounce 2.5 us after every 400th 360 ppr mark
    (every revolution holds one): without glitch_us process finds no hole-free cycle and now says
    which key drops them; with glitch_us = 10 every cycle's Pmax and its angle equal the original
    recording's."""
    d, rec = sim
    v, chans, fs, _ = _volts(rec)
    deg, n = _with_bounces(_ticks(rec, "deg"), 400, 200)
    assert n >= 14
    cols = [np.arange(v.shape[0]) / fs, *v.T, _ticks(rec, "rev").astype(float), deg.astype(float)]
    path = _write(tmp_path / "x.csv", ["Time [s]", *[NAMES[c.name] for c in chans], "rev ticks", "deg ticks"],
                  cols, ",")
    offset_deg = rec.metadata["sensors"]["encoder"]["index_angle_deg"]
    for glitch in ("", "glitch_us = 10\n"):
        text = _mapping(chans, f'[csv]\ntime_column = "Time [s]"\n[engine]\ntdc_offset_deg = {offset_deg!r}\n')
        (tmp_path / "m.toml").write_text(text.replace('column = "deg ticks"\n', f'column = "deg ticks"\n{glitch}'))
        out, der = tmp_path / f"i{bool(glitch):d}.mcap", tmp_path / f"o{bool(glitch):d}.mcap"
        assert main(["import", str(path), "--map", str(tmp_path / "m.toml"), "-o", str(out), "-q"]) == 0
        capsys.readouterr()
        rc = main(["process", str(out), "-o", str(der), "-q"])
        if not glitch:
            assert rc != 0
            assert "state glitch_us in [counters.<rev|deg>]" in capsys.readouterr().err
            continue
        assert rc == 0
        ref, got = load_cycles(d / "run_p.mcap"), load_cycles(der)
        for key in ("pmax_bar", "theta_pmax_deg"):
            r, g = ref.metrics[key], got.metrics[key]
            assert r.shape == g.shape and np.isfinite(r).sum() >= 12
            np.testing.assert_allclose(g, r, rtol=0, atol=1e-9)


def test_trailing_empty_columns_of_a_spreadsheet_export_are_left_unmapped(tmp_path):
    """A table saved by a spreadsheet with two empty columns after the data (``,,`` after the
    header and after every row): refused as "column name(s) '' appear more than once", which names
    nothing to change. Unnamed columns cannot be mapped, so they may repeat; the mapped columns
    read as written."""
    fs = 10e3
    i = np.arange(3000)
    p_v = 0.1 + 0.05 * np.sin(i / 40.0)
    p = tmp_path / "sheet.csv"
    p.write_text("Time [s],Pressure [V],,\n" + "".join(f"{k / fs:.5f},{x:.6f},,\n" for k, x in zip(i, p_v)))
    (tmp_path / "m.toml").write_text('[csv]\ntime_column = "Time [s]"\n[analog.channels.p_cyl1]\n'
                                     'column = "Pressure [V]"\nunit = "bar"\nunit_per_volt = 15.0\n')
    src = CsvSource(p, tmp_path / "m.toml")
    got = np.concatenate([b.codes[:, 0] for b in src.blocks()])
    assert src._fs == fs and np.array_equal(got, np.round(p_v, 6))
    assert src.table.columns == ["Time [s]", "Pressure [V]", "", ""]
    p.write_text("Time [s],Pressure [V],Time [s]\n0,0.1,0\n")  # a named column twice is still refused
    with pytest.raises(SourceError, match=r"column name\(s\) 'Time \[s\]' appear more than once"):
        CsvSource(p, tmp_path / "m.toml")


def test_an_edge_list_with_a_header_and_blank_lines_only_says_so_without_numpy_warnings(tmp_path):
    """The header, then blank lines: the error said so but numpy's "loadtxt: input contained no data"
    warning came first (printed as a note by the command)."""
    import warnings

    p = tmp_path / "empty.csv"
    p.write_text("Time [s],crank\n\n\n")
    (tmp_path / "m.toml").write_text('[csv]\ntime_column = "Time [s]"\n[edges.crank]\ncolumn = "crank"\n')
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(SourceError, match=r"empty\.csv: edges\.crank: the file holds no data rows"):
            CsvSource(p, tmp_path / "m.toml")
