"""TDMS import applies the DAQmx scale chain (NI_Scale[n]_* properties) unless the mapping
gives the scaling, and records which scaling was used."""

import numpy as np
import pytest

nptdms = pytest.importorskip("nptdms")

from crankpress.acquire.capture import record  # noqa: E402
from crankpress.acquire.sim.config import SimConfig  # noqa: E402
from crankpress.acquire.sim.testbed import SimTestBed  # noqa: E402
from crankpress.acquire.sources import SourceError  # noqa: E402
from crankpress.acquire.tdms_import import TdmsSource  # noqa: E402
from crankpress.cli import main  # noqa: E402
from crankpress.process.dataset import load_cycles  # noqa: E402
from crankpress.recording.reader import open_recording  # noqa: E402

CFG = SimConfig().replace(engine={"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375, "compression_ratio": 10.5},
                          crank_train={"j0_kg_m2": 0.09}, encoder={"index_angle_deg": 0.8},
                          counters={"start_ticks": 2**32 - 1_000_000}, adc={"sample_rate_hz": 20e3})
CH = {"p_cyl1": "Cylinder 1", "p_cyl2": "Cylinder 2", "p_cyl3": "Cylinder 3", "p_man": "MAP"}


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    d = tmp_path_factory.mktemp("scale")
    record(SimTestBed(CFG, speed_rpm=1300.0, load_nm=14.0, cycles=6, seed=8), d / "run.mcap", progress=False)
    return d, open_recording(d / "run.mcap")


def _cat(blocks, field):
    return np.concatenate([getattr(b, field) for b in blocks])


def linear(slope, intercept, index=0, source=None):
    p = {f"NI_Scale[{index}]_Scale_Type": "Linear", f"NI_Scale[{index}]_Linear_Slope": float(slope),
         f"NI_Scale[{index}]_Linear_Y_Intercept": float(intercept)}
    if source is not None:
        p[f"NI_Scale[{index}]_Linear_Input_Source"] = np.uint32(source)
    return p


def polynomial(coefs, index=0):
    p = {f"NI_Scale[{index}]_Scale_Type": "Polynomial",
         f"NI_Scale[{index}]_Polynomial_Coefficients_Size": np.int32(len(coefs))}
    p.update({f"NI_Scale[{index}]_Polynomial_Coefficients[{i}]": float(c) for i, c in enumerate(coefs)})
    return p


def _write(path, rec, scales, *, data=None):
    """The recording as TDMS: counters, and the ADC channels as int16 (or ``data[role]``) with
    ``scales[role]`` as their only scaling properties (no volts_per_code property)."""
    objs = [nptdms.RootObject({"rig": "sim"})]
    for role, name in (("rev", "rev ticks"), ("deg", "deg ticks")):
        b = rec.blocks(f"/raw/encoder/{role}")
        objs.append(nptdms.ChannelObject("Encoder", name, _cat(b, "ticks"), {"timebase_hz": 80e6}))
    adc = rec.blocks("/raw/adc")
    codes = _cat(adc, "codes")
    for j, ch in enumerate(adc[0].channels):
        props = {"wf_increment": 1.0 / adc[0].sample_rate_hz, "unit_string": ch.unit,
                 "NI_Number_Of_Scales": np.int32(max([int(k[9]) for k in scales.get(ch.name, {})
                                                      if k.endswith("Scale_Type")] + [-1]) + 1),
                 **scales.get(ch.name, {})}
        if props["NI_Number_Of_Scales"] == 0:
            del props["NI_Number_Of_Scales"]
        values = (data or {}).get(ch.name, np.ascontiguousarray(codes[:, j]))
        objs.append(nptdms.ChannelObject("ADC", CH[ch.name], values, props))
    with nptdms.TdmsWriter(str(path)) as w:
        w.write_segment(objs)
    return path, codes, adc[0].channels


def _map(path, chans, extra=None):
    text = '[counters.rev]\ngroup = "Encoder"\nchannel = "rev ticks"\n'
    text += '[counters.deg]\ngroup = "Encoder"\nchannel = "deg ticks"\n'
    for c in chans:
        text += (f'[analog.channels.{c.name}]\ngroup = "ADC"\nchannel = "{CH[c.name]}"\n'
                 f"unit_per_volt = {c.unit_per_volt!r}\n" + (extra or {}).get(c.name, ""))
    path.write_text(text)
    return path


def test_linear_scale_is_folded_into_the_codes_and_processes_identically(sim, tmp_path, capsys):
    d, rec = sim
    chans = rec.blocks("/raw/adc")[0].channels
    scales = {c.name: linear(c.volts_per_code, c.volts_offset) for c in chans}
    scales["p_man"] = linear(chans[3].volts_per_code, 0.0137, source=0xFFFFFFFF)  # an offset, stated raw input
    tdms, codes, _ = _write(tmp_path / "run.tdms", rec, scales)
    out = tmp_path / "imp.mcap"
    assert main(["import", str(tdms), "--map", str(_map(tmp_path / "m.toml", chans)), "-o", str(out), "-q"]) == 0
    imp = open_recording(out)
    adc = imp.blocks("/raw/adc")
    assert adc[0].codes.dtype == np.int16 and np.array_equal(_cat(adc, "codes"), codes)
    man = adc[0].channels[3]
    assert (man.volts_per_code, man.volts_offset) == (chans[3].volts_per_code, 0.0137)
    by_hand = (codes[:, 3].astype(np.float64) * chans[3].volts_per_code + 0.0137) * chans[3].unit_per_volt
    assert np.array_equal(np.concatenate([b.values("p_man") for b in adc]), by_hand)
    assert "DAQmx NI_Scale[0] Linear" in imp.metadata["sensors"]["adc"]["p_cyl1"]["scaling"]
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    shown = " ".join(capsys.readouterr().out.split())  # info wraps a long line
    assert ("p_cyl2 int16 codes, value = (x * 0.00122070312 + 0) * 15 + 0 bar; scaling: DAQmx NI_Scale[0] Linear "
            "(slope 0.00122070312, intercept 0); volts -> unit from the mapping") in shown
    # the pressure channels carry exactly the original scaling: processing gives the original's figures
    tdms2, _, _ = _write(tmp_path / "run2.tdms", rec, {c.name: linear(c.volts_per_code, c.volts_offset)
                                                        for c in chans})
    m2 = _map(tmp_path / "m2.toml", chans)
    assert main(["import", str(tdms2), "--map", str(m2), "-o", str(tmp_path / "i2.mcap"), "-q"]) == 0
    # the same stated TDC offset on both sides (the import states none: it would be estimated)
    engine = tmp_path / "engine.toml"
    engine.write_text("[engine]\ntdc_offset_deg = 0.0\n")
    for src, dst in (("i2.mcap", "i2_p.mcap"), ("run.mcap", "run_p.mcap")):
        src_path = tmp_path / src if src == "i2.mcap" else d / src
        assert main(["process", str(src_path), "-o", str(tmp_path / dst), "--engine", str(engine), "-q"]) == 0
    a, b = load_cycles(tmp_path / "run_p.mcap"), load_cycles(tmp_path / "i2_p.mcap")
    assert np.isfinite(a.metrics["pmax_bar"]).sum() >= 9
    assert np.array_equal(a.metrics["pmax_bar"], b.metrics["pmax_bar"], equal_nan=True)


def test_a_chain_of_linear_scales_is_folded(sim, tmp_path):
    _, rec = sim
    chans = rec.blocks("/raw/adc")[0].channels
    chain = {**linear(0.5e-3, 0.02), **linear(2.44140625, -0.1, index=1, source=0)}  # codes -> mV/2 -> V
    tdms, codes, _ = _write(tmp_path / "c.tdms", rec, {"p_cyl1": chain})
    src = TdmsSource(tdms, _map(tmp_path / "m.toml", chans[:1]))
    adc = [b for b in src.blocks() if type(b).__name__ == "AnalogBlock"]
    ch = adc[0].channels[0]
    assert adc[0].codes.dtype == np.int16 and np.array_equal(_cat(adc, "codes")[:, 0], codes[:, 0])
    volts = np.concatenate([b.values("p_cyl1") for b in adc]) / chans[0].unit_per_volt
    np.testing.assert_allclose(volts, (codes[:, 0] * 0.5e-3 + 0.02) * 2.44140625 - 0.1, rtol=1e-13, atol=1e-15)
    assert ch.volts_per_code == 0.5e-3 * 2.44140625
    md = src.metadata()["sensors"]["adc"]["p_cyl1"]
    assert md["scaling"].startswith("DAQmx NI_Scale[0] Linear -> NI_Scale[1] Linear") and md["stored"] == "int16 codes"


def test_a_polynomial_scale_is_recorded_as_the_scaled_samples(sim, tmp_path):
    _, rec = sim
    chans = rec.blocks("/raw/adc")[0].channels
    coefs = [0.013, 1.2e-3, -2.5e-9]  # a slightly non-linear sensor
    tdms, codes, _ = _write(tmp_path / "p.tdms", rec, {"p_cyl1": polynomial(coefs)})
    src = TdmsSource(tdms, _map(tmp_path / "m.toml", chans[:1]))
    adc = [b for b in src.blocks() if type(b).__name__ == "AnalogBlock"]
    got = _cat(adc, "codes")[:, 0]
    x = codes[:, 0].astype(np.float64)
    assert adc[0].codes.dtype == np.float64 and adc[0].channels[0].volts_per_code == 1.0
    np.testing.assert_allclose(got, coefs[0] + coefs[1] * x + coefs[2] * x * x, rtol=1e-14, atol=1e-16)
    assert src.metadata()["sensors"]["adc"]["p_cyl1"]["stored"] == "scaled float64"
    assert "Polynomial" in src.metadata()["sensors"]["adc"]["p_cyl1"]["scaling"]


def test_float_channels_are_kept_or_scaled(sim, tmp_path):
    _, rec = sim
    chans = rec.blocks("/raw/adc")[0].channels
    codes = _cat(rec.blocks("/raw/adc"), "codes")
    volts32 = (codes[:, 0] * chans[0].volts_per_code).astype(np.float32)
    raw64 = codes[:, 1].astype(np.float64) * 0.25
    tdms, _, _ = _write(tmp_path / "f.tdms", rec, {"p_cyl2": linear(4 * chans[1].volts_per_code, 0.0)},
                        data={"p_cyl1": volts32, "p_cyl2": raw64})
    src = TdmsSource(tdms, _map(tmp_path / "m.toml", chans[:2]))
    adc = [b for b in src.blocks() if type(b).__name__ == "AnalogBlock"]
    got = _cat(adc, "codes")
    assert got.dtype == np.float64  # a float32 and a float64 channel: one float64 block, losslessly
    assert np.array_equal(got[:, 0], volts32.astype(np.float64))
    assert np.array_equal(got[:, 1], raw64 * (4 * chans[1].volts_per_code))
    md = src.metadata()["sensors"]["adc"]
    assert md["p_cyl1"]["stored"] == "float32 samples" and md["p_cyl1"]["scaling"].startswith("none")
    assert md["p_cyl2"]["stored"] == "scaled float64" and "NI_Scale[0] Linear" in md["p_cyl2"]["scaling"]


def test_the_mapping_overrides_the_properties(sim, tmp_path):
    _, rec = sim
    chans = rec.blocks("/raw/adc")[0].channels
    tdms, codes, _ = _write(tmp_path / "o.tdms", rec, {"p_cyl1": polynomial([0.0, 1.0, 1e-6])})
    m = _map(tmp_path / "m.toml", chans[:1], {"p_cyl1": "volts_per_code = 0.001\nvolts_offset = 0.5\n"})
    src = TdmsSource(tdms, m)
    adc = [b for b in src.blocks() if type(b).__name__ == "AnalogBlock"]
    assert adc[0].codes.dtype == np.int16 and np.array_equal(_cat(adc, "codes")[:, 0], codes[:, 0])
    assert (adc[0].channels[0].volts_per_code, adc[0].channels[0].volts_offset) == (0.001, 0.5)
    scaling = src.metadata()["sensors"]["adc"]["p_cyl1"]["scaling"]
    assert scaling.startswith("mapping") and "ignored" in scaling and "Polynomial" in scaling


def test_a_quantise_step_on_codes_is_refused(sim, tmp_path):
    _, rec = sim
    chans = rec.blocks("/raw/adc")[0].channels
    tdms, _, _ = _write(tmp_path / "q.tdms", rec, {})
    m = _map(tmp_path / "m.toml", chans[:1], {"p_cyl1": "quantise_step = 0.001\n"})
    with pytest.raises(SourceError, match=r"analog.channels.p_cyl1: quantise_step is for float samples"):
        list(TdmsSource(tdms, m).blocks())
