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
