"""TDMS import: a TDMS file written from a simulated recording imports to equal raw blocks."""

import numpy as np
import pytest
from helpers.tdms import MAP, PICKUP_MAP, _write_tdms, check_started_apart, pickup_and_pressure

nptdms = pytest.importorskip("nptdms")

from crankpress.acquire.capture import record  # noqa: E402
from crankpress.acquire.sim.config import SimConfig  # noqa: E402
from crankpress.acquire.sim.testbed import SimTestBed  # noqa: E402
from crankpress.acquire.sources import SourceError  # noqa: E402
from crankpress.acquire.tdms_import import TdmsSource  # noqa: E402
from crankpress.cli import main  # noqa: E402
from crankpress.recording.reader import open_recording  # noqa: E402


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    d = tmp_path_factory.mktemp("tdms")
    cfg = SimConfig().replace(adc={"sample_rate_hz": 20e3})
    src = SimTestBed(cfg, speed_rpm=1200.0, load_nm=10.0, cycles=6, seed=1)
    path = d / "orig.mcap"
    record(src, path, progress=False)
    return open_recording(path)


def _cat(blocks, field):
    return np.concatenate([getattr(b, field) for b in blocks])




def test_tdms_import_gives_the_original_raw_blocks(tmp_path, original):
    tdms = _write_tdms(tmp_path / "run.tdms", original)
    m = tmp_path / "map.toml"
    m.write_text(MAP)
    out = tmp_path / "imported.mcap"
    assert main(["import", str(tdms), "--map", str(m), "-o", str(out), "-q"]) == 0
    imp = open_recording(out)
    for role in ("rev", "deg"):
        a, b = original.blocks(f"/raw/encoder/{role}"), imp.blocks(f"/raw/encoder/{role}")
        assert np.array_equal(_cat(a, "ticks"), _cat(b, "ticks"))
        assert {(x.kind, x.timebase_hz, x.bits) for x in a} == {(x.kind, x.timebase_hz, x.bits) for x in b}
        firsts = [x.first_edge for x in b]
        assert firsts == list(np.cumsum([0] + [len(x) for x in b[:-1]]))
        # block times: edge time since the trigger (the first 1 ppr edge), within a tick
        t_orig = np.interp([x.first_edge for x in b], [x.first_edge for x in a], [x.time_s for x in a])
        if role == "rev":
            np.testing.assert_allclose([x.time_s for x in b], t_orig, atol=1.0 / 80e6)
    a, b = original.blocks("/raw/adc"), imp.blocks("/raw/adc")
    assert np.array_equal(np.concatenate([x.codes for x in a]), np.concatenate([x.codes for x in b]))
    for ca, cb in zip(a[0].channels, b[0].channels, strict=True):
        assert (ca.name, ca.unit, ca.volts_per_code, ca.volts_offset, ca.unit_per_volt,
                ca.unit_offset, ca.sensor) == (cb.name, cb.unit, cb.volts_per_code, cb.volts_offset,
                                              cb.unit_per_volt, cb.unit_offset, cb.sensor)
    assert b[0].sample_rate_hz == a[0].sample_rate_hz
    np.testing.assert_array_equal(b[3].values("p_man"), np.concatenate([x.values("p_man") for x in a])[
        b[3].first_sample:b[3].first_sample + len(b[3])])
    assert imp.metadata["tdms"]["properties"]["rig"] == "sim"
    assert "[counters.rev]" in imp.metadata["tdms"]["mapping"]


def test_missing_channel_wrong_dtype_and_empty_file_are_clear(tmp_path, original):
    m = tmp_path / "map.toml"
    m.write_text(MAP)
    tdms = _write_tdms(tmp_path / "nodeg.tdms", original, drop="deg ticks")
    with pytest.raises(SourceError, match=r"mapped channel 'Encoder'/'deg ticks' \(counters.deg\) is not in the "
                                          r"file \(its groups and channels: ADC: .*; Encoder: rev ticks\); map one "
                                          r"of those$"):
        list(TdmsSource(tdms, m).blocks())
    tdms = _write_tdms(tmp_path / "float.tdms", original, deg_dtype=np.float64)
    with pytest.raises(SourceError, match="counters.deg: channel has dtype float64, expected unsigned"):
        list(TdmsSource(tdms, m).blocks())
    empty = tmp_path / "empty.tdms"
    with nptdms.TdmsWriter(str(empty)) as w:
        w.write_segment([nptdms.RootObject({"x": 1})])
    with pytest.raises(SourceError, match="holds no data"):
        TdmsSource(empty, m)
    m.write_text(MAP + "\n[analog.channels.p_oil]\ngroup = 'ADC'\nchannel = 'x'\n")
    with pytest.raises(SourceError, match="analogue role 'p_oil'"):
        TdmsSource(tdms, m)
    m.write_text("[counters.rev]\ngroup = 'Encoder'\nchanel = 'rev ticks'\n")
    with pytest.raises(SourceError, match="unknown key.*chanel"):
        TdmsSource(tdms, m)


# ---- channels that start apart (wf_start_offset) ---------------------------------------------
_FS = 50e3
_LATE_S = 0.012  # the pressure task started 12 ms after the pickup's (600 samples)


@pytest.fixture(scope="module")
def pickup_run():
    return pickup_and_pressure(_FS)


def _pickup_tdms(path, run, *, late_s, offsets=None):
    """The pickup in group 'Crank' from its first sample, the pressure codes in group 'Indicating'
    from ``late_s`` on, each channel's ``wf_start_offset`` saying so (``offsets``: per cylinder instead)."""
    volts, codes, chans, _ = run
    n0 = int(round(late_s * _FS))
    objs = [nptdms.ChannelObject("Crank", "VR [V]", volts, {"wf_increment": 1 / _FS, "wf_start_offset": 0.0})]
    for j, ch in enumerate(chans):
        start = late_s if offsets is None else offsets[j]
        objs.append(nptdms.ChannelObject("Indicating", f"Cyl {j + 1}", np.ascontiguousarray(codes[n0:, j]),
                                         {"wf_increment": 1 / _FS, "wf_start_offset": start,
                                          "volts_per_code": ch.volts_per_code, "volts_offset": ch.volts_offset}))
    with nptdms.TdmsWriter(str(path)) as w:
        w.write_segment(objs)
    m = path.with_suffix(".toml")
    m.write_text(PICKUP_MAP)
    return path, m


def test_a_pickup_started_before_the_pressure_is_placed_by_its_wf_start_offset(tmp_path, pickup_run):
    """The pressure channels' wf_start_offset of 12 ms puts t = 0 at their first sample and the
    pickup's edges 12 ms before it: the tooth times are those of the file whose channels start
    together, moved by 12 ms, and the angle of Pmax, Pmax and net IMEP those of the simulator
    (read as starting together, the pressure lay 144 deg late on the crank: every cycle flagged)."""
    out = {}
    for name, late in (("same", 0.0), ("late", _LATE_S)):
        path, m = _pickup_tdms(tmp_path / f"{name}.tdms", pickup_run, late_s=late)
        assert main(["import", str(path), "--map", str(m), "-o", str(tmp_path / f"{name}.mcap"), "-q"]) == 0
        out[name] = open_recording(tmp_path / f"{name}.mcap")
    check_started_apart(out, tmp_path, pickup_run, _LATE_S, _FS)


def test_analogue_channels_that_start_apart_are_refused(tmp_path, pickup_run):
    path, m = _pickup_tdms(tmp_path / "apart.tdms", pickup_run, late_s=_LATE_S,
                           offsets=[_LATE_S, _LATE_S, _LATE_S + 0.001, _LATE_S])
    with pytest.raises(SourceError) as e:
        list(TdmsSource(path, m).blocks())
    msg = str(e.value)
    assert "apart.tdms" in msg and "analog.channels.p_cyl1 starts at 0.012 s" in msg
    assert "analog.channels.p_cyl3 at 0.013 s" in msg and "50 samples apart" in msg and "export them" in msg
