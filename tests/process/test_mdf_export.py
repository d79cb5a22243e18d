"""MDF4 export round trip: export with crankpress, read back with asammdf, compare with the MCAP blocks.

A four-cylinder simulated recording at 2200 rpm (raw and processed), an angle-domain import
and a 60-2 tooth wheel from a CAN log; the raw codes must read back exactly, the derived
values exactly (written as float64), every master with its sync type and unit.
"""

import json
import math

import can
import numpy as np
import pytest
from asammdf import MDF
from asammdf.blocks import v4_constants as v4c
from helpers.can_logs import ecu
from helpers.own_data_files import angle_csv, doc_files

import crankpress.process.mdf_export as mdf_export
from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.process.derived import sha256_of
from crankpress.process.mdf_export import CYCLE_FIELDS, export_mdf4
from crankpress.process.offline import process_recording
from crankpress.recording.output import OutputExistsError, OutputIsInputError
from crankpress.recording.reader import RecordingError, open_recording

FOUR_CYL = SimConfig().replace(engine={"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436,
                                       "compression_ratio": 10.3, "n_cylinders": 4,
                                       "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                               crank_train={"j0_kg_m2": 0.14}, adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3",
                                                                                "p_cyl4")})


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Raw, processed, angle-domain and tooth-wheel recordings and their MDF4 exports (summaries too)."""
    d = tmp_path_factory.mktemp("mdf")
    record(SimTestBed(config=FOUR_CYL, speed_rpm=2200, load_nm=30, cycles=6, seed=11), d / "raw.mcap",
           progress=False)
    process_recording(d / "raw.mcap", d / "der.mcap", progress=False)
    angle_csv(d / "angle.csv")
    (d / "angle.toml").write_text(doc_files()["angle.toml"])
    assert main(["import", str(d / "angle.csv"), "--map", str(d / "angle.toml"), "-o", str(d / "angle.mcap"),
                 "-q"]) == 0
    writer = can.BLFWriter(str(d / "vehicle.blf"))
    for m in ecu(False).frames():
        writer.on_message_received(m)
    writer.stop()
    assert main(["import", str(d / "vehicle.blf"), "-o", str(d / "teeth.mcap"), "-q"]) == 0
    summaries = {name: export_mdf4(d / f"{name}.mcap", d / f"{name}.mf4")
                 for name in ("raw", "der", "angle", "teeth")}
    return d, summaries


def _blocks(path, topic):
    return [b for _, _, b in open_recording(path).iter_messages([topic])]


def _group(mdf, acq_name):
    names = [g.channel_group.acq_name for g in mdf.groups]
    assert acq_name in names, names
    return names.index(acq_name)


def _master(mdf, group):
    ch = mdf.groups[group].channels[0]
    assert ch.channel_type == v4c.CHANNEL_TYPE_MASTER
    return ch


def test_raw_adc_codes_read_back_exactly_with_the_scaling_as_conversion(files):
    d, _ = files
    adc = _blocks(d / "raw.mcap", "/raw/adc")
    codes = np.concatenate([b.codes for b in adc])
    rows = np.concatenate([b.first_sample + np.arange(len(b)) for b in adc])
    with MDF(d / "raw.mf4") as mdf:
        g = _group(mdf, "adc")
        assert _master(mdf, g).sync_type == v4c.SYNC_TYPE_TIME and _master(mdf, g).unit == "s"
        for j, ch in enumerate(adc[0].channels):
            raw = mdf.get(ch.name, group=g, raw=True)
            assert raw.samples.dtype == np.int16 and np.array_equal(raw.samples, codes[:, j])
            np.testing.assert_array_equal(raw.timestamps, rows / adc[0].sample_rate_hz)
            phys = mdf.get(ch.name, group=g)
            assert phys.unit == ch.unit == "bar"
            expect = np.concatenate([b.values(ch.name) for b in adc])
            np.testing.assert_allclose(phys.samples, expect, rtol=1e-12, atol=1e-12)
            assert np.ptp(phys.samples) > 1.0  # real pressure swings, not zeros


def test_counter_ticks_exact_on_the_edge_time_master(files):
    d, _ = files
    meta = open_recording(d / "raw.mcap").metadata["sensors"]["counters"]
    with MDF(d / "raw.mf4") as mdf:
        for train in ("rev", "deg"):
            blocks = _blocks(d / "raw.mcap", f"/raw/encoder/{train}")
            ticks = np.concatenate([b.ticks for b in blocks])
            g = _group(mdf, f"encoder {train}")
            s = mdf.get(f"{train}_ticks", group=g, raw=True)
            assert s.unit == "ticks" and np.array_equal(s.samples, ticks)
            # oracle: unwrap mod 2**32 from the counter value at the trigger
            unwrapped = (ticks.astype(np.int64) - meta["start_ticks"]) % (1 << 32)
            unwrapped = unwrapped[0] + np.concatenate([[0], np.cumsum(np.diff(ticks.astype(np.int64)) % (1 << 32))])
            np.testing.assert_array_equal(s.timestamps, unwrapped / meta["timebase_hz"])
            assert np.array_equal(mdf.get(f"{train}_edge", group=g).samples, np.arange(ticks.size))
    deg_per_s = 360 * 2200 / 60
    assert np.median(np.diff(s.timestamps)) == pytest.approx(1 / deg_per_s, rel=0.01)  # 1 deg marks at 2200 rpm


def test_derived_traces_on_an_angle_master_continuous_over_the_recording(files):
    d, summaries = files
    cp = _blocks(d / "der.mcap", "/derived/pressure")
    kin = _blocks(d / "der.mcap", "/derived/kinematics")
    merged = _blocks(d / "der.mcap", "/derived/merged")
    cyl = open_recording(d / "der.mcap").metadata["provenance"]["indicated_cylinders"]
    assert cyl == [1, 2, 3, 4] and len(cp) >= 4
    with MDF(d / "der.mf4") as mdf:
        for name in ("pressure", "merged", "kinematics"):
            m = _master(mdf, _group(mdf, name))
            assert m.sync_type == v4c.SYNC_TYPE_ANGLE and m.unit == "deg" and m.name == "crank_angle"
        g = _group(mdf, "pressure")
        theta = np.concatenate([b.theta0_deg + b.step_deg * np.arange(b.pressure_bar.shape[0]) for b in cp])
        for j, c in enumerate(cyl):
            s = mdf.get(f"pressure_cyl{c}_bar", group=g)
            assert s.unit == "bar"
            np.testing.assert_array_equal(s.timestamps, theta)
            np.testing.assert_array_equal(s.samples, np.concatenate([b.pressure_bar[:, j] for b in cp]))
        assert np.all(np.diff(theta) > 0) and theta[-1] - theta[0] > 720 * (len(cp) - 1)  # 720 cycle + theta
        s = mdf.get("pressure_merged_bar", group=_group(mdf, "merged"))
        np.testing.assert_array_equal(s.samples, np.concatenate([b.pressure_bar for b in merged]))
        g = _group(mdf, "kinematics")
        for name, unit in (("omega_rad_s", "rad/s"), ("alpha_rad_s2", "rad/s^2"), ("t_s", "s")):
            s = mdf.get(name, group=g)
            assert s.unit == unit
            np.testing.assert_array_equal(s.samples, np.concatenate([getattr(b, name) for b in kin]))
        np.testing.assert_array_equal(s.timestamps, np.concatenate(
            [(b.first_index + np.arange(len(b))) * b.step_deg + b.frame_offset_deg for b in kin]))
        assert np.mean(mdf.get("omega_rad_s", group=g).samples) == pytest.approx(2200 * math.pi / 30, rel=0.01)
    assert "raw.mcap" in summaries["der"] and "no raw data" in summaries["der"]


def test_per_cycle_groups_equal_the_cycle_metrics(files):
    d, _ = files
    metrics = _blocks(d / "der.mcap", "/derived/cycles")
    assert {m.cylinder for m in metrics} == {1, 2, 3, 4}
    assert "pmax_bar" in CYCLE_FIELDS and "peg_departure_bar" in CYCLE_FIELDS and "flags" in CYCLE_FIELDS
    with MDF(d / "der.mf4") as mdf:
        for c in (1, 2, 3, 4):
            rows = [m for m in metrics if m.cylinder == c]
            g = _group(mdf, f"cycles cylinder {c}")
            m = _master(mdf, g)
            assert m.name == "cycle" and m.sync_type == v4c.SYNC_TYPE_INDEX
            for name in CYCLE_FIELDS:
                s = mdf.get(name, group=g)
                np.testing.assert_array_equal(s.timestamps, [r.cycle for r in rows])
                np.testing.assert_array_equal(s.samples, [getattr(r, name) for r in rows], err_msg=name)
            assert mdf.get("pmax_bar", group=g).unit == "bar"
            assert mdf.get("dpdtheta_max_bar_deg", group=g).unit == "bar/deg"
            assert mdf.get("heat_net_j", group=g).unit == "J"
            assert 20 < np.nanmean(mdf.get("pmax_bar", group=g).samples) < 150


def test_every_channel_has_a_unit_and_the_header_comment_parses_as_json(files):
    d, _ = files
    for name in ("raw", "der", "angle", "teeth"):
        meta = open_recording(d / f"{name}.mcap").metadata
        with MDF(d / f"{name}.mf4") as mdf:
            assert mdf.version == "4.10"
            units = {(gp.channel_group.acq_name, ch.name): ch.unit for gp in mdf.groups for ch in gp.channels}
            assert units and all(units.values()), [k for k, u in units.items() if not u]
            head = json.loads(mdf.header.description)
            assert head["source_sha256"] == sha256_of(d / f"{name}.mcap")
            assert head["source_file"] == f"{name}.mcap"
            assert head["metadata"] == json.loads(json.dumps(meta))
            if name != "teeth":  # a CAN log says nothing of its engine
                assert head["metadata"]["engine"]["n_cylinders"] in (3, 4)
            props = mdf.header._common_properties
            assert props["source_sha256"] == head["source_sha256"]
            if "test_point" in meta:
                assert json.loads(props["test_point"]) == json.loads(json.dumps(meta["test_point"]))
    with MDF(d / "der.mf4") as mdf:
        assert json.loads(mdf.header.description)["metadata"]["provenance"]["indicated_cylinders"] == [1, 2, 3, 4]


def test_angle_domain_import_exports_its_samples_on_the_files_angle_axis(files):
    d, summaries = files
    rec = open_recording(d / "angle.mcap")
    ax = rec.metadata["angle_domain"]
    adc = sorted(_blocks(d / "angle.mcap", "/raw/adc"), key=lambda b: b.first_sample)
    with MDF(d / "angle.mf4") as mdf:
        g = _group(mdf, "adc")
        m = _master(mdf, g)
        assert m.sync_type == v4c.SYNC_TYPE_ANGLE and m.unit == "deg"
        s = mdf.get("p_cyl2", group=g)
        k, i = np.divmod(np.arange(sum(len(b) for b in adc)), ax["rows_per_cycle"])
        np.testing.assert_array_equal(s.timestamps, 720.0 * (ax["first_cycle"] + k) + ax["first_deg"]
                                      + i * ax["step_deg"])
        np.testing.assert_allclose(s.samples, np.concatenate([b.values("p_cyl2") for b in adc]), rtol=1e-12)
        assert np.array_equal(mdf.get("p_cyl2", group=g, raw=True).samples, np.concatenate([b.codes[:, 1]
                                                                                             for b in adc]))
    assert "from angle.mcap (a raw angle-domain recording)" in summaries["angle"]


def test_tooth_wheel_ticks_exact_on_their_time(files):
    d, summaries = files
    teeth = _blocks(d / "teeth.mcap", "/raw/teeth/crank")
    ticks = np.concatenate([b.ticks for b in teeth])
    with MDF(d / "teeth.mf4") as mdf:
        g = _group(mdf, "teeth crank")
        s = mdf.get("crank_ticks", group=g, raw=True)
        assert np.array_equal(s.samples, ticks)
        assert np.array_equal(mdf.get("crank_gap", group=g).samples, np.concatenate([b.gap for b in teeth]))
        dt = np.diff(s.timestamps)
        assert np.all(dt > 0)
        # 58 teeth per revolution at 1500 rpm: a pitch of 6 deg = 1/1500 s, the gap three pitches
        assert np.median(dt) == pytest.approx(6 / (360 * 1500 / 60), rel=0.02)
        gaps = s.timestamps[np.concatenate([b.gap for b in teeth]).astype(bool)]
        assert np.median(np.diff(gaps)) == pytest.approx(60 / 1500, rel=0.01)
        frames = _blocks(d / "teeth.mcap", "/raw/can/can0")
        g = _group(mdf, "can can0")
        ids = mdf.get("arbitration_id", group=g)
        assert np.array_equal(ids.samples, np.concatenate([b.arbitration_id for b in frames]))
        np.testing.assert_array_equal(ids.timestamps, np.concatenate([b.timestamp_s for b in frames]))
        data, dlc = mdf.get("data", group=g).samples, mdf.get("dlc", group=g).samples
        payloads = [p for b in frames for p in b.payloads()]
        assert data.shape == (len(payloads), 64) and [len(p) for p in payloads] == list(dlc)
        assert all(bytes(row[:n]) == p and not row[n:].any() for row, n, p in zip(data, dlc, payloads, strict=True))
    assert "can can0" in summaries["teeth"]


def test_written_in_many_small_appends_reads_back_the_same(files, monkeypatch):
    """The stream path (a group filled in many ``extend`` calls) gives the same values as one append."""
    d, _ = files
    monkeypatch.setattr(mdf_export, "FLUSH_BYTES", 512)  # a cycle row is 280 bytes
    export_mdf4(d / "raw.mcap", d / "raw_small.mf4")
    export_mdf4(d / "der.mcap", d / "der_small.mf4")
    for name, group, channel in (("raw", "adc", "p_cyl3"), ("raw", "encoder deg", "deg_ticks"),
                                 ("der", "pressure", "pressure_cyl4_bar"), ("der", "cycles cylinder 2", "mfb50_deg")):
        with MDF(d / f"{name}.mf4") as one, MDF(d / f"{name}_small.mf4") as many:
            a = one.get(channel, group=_group(one, group), raw=True)
            b = many.get(channel, group=_group(many, group), raw=True)
            assert a.samples.size >= 5
            np.testing.assert_array_equal(a.samples, b.samples)
            np.testing.assert_array_equal(a.timestamps, b.timestamps)


def test_refuses_an_existing_output_the_input_and_a_file_that_is_no_recording(files, tmp_path):
    d, _ = files
    before = (d / "raw.mf4").read_bytes()
    with pytest.raises(OutputExistsError, match="--overwrite"):
        export_mdf4(d / "raw.mcap", d / "raw.mf4")
    assert (d / "raw.mf4").read_bytes() == before
    with pytest.raises(OutputIsInputError, match="input"):
        export_mdf4(d / "raw.mcap", d / "raw.mcap", overwrite=True)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(RecordingError, match="bad.mcap"):
        export_mdf4(bad, tmp_path / "bad.mf4")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((d / "raw.mcap").read_bytes()[:200_000])  # a crash: no summary at the end
    with pytest.raises(RecordingError, match="cut.mcap.*crankpress recover"):
        export_mdf4(cut, tmp_path / "cut.mf4")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap", "cut.mcap"]  # no output, no temporary file
    assert (d / "raw.mf4").read_bytes() == before
    out = tmp_path / "out.mf4"
    out.write_bytes(before)
    export_mdf4(d / "der.mcap", out, overwrite=True)
    with MDF(out) as mdf:
        assert "pressure" in [g.channel_group.acq_name for g in mdf.groups]


def test_a_recording_with_only_a_cycle_less_crank_writes_no_empty_groups(tmp_path):
    """A coast-down (no pressure channels processed into cycles) exports its raw groups only, none empty."""
    record(SimTestBed(mode="coast_down"), tmp_path / "coast.mcap", progress=False)
    summary = export_mdf4(tmp_path / "coast.mcap", tmp_path / "coast.mf4")
    with MDF(tmp_path / "coast.mf4") as mdf:
        names = [g.channel_group.acq_name for g in mdf.groups]
        assert "encoder deg" in names
        assert all(g.channel_group.cycles_nr > 0 for g in mdf.groups)
    assert "encoder deg" in summary


def test_a_partly_indicated_engine_names_its_pressure_columns_by_cylinder(tmp_path):
    """Four cylinders, only cylinder 3 indicated: the one pressure column and cycle group are cylinder 3's."""
    cfg = FOUR_CYL.replace(adc={"channels": ("p_cyl3", "p_man")})
    record(SimTestBed(config=cfg, speed_rpm=1300, load_nm=20, cycles=4, seed=2), tmp_path / "r.mcap", progress=False)
    process_recording(tmp_path / "r.mcap", tmp_path / "p.mcap", progress=False)
    export_mdf4(tmp_path / "p.mcap", tmp_path / "p.mf4")
    cp = _blocks(tmp_path / "p.mcap", "/derived/pressure")
    with MDF(tmp_path / "p.mf4") as mdf:
        names = [g.channel_group.acq_name for g in mdf.groups]
        assert [n for n in names if n.startswith("cycles")] == ["cycles cylinder 3"]
        g = _group(mdf, "pressure")
        assert [ch.name for ch in mdf.groups[g].channels] == ["crank_angle", "cycle", "pressure_cyl3_bar"]
        np.testing.assert_array_equal(mdf.get("pressure_cyl3_bar", group=g).samples,
                                      np.concatenate([b.pressure_bar[:, 0] for b in cp]))


def test_a_prediction_exports_its_model_topics_as_model_groups(files, tmp_path):
    """A file laid out as `crankpress predict` writes it (/derived/merged, the measured trace, beside /model/merged
    and /model/cycles): groups prefixed `model`, named a prediction (not a processed recording) in the summary and
    the header."""
    from dataclasses import replace

    from crankpress.recording.recorder import Recorder

    d, _ = files
    rec = open_recording(d / "der.mcap")
    meta = {k: v for k, v in rec.metadata.items() if k in ("source", "engine", "test_point", "provenance")}
    meta["prediction"] = {"model": "m.json", "recording": "der.mcap"}
    merged = _blocks(d / "der.mcap", "/derived/merged")
    cycles = [replace(m, source="narx", pmax_bar=m.pmax_bar + 1.0) for m in _blocks(d / "der.mcap", "/derived/cycles")]
    with Recorder(tmp_path / "pred.mcap", meta) as out:
        for b in merged:
            out.write(b, "/derived/merged")
            out.write(b, "/model/merged")
        for m in cycles:
            out.write(m, "/model/cycles")
    summary = export_mdf4(tmp_path / "pred.mcap", tmp_path / "pred.mf4")
    assert "from pred.mcap (a prediction)" in summary and "model merged" in summary
    assert "a prediction holds no raw data: the raw channels are in its raw recording" in summary
    assert "processed" not in summary
    with MDF(tmp_path / "pred.mf4") as mdf:
        assert json.loads(mdf.header.description)["kind"] == "prediction"
        g = _group(mdf, "model cycles cylinder 3")
        assert "source narx" in mdf.groups[g].channel_group.comment
        np.testing.assert_array_equal(mdf.get("pmax_bar", group=g).samples,
                                      [m.pmax_bar for m in cycles if m.cylinder == 3])
        s = mdf.get("pressure_merged_bar", group=_group(mdf, "model merged"))
        np.testing.assert_array_equal(s.samples, np.concatenate([b.pressure_bar for b in merged]))
        assert _master(mdf, _group(mdf, "model merged")).sync_type == v4c.SYNC_TYPE_ANGLE


def test_a_recording_that_lost_a_counter_block_exports_the_rest_on_their_times(files, tmp_path):
    """A lost /raw/encoder/deg block: the edges around it keep their edge numbers and times, the summary says so."""
    from crankpress.recording.recorder import Recorder

    d, _ = files
    rec = open_recording(d / "raw.mcap")
    lost = rec.blocks("/raw/encoder/deg")[2]
    with Recorder(tmp_path / "lossy.mcap", rec.metadata) as out:
        for topic, _, b in rec.iter_messages(["/raw/encoder/rev", "/raw/encoder/deg"]):
            if b.first_edge != lost.first_edge or topic != "/raw/encoder/deg":
                out.write(b, topic)
    summary = export_mdf4(tmp_path / "lossy.mcap", tmp_path / "lossy.mf4")
    assert f"/raw/encoder/deg {len(lost)}" in summary
    with MDF(d / "raw.mf4") as whole, MDF(tmp_path / "lossy.mf4") as mdf:
        a = whole.get("deg_ticks", group=_group(whole, "encoder deg"))
        b = mdf.get("deg_ticks", group=_group(mdf, "encoder deg"))
        keep = ~np.isin(np.arange(a.samples.size), lost.first_edge + np.arange(len(lost)))
        np.testing.assert_array_equal(b.samples, a.samples[keep])
        np.testing.assert_array_equal(b.timestamps, a.timestamps[keep])
        np.testing.assert_array_equal(mdf.get("deg_edge", group=_group(mdf, "encoder deg")).samples,
                                      np.flatnonzero(keep))
