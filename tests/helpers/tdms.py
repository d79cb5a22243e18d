"""TDMS files written from a recording (npTDMS), and their import mapping."""

from __future__ import annotations

import nptdms
import numpy as np

MAP = """
[counters.rev]
group = "Encoder"
channel = "rev ticks"

[counters.deg]
group = "Encoder"
channel = "deg ticks"
kind = "edge_timestamp"

""" + "".join(f'[analog.channels.p_cyl{i}]\ngroup = "ADC"\nchannel = "Cylinder {i}"\n' for i in (1, 2, 3)) + """\
[analog.channels.p_man]
group = "ADC"
channel = "MAP"
sensor = "manifold absolute pressure"
"""


def _cat(blocks, field):
    return np.concatenate([getattr(b, field) for b in blocks])


def _write_tdms(path, rec, *, deg_dtype=np.uint32, drop=None, channel_props=None):
    """``rec``'s counters and ADC codes as a DAQ's TDMS file; ``channel_props(j, channel, props)``
    returns the properties of ADC channel ``j`` instead of the scaling ``props`` it is given."""
    objs = [nptdms.RootObject({"operator": "test", "rig": "sim"})]
    enc = {"rev": "rev ticks", "deg": "deg ticks"}
    for role, name in enc.items():
        if name == drop:
            continue
        b = rec.blocks(f"/raw/encoder/{role}")
        ticks = _cat(b, "ticks").astype(deg_dtype if role == "deg" else np.uint32)
        objs.append(nptdms.ChannelObject("Encoder", name, ticks,
                                         {"timebase_hz": b[0].timebase_hz, "bits": 32}))
    adc = rec.blocks("/raw/adc")
    codes = np.concatenate([b.codes for b in adc])
    names = {"p_cyl1": "Cylinder 1", "p_cyl2": "Cylinder 2", "p_cyl3": "Cylinder 3", "p_man": "MAP"}
    for j, ch in enumerate(adc[0].channels):
        props = {"volts_per_code": ch.volts_per_code, "volts_offset": ch.volts_offset,
                 "unit_per_volt": ch.unit_per_volt, "unit_offset": ch.unit_offset,
                 "unit_string": ch.unit, "wf_increment": 1.0 / adc[0].sample_rate_hz}
        if ch.name != "p_man":
            props["sensor"] = ch.sensor
        if channel_props is not None:
            props = channel_props(j, ch, props)
        objs.append(nptdms.ChannelObject("ADC", names[ch.name], np.ascontiguousarray(codes[:, j]), props))
    with nptdms.TdmsWriter(str(path)) as w:
        w.write_segment(objs)
    return path


def pickup_and_pressure(fs: float):
    """A four-cylinder's 60-2 pickup (tooth 0 at 84 deg after firing TDC, falling edges) and its
    cylinder pressures as ADC codes at ``fs``, sampled from the same instant: ``(pickup volts,
    codes (n, 4), the AnalogChannels, the simulator's TruthCycles)``; for files whose channels
    start apart (TDMS ``wf_start_offset``, MDF time masters)."""
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.acquire.sim.pickup import PickupConfig, pickup_from_truth
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.recording import blocks as B

    cfg = SimConfig().replace(engine={"bore_m": 0.081, "stroke_m": 0.0776, "conrod_m": 0.14, "compression_ratio": 11.5,
                                      "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                              adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4"), "sample_rate_hz": fs})
    blocks = list(SimTestBed(cfg, speed_rpm=2000, load_nm=30, cycles=10, seed=2).blocks())
    sig = pickup_from_truth(blocks, PickupConfig(first_tooth_deg=84.0, seed=1), fs)
    assert sig.t0_s == 0.0
    adc = [b for b in blocks if isinstance(b, B.AnalogBlock)]
    codes = np.concatenate([b.codes for b in adc])
    n = min(sig.volts.size, codes.shape[0])
    return sig.volts[:n], codes[:n], adc[0].channels, [b for b in blocks if isinstance(b, B.TruthCycle)]


#: The mapping of :func:`pickup_and_pressure`'s channels (TDMS or MDF: group and channel names).
PICKUP_MAP = ('[sampled.crank]\ngroup = "Crank"\nchannel = "VR [V]"\nfalling = true\n'
              + "".join(f'[analog.channels.p_cyl{j}]\ngroup = "Indicating"\nchannel = "Cyl {j}"\nunit = "bar"\n'
                        f"unit_per_volt = 15.0\n" for j in (1, 2, 3, 4))
              + "[engine]\nbore_mm = 81.0\nstroke_mm = 77.6\nconrod_mm = 140.0\ncompression_ratio = 11.5\n"
                "cylinders = 4\nfiring_order = [1, 3, 4, 2]\ntdc_offset_deg = 84.0\n[pegging]\n"
                'method = "polytropic"\n')


def check_started_apart(imported: dict, tmp_path, run, late_s: float, fs: float) -> None:
    """``imported["same"]`` and ``imported["late"]`` (recordings of :func:`pickup_and_pressure`'s
    channels, the pressure from the same instant or ``late_s`` after the pickup): the late one's
    tooth edges are the same edges ``late_s`` earlier (t = 0 at the pressure's first sample), its
    codes the same from that sample on, and processed, every cycle's Pmax, its angle and net IMEP
    are the simulator's (read as starting together the pressure lay late_s * 12000 deg/s late)."""
    from crankpress.cli import main
    from crankpress.recording.reader import open_recording

    teeth = {k: np.concatenate([b.ticks for b in r.blocks("/raw/teeth/crank")]).astype(np.int64)
             for k, r in imported.items()}
    first = {k: r.blocks("/raw/teeth/crank")[0].time_s for k, r in imported.items()}
    assert abs(first["late"] - (first["same"] - late_s)) < 1e-9, first
    # the edges before t = 0 have negative times: their 32-bit ticks wrap, their steps do not
    steps = {k: np.mod(np.diff(v), 1 << 32) for k, v in teeth.items()}
    assert np.abs(steps["late"] - steps["same"]).max() <= 1  # a tick's rounding
    n0 = int(round(late_s * fs))
    codes = {k: np.concatenate([b.codes for b in r.blocks("/raw/adc")]) for k, r in imported.items()}
    np.testing.assert_array_equal(codes["late"], codes["same"][n0:])
    src = tmp_path / "late.mcap"
    assert main(["process", str(src), "-o", str(tmp_path / "late_p.mcap"), "-q"]) == 0
    got = [b for b in open_recording(tmp_path / "late_p.mcap").blocks("/derived/cycles") if b.source == "measured"]
    truth = run[3]
    pairs = [(g, next(t for t in truth if t.cylinder == g.cylinder and abs(t.time_s - late_s - g.time_s) < 0.005))
             for g in got]
    assert len(pairs) >= 20 and not any(g.flags for g, _ in pairs)
    assert max(abs(g.theta_pmax_deg - t.theta_pmax_deg) for g, t in pairs) < 0.2
    assert max(abs(g.pmax_bar / t.pmax_bar - 1) for g, t in pairs) < 0.01
    bias = np.mean([g.imep_net_bar - t.imep_net_bar for g, t in pairs])
    assert abs(bias) < 0.02 * np.mean([t.imep_net_bar for _, t in pairs]), bias
