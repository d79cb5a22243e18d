"""The per-cycle result table (process/cycle_table.py): every CycleMetrics field as a typed column,
bit for bit the blocks of the MCAP and the figures of load_cycles, on a three-cylinder study engine, a
four-cylinder engine with one cylinder not indicated and a single cylinder; the campaign's hive layout
read back by pyarrow and pandas; the partition names of a batch; a prediction's figures joined."""

from __future__ import annotations

import re
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli.study import sim_config
from crankpress.process.cycle_table import (
    TABLE_VERSION,
    VERSION_KEY,
    cycle_table,
    partition_path,
    read_campaign,
    recording_key,
    trace_batches,
    trace_schema,
    trace_table,
    write_failures,
    write_partition,
    write_table,
)
from crankpress.process.dataset import METRIC_FIELDS, load_cycles
from crankpress.process.derived import sha256_of
from crankpress.process.offline import process_recording
from crankpress.recording.blocks import CycleMetrics, Marker
from crankpress.recording.reader import open_recording
from crankpress.recording.recorder import Recorder

ROOT = Path(__file__).resolve().parents[2]
#: A four-cylinder (firing order 1-3-4-2) of other geometry than the simulator's default.
ENGINE4 = {"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0), "bore_m": 0.0719, "stroke_m": 0.082,
           "conrod_m": 0.1375, "compression_ratio": 10.5}
#: A single cylinder.
ENGINE1 = {"n_cylinders": 1, "firing_tdc_deg": (0.0,), "bore_m": 0.09, "stroke_m": 0.1, "conrod_m": 0.16,
           "compression_ratio": 11.0}
#: name -> (SimConfig, speed_rpm, load_nm, the indicated cylinders)
CASES = {
    "c3": (sim_config("c").replace(adc={"channels": ("p_cyl1", "p_cyl3", "p_man")}), 1500.0, 12.0, (1, 3)),
    "e4": (SimConfig().replace(engine=ENGINE4, adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl4", "p_man")}),
           2600.0, 25.0, (1, 2, 4)),
    "e1": (SimConfig().replace(engine=ENGINE1, adc={"channels": ("p_cyl1", "p_man")}, crank_train={"j0_kg_m2": 0.2}),
           1800.0, 8.0, (1,)),
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """name -> (raw, processed) of every case: 8 cycles each."""
    d = tmp_path_factory.mktemp("cycle_table")
    out = {}
    for i, (name, (cfg, rpm, nm, _)) in enumerate(CASES.items()):
        raw, derived = d / f"{name}.mcap", d / f"{name}_processed.mcap"
        record(SimTestBed(config=cfg, speed_rpm=rpm, load_nm=nm, cycles=8, seed=11 + i), raw, progress=False)
        process_recording(raw, derived, progress=False)
        out[name] = (raw, derived)
    return out


def blocks_of(path: Path) -> list[CycleMetrics]:
    return [b for _, _, b in open_recording(path).iter_messages(["/derived/cycles"]) if isinstance(b, CycleMetrics)]


def bits(values) -> np.ndarray:
    """float64 values as their bit patterns (NaN payloads and signed zeros compared too)."""
    return np.asarray(values, dtype=np.float64).view(np.int64)


@pytest.mark.parametrize("name", list(CASES))
def test_every_field_bit_for_bit_the_mcap(runs, name):
    raw, derived = runs[name]
    table = cycle_table(derived, recording=name)
    blocks = sorted(blocks_of(derived), key=lambda b: (b.cycle, b.cylinder))
    assert table.num_rows == len(blocks) > 0
    names = [f.name for f in fields(CycleMetrics)]
    assert table.column_names == ["recording", "source_sha256", "speed_rpm", "load_nm", *names]
    for f in fields(CycleMetrics):
        col = table.column(f.name)
        expected = [getattr(b, f.name) for b in blocks]
        if f.type in ("int", int):
            assert col.type == pa.int64(), f.name
            assert col.to_pylist() == [int(v) for v in expected], f.name
        elif f.type in ("float", float):
            assert col.type == pa.float64(), f.name
            np.testing.assert_array_equal(bits(col.to_numpy()), bits(expected), err_msg=f.name)
        else:
            assert col.to_pylist() == expected, f.name
    assert set(table.column("cylinder").to_pylist()) == set(CASES[name][3])  # the one not indicated has no rows
    assert table.column("source_sha256").to_pylist() == [sha256_of(raw)] * len(blocks)
    assert table.column("speed_rpm").to_pylist() == [CASES[name][1]] * len(blocks)
    assert table.column("load_nm").to_pylist() == [CASES[name][2]] * len(blocks)
    assert set(table.column("recording").to_pylist()) == {name}


@pytest.mark.parametrize("name", list(CASES))
def test_load_cycles_and_the_table_give_the_same_numbers(runs, name):
    """Every figure load_cycles has equals the table's row of that cycle and cylinder, bit for bit."""
    _, derived = runs[name]
    cs = load_cycles(derived)
    df = cycle_table(derived, recording=name).to_pandas().set_index(["cycle", "cylinder"])
    assert cs.cylinders == CASES[name][3]
    compared = 0
    for i, k in enumerate(cs.cycles):
        for j, c in enumerate(cs.cylinders):
            if (int(k), c) not in df.index:  # a cylinder cycle the chain skipped: NaN in load_cycles
                assert all(np.isnan(cs.metrics[f][i, j]) for f in METRIC_FIELDS)
                continue
            row = df.loc[(int(k), c)]
            for f in METRIC_FIELDS:
                assert bits(cs.metrics[f][i, j]) == bits(row[f]), (k, c, f)
            compared += 1
    assert compared >= 3 * len(cs.cylinders)


def test_schema_carries_the_version_and_the_units(runs):
    schema = cycle_table(runs["c3"][1], recording="c3").schema
    assert schema.metadata[VERSION_KEY] == str(TABLE_VERSION).encode()
    unit = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}
    assert (unit["pmax_bar"], unit["mfb50_deg"], unit["heat_net_j"], unit["time_s"], unit["speed_rpm"],
            unit["dpdtheta_max_bar_deg"], unit["cycle"]) == ("bar", "deg", "J", "s", "rpm", "bar/deg", "")
    assert b"PEGGING_DRIFT" in schema.field("flags").metadata[b"description"]
    assert b"PARTIAL_BURN" in schema.field("combustion").metadata[b"description"]


def test_a_campaign_reads_back_with_pyarrow_and_pandas(runs, tmp_path):
    tables = {name: cycle_table(runs[name][1], recording=name) for name in CASES}
    for name, t in tables.items():
        path = write_partition(t, tmp_path, name)
        assert path == tmp_path / "cycles" / f"recording={name}" / "part-0.parquet"
        assert "recording" not in pq.read_schema(path).names  # the folder carries it
        assert pq.read_schema(path).metadata[VERSION_KEY] == b"1"
    assert sorted(p.name for p in (tmp_path / "cycles").rglob("*")) == sorted(
        ["part-0.parquet"] * len(CASES) + [f"recording={name}" for name in CASES])
    via_dataset = ds.dataset(tmp_path / "cycles", partitioning="hive").to_table()
    df = pd.read_parquet(tmp_path / "cycles")
    assert len(df) == via_dataset.num_rows == sum(t.num_rows for t in tables.values())
    for name, t in tables.items():
        mine = df[df["recording"].astype(str) == name].sort_values(["cycle", "cylinder"])
        np.testing.assert_array_equal(bits(mine["pmax_bar"]), bits(t.column("pmax_bar").to_numpy()))
        np.testing.assert_array_equal(mine["flags"].to_numpy(), t.column("flags").to_numpy())
    campaign = read_campaign(tmp_path)
    assert campaign.schema.field("recording").type == pa.string()
    assert sorted(set(campaign.column("recording").to_pylist())) == sorted(CASES)


def test_write_partition_replaces_atomically_and_keeps_names_that_look_like_numbers(runs, tmp_path):
    t = cycle_table(runs["c3"][1], recording="007")
    write_partition(t.slice(0, 2), tmp_path, "007")
    write_partition(t, tmp_path, "007")  # a rerun replaces the partition
    write_partition(t.slice(0, 1), tmp_path, "a b=c")
    assert sorted(p.name for p in (tmp_path / "cycles").rglob("*")) == [
        "part-0.parquet", "part-0.parquet", "recording=007", "recording=a%20b%3Dc"]  # no temporary file left
    campaign = read_campaign(tmp_path).to_pandas()
    assert sorted(campaign["recording"].unique()) == ["007", "a b=c"]
    assert (campaign["recording"] == "007").sum() == t.num_rows
    assert partition_path(tmp_path, "a b=c").is_file()


def test_failures_table(tmp_path):
    path = write_failures([("runs/bad.mcap", "not an MCAP file"), (Path("runs/cut.mcap"), "truncated", 1.5e9)],
                          tmp_path)
    assert path == tmp_path / "failures.parquet"
    t = pq.read_table(path)
    assert t.column("path").to_pylist() == ["runs/bad.mcap", "runs/cut.mcap"]
    assert t.column("reason").to_pylist() == ["not an MCAP file", "truncated"]
    assert t.column("time")[1].as_py().timestamp() == 1.5e9
    assert str(t.schema.field("time").type) == "timestamp[us, tz=UTC]"


def test_recording_key(tmp_path):
    root = tmp_path / "runs"
    assert recording_key(root / "day1" / "p1.mcap", root) == "day1__p1"
    assert recording_key(root / "p1.mcap", root) == "p1"
    keys = {recording_key(root / p, root) for p in ("day1/p1.mcap", "day2/p1.mcap", "p1.mcap")}
    assert len(keys) == 3
    with pytest.raises(ValueError, match="not under the inputs' folder"):
        recording_key(tmp_path / "elsewhere" / "p1.mcap", root)


def test_a_raw_recording_is_refused_with_what_to_do(runs):
    with pytest.raises(ValueError, match=r"c3\.mcap: no per-cycle figures .*crankpress process"):
        cycle_table(runs["c3"][0], recording="c3")


def test_a_prediction_joins_on_cycle_and_cylinder(runs, tmp_path):
    """Reconstructed figures of some cylinder cycles (a prediction file's /model/cycles): joined where they
    exist, NaN (floats) or null (integers, strings) elsewhere; a reconstructed row without a measured one
    (predict reconstructs a cycle whose cylinder `process` gave no figures) is kept, its measured side NaN."""
    derived = runs["e4"][1]
    blocks = blocks_of(derived)
    chosen = blocks[1::2]
    extra = replace(blocks[0], cycle=blocks[-1].cycle + 1, pmax_bar=33.0, source="RAGD", flags=0)
    pred = tmp_path / "pred.mcap"
    with Recorder(pred, {"prediction": {"model": "m.json"}}) as rec:
        for b in chosen:
            rec.write(replace(b, pmax_bar=b.pmax_bar + 1.0, source="RAGD", flags=4, pmax_band_bar=0.5),
                      "/model/cycles")
        rec.write(extra, "/model/cycles")
        t_out = float(chosen[0].time_s)  # as predict marks a cycle outside the model's validity range
        rec.write(Marker(t_out, "outside_validity", "its load 25 Nm lies outside the trained load range 10-10 Nm",
                         "/model/cycles", {"cycle": str(chosen[0].cycle), "speed_rpm": "2600.0"}), "/events")
        rec.write(Marker(t_out, "implausible_reconstruction", "-80..20 bar", "/model/cycles",
                         {"cycle": str(chosen[1].cycle)}), "/events")  # another kind: not outside
        rec.write(Marker(t_out, "outside_validity", "", "/other", {"cycle": str(chosen[2].cycle)}), "/events")
    t = cycle_table(derived, recording="e4", predicted=pred)
    assert t.column_names[-2:] == ["outside_validity", "implausible_reconstruction"]
    assert t.schema.field("outside_validity").type == pa.bool_() == t.schema.field("implausible_reconstruction").type
    flagged = dict(zip(zip(t.column("cycle").to_pylist(), t.column("cylinder").to_pylist()),
                       t.column("outside_validity").to_pylist(), strict=True))
    reconstructed = {(b.cycle, b.cylinder) for b in chosen} | {(extra.cycle, extra.cylinder)}
    for key, value in flagged.items():  # True on every reconstructed cylinder of that cycle, null without one
        assert value is (None if key not in reconstructed else key[0] == chosen[0].cycle), key
    assert sum(v is True for v in flagged.values()) == sum(b.cycle == chosen[0].cycle for b in chosen) >= 1
    implausible = dict(zip(zip(t.column("cycle").to_pylist(), t.column("cylinder").to_pylist()),
                           t.column("implausible_reconstruction").to_pylist(), strict=True))
    for key, value in implausible.items():  # the implausible_reconstruction marker's cycle, as the other's
        assert value is (None if key not in reconstructed else key[0] == chosen[1].cycle), key
    assert sum(v is True for v in implausible.values()) == sum(b.cycle == chosen[1].cycle for b in chosen) >= 1
    assert cycle_table(derived, recording="e4").column_names[-1] == fields(CycleMetrics)[-1].name  # no prediction
    assert t.num_rows == len(blocks) + 1  # the outer join: every row of either side
    last = t.slice(t.num_rows - 1).to_pylist()[0]
    assert (last["cycle"], last["cylinder"], last["reconstructed_pmax_bar"]) == (extra.cycle, extra.cylinder, 33.0)
    assert np.isnan(last["pmax_bar"]) and np.isnan(last["imep_net_bar"]) and last["flags"] is None
    assert last["source"] is None and last["combustion"] is None and last["reconstructed_source"] == "RAGD"
    assert (last["recording"], last["speed_rpm"], last["load_nm"]) == ("e4", 2600.0, 25.0)
    assert t.column("source").null_count == 1 and t.column("pmax_bar").is_null().to_pylist().count(True) == 0
    t = t.slice(0, len(blocks))  # the measured rows, in (cycle, cylinder) order as before
    assert t.column_names[-3] == "reconstructed_" + fields(CycleMetrics)[-1].name
    assert t.schema.field("reconstructed_pmax_bar").metadata[b"unit"] == b"bar"
    df = t.to_pandas().set_index(["cycle", "cylinder"])
    want = {(b.cycle, b.cylinder): b for b in chosen}
    for key, row in df.iterrows():
        if key in want:
            assert bits(row["reconstructed_pmax_bar"]) == bits(want[key].pmax_bar + 1.0)
            assert (row["reconstructed_source"], row["reconstructed_flags"], row["reconstructed_pmax_band_bar"]) \
                == ("RAGD", 4, 0.5)
            assert bits(row["reconstructed_mfb50_deg"]) == bits(want[key].mfb50_deg)
        else:
            assert np.isnan(row["reconstructed_pmax_bar"]) and pd.isna(row["reconstructed_source"])
            assert pd.isna(row["reconstructed_flags"])
    assert t.column("reconstructed_flags").null_count == len(blocks) - len(chosen)
    with pytest.raises(ValueError, match=r"no reconstructed cycles .*`crankpress predict` output"):
        cycle_table(derived, recording="e4", predicted=derived)
    other = tmp_path / "other_pred.mcap"  # a prediction of another recording: cycles it does not have
    with Recorder(other, {"prediction": {"model": "m.json"}}) as rec:
        rec.write(replace(chosen[0], cycle=chosen[0].cycle + 1000), "/model/cycles")
    with pytest.raises(ValueError, match=r"other_pred\.mcap: no cycle and cylinder in common with .*e4_processed"):
        cycle_table(derived, recording="e4", predicted=other)
    # a campaign of recordings with and without a prediction: every column, null where not predicted
    write_partition(cycle_table(runs["c3"][1], recording="c3"), tmp_path / "campaign", "c3")
    write_partition(t, tmp_path / "campaign", "e4")
    campaign = read_campaign(tmp_path / "campaign").to_pandas()
    assert set(t.column_names) <= set(campaign.columns)
    assert campaign.loc[campaign["recording"] == "c3", "reconstructed_pmax_bar"].isna().all()
    assert campaign.loc[campaign["recording"] == "e4", "reconstructed_pmax_bar"].notna().sum() == len(chosen)


@pytest.mark.slow
def test_the_docs_pandas_example_reads_a_campaign(runs, tmp_path, capsys):
    """docs/batch.md's example, as docs/campaign_figure.py runs it, on a campaign of two engines."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("campaign_figure", ROOT / "docs" / "campaign_figure.py")
    figure = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(figure)
    for name in CASES:
        write_partition(cycle_table(runs[name][1], recording=name), tmp_path / "results", name)
    png = figure.run_example(tmp_path)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = capsys.readouterr().out
    for rpm, nm in ((1500, 12), (2600, 25), (1800, 8)):  # one line of means and deviations per operating point
        assert re.search(rf"^{rpm}\.0\s+{nm}\.0\s+\d", summary, re.M), summary


def test_trace_batches_stream_the_rows_of_the_trace_table(runs, tmp_path):
    """Batches of a few cycles, written one at a time as Parquet and CSV, give trace_table's rows."""
    derived = runs["e4"][1]
    whole = trace_table(derived, recording="e4")
    parts = list(trace_batches(derived, recording="e4", cycles_per_batch=2))
    cycles = len(set(whole.column("cycle").to_pylist()))
    assert len(parts) == -(-cycles // 2) > 2
    assert pa.Table.from_batches(parts).equals(whole)
    for fmt in ("parquet", "csv"):
        out = write_table(trace_batches(derived, recording="e4", cycles_per_batch=3), tmp_path / f"t.{fmt}", fmt=fmt,
                          schema=trace_schema())
        back = pq.read_table(out) if fmt == "parquet" else pcsv.read_csv(
            out, convert_options=pcsv.ConvertOptions(column_types=trace_schema(), null_values=[""]))
        assert back.num_rows == whole.num_rows
        for name in ("theta_deg", "pressure_bar", "omega_rad_s", "alpha_rad_s2"):
            np.testing.assert_array_equal(bits(back.column(name).to_numpy()), bits(whole.column(name).to_numpy()))
        assert back.column("cycle").to_pylist() == whole.column("cycle").to_pylist()
