"""TDMS import: a TDMS file written from a simulated recording imports to equal raw blocks."""

import numpy as np
import pytest
from helpers.tdms import MAP, _write_tdms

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
    with pytest.raises(SourceError, match=r"mapped channel 'Encoder'/'deg ticks' \(counters.deg\) is not in the file"):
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
