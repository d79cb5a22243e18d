"""MDF4 import: an MDF4 written by asammdf imports to the blocks of the equivalent TDMS (or CSV
angle-domain export), bit for bit; channels by name across groups; clear errors."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

asammdf = pytest.importorskip("asammdf")
nptdms = pytest.importorskip("nptdms")

from asammdf import MDF, Signal  # noqa: E402
from helpers.mdf import write_mf4  # noqa: E402
from helpers.tdms import MAP, PICKUP_MAP, _write_tdms, check_started_apart, pickup_and_pressure  # noqa: E402
from helpers.teeth import FS, tooth_signal  # noqa: E402

from crankpress.acquire.angle_import import AngleSource  # noqa: E402
from crankpress.acquire.capture import record  # noqa: E402
from crankpress.acquire.mdf_import import MdfSource, master_rate_hz  # noqa: E402
from crankpress.acquire.sim.config import SimConfig  # noqa: E402
from crankpress.acquire.sim.testbed import SimTestBed  # noqa: E402
from crankpress.acquire.sources import SourceError, source_for_file  # noqa: E402
from crankpress.acquire.tdms_import import TdmsSource  # noqa: E402
from crankpress.cli import main  # noqa: E402
from crankpress.recording.blocks import AnalogBlock, CounterBlock, ToothBlock  # noqa: E402
from crankpress.recording.info import RecordingKind  # noqa: E402
from crankpress.recording.reader import open_recording  # noqa: E402


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    d = tmp_path_factory.mktemp("mdf")
    cfg = SimConfig().replace(adc={"sample_rate_hz": 20e3})
    record(SimTestBed(cfg, speed_rpm=1800.0, load_nm=20.0, cycles=4, seed=3), d / "orig.mcap", progress=False)
    return open_recording(d / "orig.mcap")


def same(a, b, path="block"):
    """Whether two blocks (or their fields) are equal bit for bit: types, dtypes, values; else AssertionError."""
    assert type(a) is type(b), f"{path}: {type(a).__name__} != {type(b).__name__}"
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), path
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{path}[{i}]")
    else:
        assert a == b and type(a) is type(b), f"{path}: {a!r} != {b!r}"


def _mapping(tmp_path, text=MAP, name="map.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_mdf4_gives_the_blocks_of_the_equivalent_tdms(tmp_path, original):
    mapping = _mapping(tmp_path)
    mf4 = write_mf4(tmp_path / "run.mf4", original)
    tdms = _write_tdms(tmp_path / "run.tdms", original)
    assert source_for_file(mf4) is MdfSource and source_for_file("RUN.MDF") is MdfSource
    with MdfSource(mf4, mapping) as m, TdmsSource(tdms, mapping) as t:
        got, want = list(m.blocks()), list(t.blocks())
        m_md, t_md = m.metadata(), t.metadata()
        assert m.recording_kind() is t.recording_kind() is RecordingKind.ENCODER
    assert len(got) == len(want) > 5
    assert {type(b) for b in got} == {CounterBlock, AnalogBlock}
    for i, (a, b) in enumerate(zip(got, want)):
        same(a, b, f"block {i}")
    assert m_md["sensors"] == t_md["sensors"]  # every scaling and the counters' trigger from the same properties
    assert m_md["sensors"]["counters"]["trigger_ticks"] == int(original.blocks("/raw/encoder/rev")[0].ticks[0])
    assert (m_md["mdf"]["file"], m_md["mdf"]["version"]) == ("run.mf4", "4.10")
    assert m_md["mdf"]["header"]["comment"] == "rig sim" and m_md["mdf"]["mapping"] == MAP
    assert m_md["mdf"]["header"]["properties"] == {"operator": "test"}  # as the TDMS file's root properties
    assert t_md["tdms"]["properties"]["operator"] == "test"
    adc = np.concatenate([b.codes for b in original.blocks("/raw/adc")])
    np.testing.assert_array_equal(np.concatenate([b.codes for b in got if isinstance(b, AnalogBlock)]), adc)


def test_linear_conversion_is_the_scaling_like_a_daqmx_linear_chain(tmp_path, original):
    """Raw int16 codes under a linear conversion to bar are recorded as codes with the conversion as
    their scaling, as TDMS codes under a DAQmx linear scale are; values = "physical" gives the
    converted float64 values instead."""
    mapping = _mapping(tmp_path)
    mf4 = write_mf4(tmp_path / "lin.mf4", original, linear=True)

    def ni_scale(j, ch, props):
        a, b = ch.volts_per_code * ch.unit_per_volt, ch.volts_offset * ch.unit_per_volt + ch.unit_offset
        return {"NI_Scale[0]_Scale_Type": "Linear", "NI_Scale[0]_Linear_Slope": a, "NI_Scale[0]_Linear_Y_Intercept": b,
                "NI_Number_Of_Scales": np.int32(1), "unit_string": ch.unit, "wf_increment": props["wf_increment"]}

    tdms = _write_tdms(tmp_path / "lin.tdms", original, channel_props=ni_scale)
    with MdfSource(mf4, mapping) as m, TdmsSource(tdms, mapping) as t:
        got, want = list(m.blocks()), list(t.blocks())
        md = m.metadata()["sensors"]["adc"]["p_cyl1"]
    for i, (a, b) in enumerate(zip(got, want, strict=True)):
        same(a, b, f"block {i}")
    adc = [b for b in got if isinstance(b, AnalogBlock)]
    ch = original.blocks("/raw/adc")[0].channels[0]
    assert adc[0].codes.dtype == np.int16 and adc[0].channels[0].volts_per_code == ch.volts_per_code * ch.unit_per_volt
    assert md["stored"] == "int16 codes" and md["scaling"].startswith("MDF conversion linear (a 0.0183105469")

    phys = _mapping(tmp_path, MAP.replace('channel = "Cylinder 1"\n', 'channel = "Cylinder 1"\nvalues = "physical"\n'),
                    "phys.toml")
    with MdfSource(mf4, phys) as m:
        adc_p = [b for b in m.blocks() if isinstance(b, AnalogBlock)]
        assert m.metadata()["sensors"]["adc"]["p_cyl1"]["stored"] == "scaled float64"
    with MDF(str(mf4)) as f:
        converted = f.get("Cylinder 1").samples
    assert adc_p[0].codes.dtype == np.float64
    assert np.array_equal(np.concatenate([b.codes[:, 0] for b in adc_p]), converted)
    assert (adc_p[0].channels[0].volts_per_code, adc_p[0].channels[0].volts_offset) == (1.0, 0.0)
    np.testing.assert_array_equal(np.concatenate([b.codes[:, 1] for b in adc_p]),  # the others stay codes
                                  np.concatenate([b.codes[:, 1] for b in adc]))


def test_the_mapping_of_the_docs_reads_a_linear_and_a_table_conversion(tmp_path, original):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "importing.md").read_text()
    body = text.split("## MDF4 (ASAM MDF)", 1)[1].split("\n## ", 1)[0]
    (doc_map,) = re.findall(r"```toml\n(.*?)```", body, re.S)
    chans = original.blocks("/raw/adc")[0].channels
    a_bar = {c.name: c.volts_per_code * c.unit_per_volt for c in chans}

    def convert(ch):
        if ch.name == "p_man":  # an interpolating table, codes -> kPa
            return {"raw_0": 0.0, "phys_0": 0.0, "raw_1": 32767.0, "phys_1": 32767.0 * a_bar["p_man"] * 100.0,
                    "interpolation": True}, "kPa"
        return {"a": a_bar[ch.name], "b": 0.0}, "bar"

    mf4 = write_mf4(tmp_path / "bed.mf4", original, convert=convert)
    with MdfSource(mf4, _mapping(tmp_path, doc_map)) as src:
        adc = [b for b in src.blocks() if isinstance(b, AnalogBlock)]
        md = src.metadata()["sensors"]["adc"]
    assert [c.name for c in adc[0].channels] == ["p_cyl1", "p_man"]
    assert adc[0].codes.dtype == np.float64  # one physical channel: the block holds float64
    orig = original.blocks("/raw/adc")
    np.testing.assert_array_equal(np.concatenate([b.codes[:, 0] for b in adc]),
                                  np.concatenate([b.codes[:, 0] for b in orig]))
    for role in ("p_cyl1", "p_man"):
        np.testing.assert_allclose(np.concatenate([b.values(role) for b in adc]),
                                   np.concatenate([b.values(role) for b in orig]), rtol=1e-12, atol=1e-12)
    assert md["p_cyl1"]["stored"] == "int16 codes" and md["p_man"]["stored"] == "scaled float64"
    assert md["p_man"]["scaling"].startswith("MDF conversion tabi")


def test_an_mdf3_file_reads_like_the_mdf4_it_was_converted_from(tmp_path, original):
    mf4 = write_mf4(tmp_path / "lin.mf4", original, linear=True)
    with MDF(str(mf4)) as f:
        f.convert("3.30").save(tmp_path / "lin.mdf", overwrite=True)
    # MDF3 has no acquisition names nor XML comments: the channels by name alone, the timebase stated
    text = MAP.replace('group = "Encoder"\n', "timebase_hz = 80e6\n").replace('group = "ADC"\n', "")
    mapping = _mapping(tmp_path, text, "v3.toml")
    with MdfSource(tmp_path / "lin.mdf", mapping) as m3, MdfSource(mf4, mapping) as m4:
        got, want = list(m3.blocks()), list(m4.blocks())
        assert m3.metadata()["mdf"]["version"] == "3.30"
    for i, (a, b) in enumerate(zip(got, want, strict=True)):
        same(a, b, f"block {i}")


def test_an_mdf4_export_of_a_recording_imports_back_to_its_raw_data(tmp_path, original):
    """crankpress export --format mdf4, then import: the counters and ADC codes as recorded, the
    values as the export's conversions give them (the scaling folded into one linear step)."""
    from crankpress.process.mdf_export import export_mdf4

    mf4 = tmp_path / "export.mf4"
    export_mdf4(original.path, mf4)
    text = ('[counters.rev]\ngroup = "encoder rev"\nchannel = "rev_ticks"\n'  # the timebase: the export's
            '[counters.deg]\nchannel = "deg_ticks\\\\encoder deg"\n'
            + "".join(f'[analog.channels.{r}]\ngroup = "adc"\nchannel = "{r}"\n'
                      for r in ("p_cyl1", "p_cyl2", "p_cyl3", "p_man")))
    with MdfSource(mf4, _mapping(tmp_path, text, "back.toml")) as src:
        got = list(src.blocks())
        md = src.metadata()
    for role in ("rev", "deg"):
        mine = [b for b in got if isinstance(b, CounterBlock) and b.channel == role]
        np.testing.assert_array_equal(np.concatenate([b.ticks for b in mine]),
                                      np.concatenate([b.ticks for b in original.blocks(f"/raw/encoder/{role}")]))
    assert md["sensors"]["counters"]["trigger_ticks"] == int(original.blocks("/raw/encoder/rev")[0].ticks[0])
    assert [b.timebase_hz for b in got if isinstance(b, CounterBlock)][:1] == [80e6]
    adc, orig = [b for b in got if isinstance(b, AnalogBlock)], original.blocks("/raw/adc")
    np.testing.assert_array_equal(np.concatenate([b.codes for b in adc]), np.concatenate([b.codes for b in orig]))
    assert adc[0].sample_rate_hz == orig[0].sample_rate_hz
    for role in ("p_cyl1", "p_man"):
        np.testing.assert_allclose(np.concatenate([b.values(role) for b in adc]),
                                   np.concatenate([b.values(role) for b in orig]), rtol=1e-15, atol=1e-12)


def test_a_name_in_several_groups_is_chosen_by_group_or_backslash(tmp_path, original):
    mf4 = write_mf4(tmp_path / "rep.mf4", original, repeat_group="Spare")
    nogroup = MAP.replace('group = "ADC"\nchannel = "Cylinder 1"', 'channel = "Cylinder 1"')
    with pytest.raises(SourceError) as err:
        list(MdfSource(mf4, _mapping(tmp_path, nogroup, "a.toml")).blocks())
    msg = str(err.value)
    assert "'Cylinder 1' (analog.channels.p_cyl1) is in 2 groups" in msg and "'ADC'" in msg and "'Spare'" in msg
    want = [b for b in MdfSource(mf4, _mapping(tmp_path)).blocks() if isinstance(b, AnalogBlock)]
    for spelled in ('channel = "Cylinder 1\\\\ADC"', 'group = "2"\nchannel = "Cylinder 1"'):
        m = _mapping(tmp_path, MAP.replace('group = "ADC"\nchannel = "Cylinder 1"', spelled), "b.toml")
        got = [b for b in MdfSource(mf4, m).blocks() if isinstance(b, AnalogBlock)]
        assert np.array_equal(np.concatenate([b.codes for b in got]), np.concatenate([b.codes for b in want]))
    m = _mapping(tmp_path, MAP.replace('group = "ADC"\nchannel = "Cylinder 1"', 'channel = "Cylinder 1\\\\Spare"'),
                 "c.toml")
    got = [b for b in MdfSource(mf4, m).blocks() if isinstance(b, AnalogBlock)]
    assert got[0].channels[0].sensor == "spare copy" and want[0].channels[0].sensor.endswith("cylinder 1")


def test_missing_channel_lists_the_channels_present(tmp_path, original):
    mf4 = write_mf4(tmp_path / "nodeg.mf4", original, drop="deg ticks")
    with pytest.raises(SourceError) as err:
        list(MdfSource(mf4, _mapping(tmp_path)).blocks())
    msg = str(err.value)
    assert "nodeg.mf4: mapped channel 'deg ticks' in group 'Encoder' (counters.deg) is not in the file" in msg
    assert "group 0 'Encoder': rev ticks; group 1 'ADC': Cylinder 1, Cylinder 2, Cylinder 3, MAP" in msg


def test_non_uniform_master_names_the_channel_and_the_sample(tmp_path, original):
    def gap(t):
        t = t.copy()
        t[1000:] += 0.5 / 20e3  # half a sample lost at sample 1000
        return t

    mf4 = write_mf4(tmp_path / "gap.mf4", original, adc_time=gap)
    with pytest.raises(SourceError) as err:
        list(MdfSource(mf4, _mapping(tmp_path)).blocks())
    msg = str(err.value)
    assert "gap.mf4: channel 'Cylinder 1' (group 2, 'ADC') (analog.channels.p_cyl1), master 'time'" in msg
    assert "into sample 1000 (t = 0.050025 s)" in msg and "not uniform" in msg
    assert master_rate_hz(np.arange(7) / 20e3, "x") == 20e3  # the mean step's float64 rounding is not a rate
    assert master_rate_hz(np.arange(7) / 3e5, "x") == 3e5


@pytest.mark.parametrize("unit, scale", [("ms", 1e3), ("us", 1e6), ("furlong", 1.0)])
def test_a_time_master_in_ms_or_us_is_read_in_its_unit(tmp_path, original, unit, scale):
    """A DAQ's ADC group on a time master in ms: it was read as seconds, 20 Hz for 20 kHz (the
    pressure then spread over 1000 times the crank's time), imported without a word."""
    mf4 = write_mf4(tmp_path / "ms.mf4", original, adc_time=lambda t: t * scale)
    with MDF(str(mf4)) as f:
        gi = next(g for g, grp in enumerate(f.groups) if grp.channel_group.acq_name == "ADC")
        f.groups[gi].channels[f.masters_db[gi]].unit = unit
        f.save(tmp_path / "unit.mf4", overwrite=True)
    src = MdfSource(tmp_path / "unit.mf4", _mapping(tmp_path))
    if unit == "furlong":
        with pytest.raises(SourceError, match=r"unit\.mf4: channel 'Cylinder 1' .* lies on the time master 'time' "
                                              r"in 'furlong', not a time unit \(s, ms, us, ns\)"):
            list(src.blocks())
        return
    with src, MdfSource(write_mf4(tmp_path / "s.mf4", original), _mapping(tmp_path)) as ref:
        got, want = list(src.blocks()), list(ref.blocks())
    adc = [b for b in got if isinstance(b, AnalogBlock)]
    assert adc[0].sample_rate_hz == original.blocks("/raw/adc")[0].sample_rate_hz == 20e3
    for i, (a, b) in enumerate(zip(got, want, strict=True)):
        same(a, b, f"block {i}")


def test_a_time_master_marked_s_holding_ms_is_refused_at_import(tmp_path, original):
    """The ADC group's master says "s" but holds ms: read as 20 Hz, the samples spanned 1000 times
    the encoder's edges; it imported silently and only process failed ("cannot tell the firing
    TDC"). Their spans must agree; the error names both and the master's unit. The same master
    with its unit corrected imports, and so does an ADC group that stops 5 % before the edges."""
    mf4 = write_mf4(tmp_path / "ms.mf4", original, adc_time=lambda t: t * 1e3)
    with pytest.raises(SourceError) as err:
        list(MdfSource(mf4, _mapping(tmp_path)).blocks())
    msg = str(err.value)
    n = sum(len(b.codes) for b in original.blocks("/raw/adc"))  # samples, at 20 Hz read from the master
    assert f"ms.mf4: the analogue samples span 0 .. {n / 20:.6g} s, the edges of counters.rev, counters.deg 0 .. " \
        in msg
    assert "1000 times as long, as if the samples' times were in ms and read as s" in msg, msg
    assert "check the unit of the time master 'time' of channel 'Cylinder 1' (group 2, 'ADC') (it says 's')" in msg
    with MDF(str(mf4)) as f:  # the same file with its master's unit corrected imports
        gi = next(g for g, grp in enumerate(f.groups) if grp.channel_group.acq_name == "ADC")
        f.groups[gi].channels[f.masters_db[gi]].unit = "ms"
        f.save(tmp_path / "ms_unit.mf4", overwrite=True)
    assert any(isinstance(b, AnalogBlock) for b in MdfSource(tmp_path / "ms_unit.mf4", _mapping(tmp_path)).blocks())
    adc = original.blocks("/raw/adc")
    codes = np.concatenate([b.codes for b in adc])
    keep = int(0.95 * codes.shape[0])
    short = dataclasses.replace(adc[0], codes=codes[:keep])  # the ADC stops 5 % before the edges
    rec = type("Rec", (), {"blocks": lambda self, topic: [short] if topic == "/raw/adc" else original.blocks(topic)})()
    got = list(MdfSource(write_mf4(tmp_path / "short.mf4", rec), _mapping(tmp_path)).blocks())
    assert sum(len(b.codes) for b in got if isinstance(b, AnalogBlock)) == keep


def test_truncated_foreign_and_empty_files_are_one_clear_line(tmp_path, original, capfd):
    mapping = _mapping(tmp_path)
    data = write_mf4(tmp_path / "whole.mf4", original).read_bytes()
    for cut in (len(data) // 2, 1):
        bad = tmp_path / f"cut{cut}.mf4"
        bad.write_bytes(data[:-cut])
        with pytest.raises(SourceError, match=rf"cut{cut}\.mf4: cannot be read as MDF .*truncated or corrupt"):
            MdfSource(bad, mapping)
    text = tmp_path / "export.mf4"
    text.write_text("time,p\n0,1\n")
    with pytest.raises(SourceError, match=r"export\.mf4: not an MDF file \(it starts with b'time,p"):
        MdfSource(text, mapping)
    (tmp_path / "empty.mf4").write_bytes(b"")
    with pytest.raises(SourceError, match=r"empty\.mf4: not an MDF file"):
        MdfSource(tmp_path / "empty.mf4", mapping)
    with pytest.raises(SourceError, match=r"nothere\.mf4: no such file"):
        MdfSource(tmp_path / "nothere.mf4", mapping)
    with MDF(version="4.10") as nothing:
        nothing.save(tmp_path / "nodata.mf4", overwrite=True)
    with pytest.raises(SourceError, match=r"nodata\.mf4: the MDF file holds no data"):
        MdfSource(tmp_path / "nodata.mf4", mapping)
    err = capfd.readouterr().err
    assert "Traceback" not in err and "ERROR" not in err  # asammdf's own log lines and __del__ noise held back
    edge = _mapping(tmp_path, MAP.replace('channel = "rev ticks"', 'column = "rev ticks"'), "col.toml")
    with pytest.raises(SourceError, match=r"\[counters.rev\] column = 'rev ticks' names a text column; name the MDF"):
        MdfSource(tmp_path / "whole.mf4", edge)


def test_samples_flagged_invalid_are_refused(tmp_path):
    n = 2000
    invalid = np.zeros(n, bool)
    invalid[[700, 1500]] = True
    with MDF(version="4.10") as m:
        m.append([Signal((1000 + np.arange(n) % 50).astype(np.int16), np.arange(n) / 20e3, name="P1", unit="bar",
                         conversion={"a": 0.01, "b": 0.0}, invalidation_bits=invalid)], acq_name="ADC")
        m.save(tmp_path / "inv.mf4", overwrite=True)
    mapping = _mapping(tmp_path, '[analog.channels.p_cyl1]\nchannel = "P1"\n')
    with pytest.raises(SourceError, match=r"inv\.mf4: channel 'P1' \(group 0, 'ADC'\): 2 samples are flagged invalid "
                                          r"\(the first is sample 700\)"):
        list(MdfSource(tmp_path / "inv.mf4", mapping).blocks())


def test_sampled_tooth_wheel_signal_gives_the_tdms_blocks(tmp_path):
    x, _fs, t_true = tooth_signal(4, revs=3)
    mf4 = tmp_path / "hall.mf4"
    with MDF(version="4.10") as m:
        m.append([Signal(x, np.arange(x.size) / FS, name="Hall", unit="V")], acq_name="Scope")
        m.save(mf4, overwrite=True)
    tdms = tmp_path / "hall.tdms"
    with nptdms.TdmsWriter(str(tdms)) as w:
        w.write_segment([nptdms.ChannelObject("Scope", "Hall", x, {"wf_increment": 1.0 / FS})])
    text = ('[sampled.crank]\ngroup = "Scope"\nchannel = "Hall"\nkind = "teeth"\nlow = -0.5\nhigh = 0.5\n'
            "teeth = 60\nmissing = 2\n")
    mapping = _mapping(tmp_path, text, "hall.toml")
    # 1 / wf_increment is 199999.99999999997 Hz: the TDMS mapping states the rate the MDF master gives exactly
    stated = _mapping(tmp_path, text + "sample_rate_hz = 200e3\n", "hall_tdms.toml")
    with MdfSource(mf4, mapping) as m, TdmsSource(tdms, stated) as t:
        got, want = list(m.blocks()), list(t.blocks())
        assert m.recording_kind() is RecordingKind.SAMPLED_WHEEL
        ms, ts = m.metadata()["sensors"], t.metadata()["sensors"]
    assert ts["sampled"]["crank"].pop("sample_rate_hz") == 200e3 and ms == ts
    assert sum(len(b) for b in got if isinstance(b, ToothBlock)) == t_true.size
    for i, (a, b) in enumerate(zip(got, want, strict=True)):
        same(a, b, f"block {i}")


# ---- angle domain ------------------------------------------------------------------------
ANGLE_MAP = """[angle]
column = "CA [deg]"
zero_deg = -30.0
speed_rpm = 2400
[angle.channels.p_cyl1]
column = "P1 [bar]"
[angle.channels.p_cyl2]
column = "P2 [bar]"
unit = "kPa"
"""


def _angle_export(cycles=3, step=0.5):
    theta = np.arange(-360.0, 360.0, step)  # file angles of one cycle
    rng = np.random.default_rng(2)
    p = np.stack([np.stack([1.0 + 40 * np.exp(-((theta + 30 - 10 * c) / 25) ** 2) + rng.normal(0, 0.01, theta.size)
                            for c in range(2)], axis=1) for _ in range(cycles)])
    p[..., 1] *= 100.0  # cylinder 2 in kPa
    return theta, p


def _write_angle_mf4(path, theta, p, *, sync=2):
    n_cyc = p.shape[0]
    master = np.concatenate([theta + 720.0 * k for k in range(n_cyc)])  # counts up over the cycles
    flat = p.reshape(-1, p.shape[2])
    sigs = [Signal(np.ascontiguousarray(flat[:, c]), master, name=f"P{c + 1} [bar]", unit=u,
                   master_metadata=("CA [deg]", sync)) for c, u in enumerate(("bar", "kPa"))]
    with MDF(version="4.10") as m:
        m.append(sigs, acq_name="Indicating", common_timebase=True)
        m.save(path, overwrite=True)
    return path


def test_angle_master_mdf_gives_the_blocks_of_the_csv_angle_import(tmp_path):
    theta, p = _angle_export()
    csv = tmp_path / "angle.csv"
    with open(csv, "w") as f:  # the long form whose angle restarts every cycle
        f.write("CA [deg],P1 [bar],P2 [bar]\n")
        for k in range(p.shape[0]):
            for i, th in enumerate(theta):
                f.write(f"{th:.4f}," + ",".join(repr(float(v)) for v in p[k, i]) + "\n")
    mf4 = _write_angle_mf4(tmp_path / "angle.mf4", theta, p)
    mapping = _mapping(tmp_path, ANGLE_MAP, "angle.toml")
    a, c = AngleSource(mf4, mapping), AngleSource(csv, mapping)
    got, want = list(a.blocks()), list(c.blocks())
    assert len(got) == 3 and all(len(b) == 1440 for b in got)
    for i, (x, y) in enumerate(zip(got, want, strict=True)):
        same(x, y, f"block {i}")
    ma, mc = a.metadata(), c.metadata()
    assert ma["angle_domain"].pop("file") == "angle.mf4" and mc["angle_domain"].pop("file") == "angle.csv"
    assert ma == mc and ma["angle_domain"]["first_deg"] == pytest.approx(-330.0)

    out = tmp_path / "angle.mcap"
    assert main(["import", str(mf4), "--map", str(mapping), "-o", str(out), "-q"]) == 0
    rec = open_recording(out)
    assert rec.metadata["source"]["kind"] == RecordingKind.ANGLE_DOMAIN.value
    np.testing.assert_array_equal(np.concatenate([b.codes for b in rec.blocks("/raw/adc")]), p.reshape(-1, 2))


def test_wide_angle_mdf_one_channel_per_cycle_gives_the_long_form_blocks(tmp_path):
    theta, p = _angle_export()
    long_ = AngleSource(_write_angle_mf4(tmp_path / "long.mf4", theta, p), _mapping(tmp_path, ANGLE_MAP, "l.toml"))
    sigs = [Signal(np.ascontiguousarray(p[k, :, c]), theta, name=f"P{c + 1} cycle {k + 1}", unit="bar",
                   master_metadata=("CA [deg]", 2)) for c in range(2) for k in range(p.shape[0])]
    with MDF(version="4.10") as m:
        m.append(sigs, acq_name="Indicating", common_timebase=True)
        m.save(tmp_path / "wide.mf4", overwrite=True)
    wide_map = ANGLE_MAP.replace('column = "P1 [bar]"', 'columns = "P1 cycle *"').replace(
        'column = "P2 [bar]"', 'columns = "P2 cycle *"')
    wide = AngleSource(tmp_path / "wide.mf4", _mapping(tmp_path, wide_map, "w.toml"))
    assert (wide.form, long_.form) == ("wide", "long")
    for i, (x, y) in enumerate(zip(wide.blocks(), long_.blocks(), strict=True)):
        same(x, y, f"block {i}")


def test_angle_and_time_masters_each_need_their_mapping(tmp_path, original):
    theta, p = _angle_export(cycles=2)
    mf4 = _write_angle_mf4(tmp_path / "angle.mf4", theta, p)
    timed = _mapping(tmp_path, '[analog]\nsample_rate_hz = 1e5\n[analog.channels.p_cyl1]\nchannel = "P1 [bar]"\n',
                     "timed.toml")
    with pytest.raises(SourceError, match=r"'P1 \[bar\]' .* lies on the angle master 'CA \[deg\]' \(sync type angle\)"
                                          r": an angle-domain recording; map it with an \[angle\] table"):
        list(MdfSource(mf4, timed).blocks())
    time_mf4 = write_mf4(tmp_path / "run.mf4", original)
    angle_map = _mapping(tmp_path, '[angle]\ncolumn = "time"\nspeed_rpm = 1800\n[angle.channels.p_cyl1]\n'
                                   'column = "Cylinder 1"\n', "a.toml")
    with pytest.raises(SourceError, match=r"'Cylinder 1' .* lies on the time master 'time', not an angle master"):
        AngleSource(time_mf4, angle_map)
    rad = _mapping(tmp_path, ANGLE_MAP.replace("zero_deg = -30.0", 'unit = "rad"'), "rad.toml")
    with pytest.raises(SourceError, match=r"the angle master 'CA \[deg\]' counts in deg, the mapping reads rad; "
                                          r"set \[angle\] unit = \"deg\""):
        AngleSource(mf4, rad)


@pytest.mark.parametrize("rate_hz, start_s, needle", [
    (10e3, 0.0, r"'MAP' \(group 1, 'Slow'\) \(analog.channels.p_man\) is sampled at 10000 Hz, analog.channels.p_cyl1 "
                r"at 20000 Hz"),
    (20e3, 0.01, r"'MAP' \(group 1, 'Slow'\) \(analog.channels.p_man\) starts at 0.01 s, analog.channels.p_cyl1 "
                 r"at 0 s"),
])
def test_analogue_channels_of_other_groups_share_rate_and_start(tmp_path, rate_hz, start_s, needle):
    n = 4000
    p1 = (1000 + 50 * np.sin(np.arange(n) / 40)).astype(np.int16)
    with MDF(version="4.10") as m:
        m.append([Signal(p1, np.arange(n) / 20e3, name="P1", unit="bar", conversion={"a": 0.01, "b": 0.0})],
                 acq_name="Fast")
        k = int(n * rate_hz / 20e3)
        m.append([Signal(np.full(k, 1000, np.int16), start_s + np.arange(k) / rate_hz, name="MAP", unit="bar",
                         conversion={"a": 0.001, "b": 0.0})], acq_name="Slow")
        m.save(tmp_path / "two.mf4", overwrite=True)
    mapping = _mapping(tmp_path, '[analog.channels.p_cyl1]\nchannel = "P1"\n[analog.channels.p_man]\nchannel = "MAP"\n')
    with pytest.raises(SourceError, match=needle):
        list(MdfSource(tmp_path / "two.mf4", mapping).blocks())


@pytest.mark.slow
def test_cli_imports_an_mf4(tmp_path, original):
    mf4 = write_mf4(tmp_path / "run.mf4", original)
    out = tmp_path / "run.mcap"
    assert main(["import", str(mf4), "--map", str(_mapping(tmp_path)), "-o", str(out), "-q"]) == 0
    rec = open_recording(out)
    assert rec.metadata["source"]["name"] == "mdf" and rec.metadata["mdf"]["file"] == "run.mf4"
    for topic in ("/raw/encoder/rev", "/raw/encoder/deg", "/raw/adc"):
        field = "codes" if topic == "/raw/adc" else "ticks"
        np.testing.assert_array_equal(np.concatenate([getattr(b, field) for b in rec.blocks(topic)]),
                                      np.concatenate([getattr(b, field) for b in original.blocks(topic)]))



@pytest.mark.slow
def test_asammdf_is_imported_only_when_an_mdf_file_is_read():
    code = ("import sys\nfrom crankpress.acquire.sources import source_class\n"
            "cls = source_class('mdf')\nimport crankpress.acquire.angle_import\n"
            "print(cls.suffixes, 'asammdf' in sys.modules)\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["('.mf4',", "'.mdf')", "False"]


def _pickup_mf4(path, run, *, late_s, fs, offsets=None):
    """:func:`pickup_and_pressure`'s pickup in group 'Crank' on a time master from 3.5 s (a logger's
    clock), the pressure codes (a linear conversion to volts) in group 'Indicating' from ``late_s``
    after it on their own master (``offsets``: per cylinder, one group each)."""
    volts, codes, chans, _ = run
    n0 = int(round(late_s * fs))
    t = 3.5 + np.arange(volts.size) / fs
    m = MDF(version="4.10")
    m.append([Signal(volts, t, name="VR [V]", unit="V")], acq_name="Crank")
    sigs = [Signal(np.ascontiguousarray(codes[n0:, j]), t[n0:] + (0.0 if offsets is None else offsets[j]),
                   name=f"Cyl {j + 1}", unit="V", conversion={"a": ch.volts_per_code, "b": ch.volts_offset})
            for j, ch in enumerate(chans)]
    if offsets is None:
        m.append(sigs, acq_name="Indicating", common_timebase=True)
    else:
        for s in sigs:
            m.append([s], acq_name="Indicating")
    m.save(path, overwrite=True)
    m.close()
    mp = path.with_suffix(".toml")
    mp.write_text(PICKUP_MAP)
    return path, mp


def test_a_pickup_on_a_master_that_starts_before_the_pressure_is_placed_by_it(tmp_path):
    """The pickup's group starts 12 ms before the pressure's (two time masters): once refused
    ("the sampled channels must start together"), now t = 0 is the pressure's first sample and
    the edges lie 12 ms before it, as for the TDMS file with wf_start_offset: the same blocks and
    the simulator's figures (tests/helpers/tdms.py, check_started_apart)."""
    fs, late = 50e3, 0.012
    run = pickup_and_pressure(fs)
    out = {}
    for name, lat in (("same", 0.0), ("late", late)):
        path, mp = _pickup_mf4(tmp_path / f"{name}.mf4", run, late_s=lat, fs=fs)
        assert main(["import", str(path), "--map", str(mp), "-o", str(tmp_path / f"{name}.mcap"), "-q"]) == 0
        out[name] = open_recording(tmp_path / f"{name}.mcap")
    check_started_apart(out, tmp_path, run, late, fs)
    # analogue channels on masters that start apart are still refused, naming both
    path, mp = _pickup_mf4(tmp_path / "apart.mf4", run, late_s=late, fs=fs, offsets=[0.0, 0.0, 1e-3, 0.0])
    with pytest.raises(SourceError, match=r"apart\.mf4: channel .*Cyl 3.* starts at 3\.513 s, .*analog\.channels\."
                                          r"p_cyl1 at 3\.512 s: the analogue channels must start together"):
        list(MdfSource(path, mp).blocks())
