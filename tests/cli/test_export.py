"""`crankpress export --format parquet|csv`: the per-cycle table and the angle-domain traces read back
through pyarrow equal the MCAP's CycleMetrics and the CycleSet's arrays bit for bit, on the default
engine and a four-cylinder with a cylinder not indicated; a 60-2 tooth-wheel recording (its kinematics
on the tooth angles) and an angle-domain import (no kinematics: speed and acceleration NaN); the
refusals (a raw file, a file processed without pressure, a truncated and a corrupt file, an existing
output, the output being the input); the parser imports no pyarrow."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest
from helpers.own_data_files import angle_csv, doc_files

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.process.cycle_table import table_schema
from crankpress.process.dataset import load_cycles
from crankpress.process.derived import sha256_of
from crankpress.process.offline import process_recording
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording

ENGINE4 = {"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0), "bore_m": 0.0719, "stroke_m": 0.082,
           "conrod_m": 0.1375, "compression_ratio": 10.5}
CASES = ("default", "e4", "teeth", "angle")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """case -> processed recording; "raw": a raw one, "nopressure": a CAN tooth log processed (kinematics only)."""
    d = tmp_path_factory.mktemp("export")
    out = {}
    record(SimTestBed(speed_rpm=2200, load_nm=15, cycles=8, seed=4), d / "default.mcap", progress=False)
    cfg4 = SimConfig().replace(engine=ENGINE4, adc={"channels": ("p_cyl1", "p_cyl3", "p_cyl4", "p_man")})
    record(SimTestBed(config=cfg4, speed_rpm=1300, load_nm=30, cycles=8, seed=6), d / "e4.mcap", progress=False)
    for name in ("default", "e4"):
        process_recording(d / f"{name}.mcap", d / f"{name}_processed.mcap", progress=False)
        out[name] = d / f"{name}_processed.mcap"
    assert main(["record", "--source", "sim-teeth", "--crank-wheel", "60-2", "--rpm", "2800", "--load", "20",
                 "--cycles", "8", "-o", str(d / "teeth.mcap"), "-q"]) == 0
    assert main(["record", "--source", "sim-teeth", "--can", "--crank-wheel", "60-2", "--cycles", "6",
                 "-o", str(d / "can.mcap"), "-q"]) == 0
    angle_csv(d / "angle.csv")
    (d / "angle.toml").write_text(doc_files()["angle.toml"])
    assert main(["import", str(d / "angle.csv"), "--map", str(d / "angle.toml"), "-o", str(d / "angle.mcap"),
                 "-q"]) == 0
    for name, raw in (("teeth", "teeth"), ("angle", "angle"), ("nopressure", "can")):
        assert main(["process", str(d / f"{raw}.mcap"), "-o", str(d / f"{name}_processed.mcap"), "-q"]) == 0
        out[name] = d / f"{name}_processed.mcap"
    out["raw"] = d / "default.mcap"
    return out


def bits(values) -> np.ndarray:
    return np.asarray(values, dtype=np.float64).view(np.int64)


def read_back(path: Path, schema: pa.Schema) -> pa.Table:
    """A Parquet file, or a CSV file with the column types of ``schema`` (``nan`` a float NaN, not a null)."""
    if path.suffix == ".parquet":
        return pq.read_table(path)
    opts = pcsv.ConvertOptions(column_types=schema, null_values=[""], strings_can_be_null=True)
    return pcsv.read_csv(path, convert_options=opts)


def cycle_blocks(path: Path) -> list[B.CycleMetrics]:
    rows = [b for _, _, b in open_recording(path).iter_messages(["/derived/cycles"]) if isinstance(b, B.CycleMetrics)]
    return sorted(rows, key=lambda b: (b.cycle, b.cylinder))


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
@pytest.mark.parametrize("case", CASES)
def test_cycles_round_trip_bit_for_bit(files, tmp_path, case, fmt, capsys):
    out = tmp_path / f"cycles.{fmt}"
    assert main(["export", str(files[case]), "--format", fmt, "-o", str(out)]) == 0
    blocks = cycle_blocks(files[case])
    assert f"wrote {out}: {len(blocks)} rows (cycle x cylinder)" in capsys.readouterr().out
    table = read_back(out, table_schema())
    assert table.num_rows == len(blocks) > 0
    for f in fields(B.CycleMetrics):
        col, expected = table.column(f.name), [getattr(b, f.name) for b in blocks]
        if f.type in ("float", float):
            np.testing.assert_array_equal(bits(col.to_numpy()), bits(expected), err_msg=f"{case} {f.name}")
        else:
            assert col.to_pylist() == expected, f"{case} {f.name}"
    assert set(table.column("recording").to_pylist()) == {files[case].stem}
    assert table.column("source_sha256")[0].as_py() == open_recording(files[case]).metadata["provenance"][
        "source_sha256"]


def test_cycles_carry_the_operating_point_and_the_source(files, tmp_path):
    out = tmp_path / "e4.parquet"
    assert main(["export", str(files["e4"]), "-o", str(out)]) == 0
    t = pq.read_table(out)
    assert set(t.column("speed_rpm").to_pylist()) == {1300.0} and set(t.column("load_nm").to_pylist()) == {30.0}
    assert set(t.column("source_sha256").to_pylist()) == {sha256_of(files["raw"].with_name("e4.mcap"))}
    assert sorted(set(t.column("cylinder").to_pylist())) == [1, 3, 4]  # cylinder 2 is not indicated
    assert t.schema.metadata[b"crankpress.cycle_table_version"] == b"1"
    assert t.schema.field("imep_net_bar").metadata[b"unit"] == b"bar"


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
@pytest.mark.parametrize("case", ["default", "e4"])
def test_traces_equal_the_cycle_set(files, tmp_path, case, fmt):
    out = tmp_path / f"traces.{fmt}"
    assert main(["export", str(files[case]), "--format", fmt, "--what", "traces", "-o", str(out)]) == 0
    t = read_back(out, _trace_schema())
    assert t.column_names == ["recording", "cycle", "cylinder", "theta_deg", "pressure_bar", "omega_rad_s",
                              "alpha_rad_s2"]
    cs = load_cycles(files[case])
    n = cs.theta_deg.shape[1]
    cyc = t.column("cycle").to_numpy()
    cyl = t.column("cylinder").to_numpy()
    assert sorted(set(cyl.tolist())) == list(cs.cylinders)
    checked = 0
    for i, k in enumerate(cs.cycles):
        for j, c in enumerate(cs.cylinders):
            sel = np.flatnonzero((cyc == k) & (cyl == c))
            assert sel.size == n
            for name, expected in (("theta_deg", cs.theta_deg[i]), ("pressure_bar", cs.pressure_bar[i, :, j]),
                                   ("omega_rad_s", cs.omega_rad_s[i]), ("alpha_rad_s2", cs.alpha_rad_s2[i])):
                got = t.column(name).to_numpy()[sel]
                np.testing.assert_array_equal(bits(got), bits(expected), err_msg=f"{case} {k} {c} {name}")
            checked += 1
    assert checked >= 3 * len(cs.cylinders)


@pytest.mark.parametrize("case", ["default", "angle"])
def test_traces_theta_is_continuous_over_the_recording_as_the_docs_say(files, tmp_path, case):
    """docs/batch.md: theta_deg is `720 cycle + theta`, not restarted per cycle (the per-cycle angle
    `theta_deg - 720 cycle`): every cycle spans the same per-cycle window, 720 deg on from the one before."""
    out = tmp_path / "traces.parquet"
    assert main(["export", str(files[case]), "--what", "traces", "-o", str(out)]) == 0
    t = pq.read_table(out).to_pandas()
    span = t.groupby("cycle").theta_deg.agg(["min", "max"])
    assert len(span) >= 3
    np.testing.assert_array_equal(np.diff(span["min"].to_numpy()), 720.0 * np.diff(span.index.to_numpy()))
    rel = t.theta_deg - 720.0 * t.cycle
    assert rel.groupby(t.cycle).min().nunique() == 1 and rel.groupby(t.cycle).max().nunique() == 1
    assert span["min"].iloc[-1] > 720.0 * (len(span) - 1)  # the last cycle's angles are far past one cycle's
    from helpers.doc_commands import ROOT

    doc = " ".join((ROOT / "docs" / "batch.md").read_text().split())
    assert "`theta_deg` (the crank angle **continuous over the recording**, `720 cycle + theta`" in doc
    assert "the per-cycle angle is `theta_deg - 720 cycle`" in doc


def _trace_schema() -> pa.Schema:
    from crankpress.process.cycle_table import TRACE_COLUMNS

    return pa.schema([(name, kind) for name, (kind, _) in TRACE_COLUMNS.items()])


def test_tooth_wheel_traces_have_the_kinematics_on_the_tooth_grid(files, tmp_path):
    """A 60-2 wheel's kinematics are on a 6 deg grid, the pressure on 1 deg: the speed and acceleration
    at each tooth angle, NaN between (load_cycles keeps no cycle of such a file)."""
    out = tmp_path / "teeth_traces.parquet"
    assert main(["export", str(files["teeth"]), "--what", "traces", "-o", str(out)]) == 0
    t = pq.read_table(out).to_pandas()
    rec = open_recording(files["teeth"])
    pressure = sorted((b for _, _, b in rec.iter_messages(["/derived/pressure"])), key=lambda b: b.cycle)
    np.testing.assert_array_equal(bits(t["pressure_bar"]),
                                  bits(np.concatenate([b.pressure_bar.T.ravel() for b in pressure])))
    kin = {}
    for _, _, b in rec.iter_messages(["/derived/kinematics"]):
        for i in range(len(b)):
            kin[round((b.first_index + i) * b.step_deg + b.frame_offset_deg, 6)] = (b.omega_rad_s[i],
                                                                                  b.alpha_rad_s2[i])
    known = t[np.isfinite(t["omega_rad_s"])]
    assert len(known) >= len(t) // 6 * 0.9
    expected = np.array([kin[round(th, 6)] for th in known["theta_deg"]])
    np.testing.assert_array_equal(bits(known[["omega_rad_s", "alpha_rad_s2"]].to_numpy()), bits(expected))
    between = t[~np.isfinite(t["omega_rad_s"])]
    assert not any(round(th, 6) in kin for th in between["theta_deg"])


def test_angle_domain_traces_have_no_kinematics(files, tmp_path):
    out = tmp_path / "angle_traces.parquet"
    assert main(["export", str(files["angle"]), "--what", "traces", "-o", str(out)]) == 0
    t = pq.read_table(out)
    pressure = sorted((b for _, _, b in open_recording(files["angle"]).iter_messages(["/derived/pressure"])),
                      key=lambda b: b.cycle)
    n, n_cyl = pressure[0].pressure_bar.shape
    assert t.num_rows == len(pressure) * n * n_cyl
    expected = np.concatenate([b.pressure_bar.T.ravel() for b in pressure])
    np.testing.assert_array_equal(bits(t.column("pressure_bar").to_numpy()), bits(expected))
    assert np.isnan(t.column("omega_rad_s").to_numpy()).all() and np.isnan(t.column("alpha_rad_s2").to_numpy()).all()


def test_an_angle_domain_import_has_its_declared_speed(files, tmp_path):
    out = tmp_path / "angle.parquet"
    assert main(["export", str(files["angle"]), "-o", str(out)]) == 0
    t = pq.read_table(out)
    assert set(t.column("speed_rpm").to_pylist()) == {1600.0}  # the mapping's [angle] speed_rpm
    assert np.isnan(t.column("load_nm").to_numpy()).all()  # not stated


def test_default_outputs_beside_the_input(files, tmp_path, capsys):
    src = tmp_path / "run_processed.mcap"
    src.write_bytes(files["default"].read_bytes())
    assert main(["export", str(src)]) == 0
    assert main(["export", str(src), "--format", "csv", "--what", "traces"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run_processed.mcap", "run_processed_cycles.parquet",
                                                          "run_processed_traces.csv"]


def test_refusals(files, tmp_path, capsys):
    assert main(["export", str(files["raw"]), "-o", str(tmp_path / "x.parquet")]) == 2
    assert f"it is a raw recording: process it first (`crankpress process {files['raw']}`)" in capsys.readouterr().err
    assert main(["export", str(files["raw"]), "--what", "traces", "-o", str(tmp_path / "x.parquet")]) == 2
    assert "no cylinder pressures" in capsys.readouterr().err
    assert main(["export", str(files["nopressure"]), "-o", str(tmp_path / "x.csv"), "--format", "csv"]) == 2
    assert "processed without cylinder pressure" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written, no temporary file left
    out = tmp_path / "c.parquet"
    out.write_bytes(b"keep")
    assert main(["export", str(files["default"]), "-o", str(out)]) == 2
    assert "exists; crankpress never overwrites a Parquet table" in capsys.readouterr().err
    assert out.read_bytes() == b"keep"
    assert main(["export", str(files["default"]), "-o", str(out), "--overwrite"]) == 0
    assert pq.read_table(out).num_rows == len(cycle_blocks(files["default"]))
    before = files["default"].read_bytes()
    for extra in ([], ["--overwrite"]):
        assert main(["export", str(files["default"]), "--format", "parquet", "-o", str(files["default"]), *extra]) == 2
        assert "is the input" in capsys.readouterr().err
    assert files["default"].read_bytes() == before
    cut, junk = tmp_path / "cut.mcap", tmp_path / "junk.mcap"
    cut.write_bytes(files["default"].read_bytes()[:60_000])
    junk.write_bytes(b"not a recording at all")
    for bad, said in ((cut, "the recording was cut off before it was finished"), (junk, "not an MCAP file")):
        for what in ("cycles", "traces"):
            assert main(["export", str(bad), "--what", what, "-o", str(tmp_path / "z.parquet")]) == 2
            assert f"{bad}: {said}" in capsys.readouterr().err
    assert not (tmp_path / "z.parquet").exists()
    assert main(["export", str(files["default"]), "--format", "mdf4", "--what", "traces",
                 "-o", str(tmp_path / "x.mf4")]) == 2
    assert "--what: an MDF4 file holds the whole recording" in capsys.readouterr().err
    assert main(["export", str(files["e4"]), "--prediction", str(files["default"]), "-o", str(tmp_path / "p.csv"),
                 "--format", "csv"]) == 2
    assert "no reconstructed cycles (no /model/cycles messages); give a `crankpress predict` output" in \
        capsys.readouterr().err
    assert main(["export", str(files["default"]), "--what", "traces", "--prediction", str(files["default"]),
                 "-o", str(tmp_path / "y.parquet")]) == 2
    assert "--prediction: the reconstructed figures join the per-cycle table" in capsys.readouterr().err


def test_a_suffix_of_another_format_is_refused_and_gives_the_format_without_it(files, tmp_path, capsys):
    """`--format parquet -o x.csv` wrote Parquet under a .csv name: refused, naming both and what to do; without
    --format the suffix gives the format; a suffix of no format needs --format."""
    src = str(files["default"])
    for fmt, name, said in (("parquet", "x.csv", "name it x.parquet, or pass --format csv"),
                            ("csv", "x.parquet", "name it x.csv, or pass --format parquet"),
                            ("mdf4", "x.csv", "name it x.mf4, or pass --format csv"),
                            ("parquet", "x.MF4", "name it x.parquet, or pass --format mdf4"),
                            ("xlsx", "x.csv", "name it x.xlsx, or pass --format csv")):
        assert main(["export", src, "--format", fmt, "-o", str(tmp_path / name)]) == 2
        assert f"-o {tmp_path / name}: --format {fmt} writes " in (err := capsys.readouterr().err) and said in err
    assert main(["export", src, "-o", str(tmp_path / "z.dat")]) == 2
    assert "its suffix names no format of export; name a .parquet, .csv, .xlsx or .mf4 file, or pass --format" in \
        capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written
    n = len(cycle_blocks(files["default"]))
    assert main(["export", src, "-o", str(tmp_path / "c.csv")]) == 0  # the suffix gives the format
    assert (tmp_path / "c.csv").read_bytes()[:12] == b'"recording",'
    assert pcsv.read_csv(tmp_path / "c.csv").num_rows == n
    assert main(["export", src, "-o", str(tmp_path / "c.parquet")]) == 0
    assert pq.read_table(tmp_path / "c.parquet").num_rows == n
    assert main(["export", src, "-o", str(tmp_path / "c.mf4")]) == 0
    assert (tmp_path / "c.mf4").read_bytes()[:3] == b"MDF"
    assert main(["export", src, "-o", str(tmp_path / "c.xlsx")]) == 0
    assert pd.read_excel(tmp_path / "c.xlsx", sheet_name="cycles").shape[0] == n
    assert main(["export", src, "--format", "csv", "-o", str(tmp_path / "c.txt")]) == 0  # no format's suffix
    assert pcsv.read_csv(tmp_path / "c.txt").num_rows == n


def test_the_parser_imports_no_pyarrow_or_pandas():
    code = ("import sys; from crankpress.cli import build_parser; build_parser('export').parse_args(['export', 'x']);"
            "print(sorted(m for m in ('pyarrow', 'pandas', 'asammdf', 'numba', 'numpy') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": ""})
    assert res.stdout.strip() == "[]"


@pytest.mark.slow
def test_a_prediction_joins_as_reconstructed_columns(tmp_path, capsys):
    """`export --prediction`: the reconstruction's CycleMetrics beside the measured, on (cycle, cylinder)."""
    record(SimTestBed(speed_rpm=1700, load_nm=12, cycles=26, seed=9), tmp_path / "run.mcap", progress=False)
    process_recording(tmp_path / "run.mcap", tmp_path / "p.mcap", progress=False)
    assert main(["train", str(tmp_path / "p.mcap"), "-o", str(tmp_path / "m"), "--epochs", "1", "--train-cycles",
                 "10", "--val-cycles", "8", "--gap", "0", "--no-baselines", "--inputs", "alpha_synth", "-q"]) == 0
    assert main(["predict", "--model", str(tmp_path / "m.json"), str(tmp_path / "p.mcap"),
                 "-o", str(tmp_path / "pred.mcap")]) == 0
    out = tmp_path / "c.parquet"
    assert main(["export", str(tmp_path / "p.mcap"), "--prediction", str(tmp_path / "pred.mcap"), "-o", str(out)]) == 0
    df = pq.read_table(out).to_pandas().set_index(["cycle", "cylinder"])
    predicted = {(b.cycle, b.cylinder): b for _, _, b in open_recording(tmp_path / "pred.mcap").iter_messages(
        ["/model/cycles"]) if isinstance(b, B.CycleMetrics)}
    measured = {(b.cycle, b.cylinder) for b in cycle_blocks(tmp_path / "p.mcap")}
    assert 0 < len(predicted) and set(df.index) == measured | predicted.keys()  # every row of either side
    assert len(df) == len(measured | predicted.keys())
    names = [f.name for f in fields(B.CycleMetrics) if f.name not in ("cycle", "cylinder")]
    assert [c for c in df.columns if c.startswith("reconstructed_")] == [f"reconstructed_{n}" for n in names]
    for key, row in df.iterrows():
        b = predicted.get(key)
        if b is None:
            assert np.isnan(row["reconstructed_pmax_bar"]) and pd.isna(row["reconstructed_source"])
            continue
        for n in names:
            if isinstance(getattr(b, n), float):
                assert bits(row[f"reconstructed_{n}"]) == bits(getattr(b, n)), (key, n)
            else:
                assert row[f"reconstructed_{n}"] == getattr(b, n), (key, n)
    assert (df["reconstructed_pmax_bar"] != df["pmax_bar"]).any()  # measured and reconstructed side by side
    # a prediction of another recording (the same cycles and cylinders, another engine run) is refused, naming
    # both sources; the same raw recording processed again into another file is its own
    record(SimTestBed(speed_rpm=2300, load_nm=18, cycles=26, seed=10), tmp_path / "other.mcap", progress=False)
    process_recording(tmp_path / "other.mcap", tmp_path / "other_p.mcap", progress=False)
    assert {(b.cycle, b.cylinder) for b in cycle_blocks(tmp_path / "other_p.mcap")} & predicted.keys()
    capsys.readouterr()
    assert main(["export", str(tmp_path / "other_p.mcap"), "--prediction", str(tmp_path / "pred.mcap"),
                 "-o", str(tmp_path / "wrong.parquet")]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'pred.mcap'}: a prediction of another recording" in err, err
    assert "processed from run.mcap" in err and "from other.mcap" in err and "crankpress predict --model MODEL" in err
    assert not (tmp_path / "wrong.parquet").exists()
    process_recording(tmp_path / "run.mcap", tmp_path / "p_again.mcap", progress=False)
    assert main(["export", str(tmp_path / "p_again.mcap"), "--prediction", str(tmp_path / "pred.mcap"),
                 "-o", str(tmp_path / "again.parquet")]) == 0
    again = pq.read_table(tmp_path / "again.parquet")
    assert set(again.column("recording").to_pylist()) == {"p_again"}
    first = pq.read_table(out).drop_columns(["recording"]).to_pandas()
    assert again.drop_columns(["recording"]).to_pandas().equals(first)  # NaN where the first has NaN


def test_the_docs_export_commands_run_as_written(files, tmp_path, monkeypatch, capsys):
    """The `crankpress export` lines of docs/batch.md, on a processed recording in their folder."""
    import shlex

    from helpers.doc_commands import ROOT, commands

    lines = [c for c in commands(ROOT / "docs" / "batch.md") if c.startswith("crankpress export ")]
    assert len(lines) >= 2
    (tmp_path / "recordings").mkdir()
    (tmp_path / "recordings" / "nominal_processed.mcap").write_bytes(files["default"].read_bytes())
    monkeypatch.chdir(tmp_path)
    for line in lines:
        argv = shlex.split(line)[1:]
        assert main(argv) == 0, line
        out = Path(argv[argv.index("-o") + 1])
        assert out.stat().st_size > 0 and str(out) in capsys.readouterr().out


@pytest.mark.parametrize("case, what", [("e4", "cycles"), ("angle", "cycles"), ("teeth", "traces"),
                                        ("angle", "traces")])
def test_an_excel_workbook_holds_the_parquet_tables_values(files, tmp_path, case, what, capsys):
    """`--format xlsx` (or `-o x.xlsx`): one sheet named --what, a header line of the column names, every value
    of the Parquet export: floats to 16 significant digits (openpyxl writes them `%.16g`: half a unit of the
    16th digit, 5e-16 relative, and the read's own rounding, 1.1e-16; Excel shows 15), NaN as Excel's #N/A
    (pandas.read_excel: NaN), a null an empty cell."""
    import openpyxl

    pq_out, xl_out = tmp_path / "t.parquet", tmp_path / f"{case}_{what}.xlsx"
    assert main(["export", str(files[case]), "--what", what, "-o", str(pq_out)]) == 0
    assert main(["export", str(files[case]), "--what", what, "-o", str(xl_out)]) == 0
    assert f"wrote {xl_out}" in capsys.readouterr().out
    want = pq.read_table(pq_out)
    wb = openpyxl.load_workbook(xl_out, read_only=True)
    assert wb.sheetnames == [what]
    rows = list(wb[what].iter_rows(values_only=True))
    assert list(rows[0]) == want.column_names and len(rows) - 1 == want.num_rows > 0
    nans = 0
    for name, col in zip(want.column_names, zip(*rows[1:], strict=True), strict=True):
        ref = want.column(name).to_pylist()
        kind = want.schema.field(name).type
        for got, w in zip(col, ref, strict=True):
            if w is None:
                assert got is None, (name, got)
            elif kind == pa.float64() and np.isnan(w):
                assert got == "#N/A", (name, got)
                nans += 1
            elif kind == pa.float64():
                assert abs(got - w) <= 6.2e-16 * abs(w), (name, got, w)
            else:
                assert got == w and type(got) is type(w), (name, got, w)
    if case == "angle" and what == "traces":
        assert nans == 2 * want.num_rows  # no crank kinematics: speed and acceleration NaN on every row
    df = pd.read_excel(xl_out, sheet_name=what)
    assert df["pressure_bar" if what == "traces" else "pmax_bar"].notna().all()
    if nans:
        assert int(df.isna().sum().sum()) >= nans


def test_an_excel_sheet_is_refused_past_its_rows(tmp_path):
    """More rows than a sheet holds (2**20 with the header): refused before a row is written, saying to write
    CSV or Parquet; no file, no temporary file left."""
    from crankpress.process.cycle_table import XLSX_MAX_ROWS, write_table

    table = pa.table({"theta_deg": pa.array(np.arange(XLSX_MAX_ROWS + 1, dtype=np.float64))})
    with pytest.raises(ValueError, match=r"big\.xlsx: more than the 1048575 rows an Excel sheet holds .*--format "
                                         r"csv or parquet"):
        write_table(table, tmp_path / "big.xlsx", fmt="xlsx")
    assert not list(tmp_path.iterdir())
    write_table(table.slice(0, XLSX_MAX_ROWS - 1_000_000), tmp_path / "ok.xlsx", fmt="xlsx")
    assert (tmp_path / "ok.xlsx").stat().st_size > 0
