"""MDF4 files written with asammdf from a recording: the channels tests/helpers/tdms.py writes into a
TDMS file (same group and channel names, so the same mapping imports both)."""

from __future__ import annotations

import numpy as np
from asammdf import MDF, Signal

#: TDMS channel names of the ADC roles (tests/helpers/tdms.py).
ADC_NAMES = {"p_cyl1": "Cylinder 1", "p_cyl2": "Cylinder 2", "p_cyl3": "Cylinder 3", "p_man": "MAP"}


def props_comment(text: str, props: dict) -> str:
    """An MDF4 channel comment holding ``props`` as ``<common_properties>`` (floats exactly, by repr)."""
    def kind(v):
        return "float" if isinstance(v, float) else "integer" if isinstance(v, int) else "string"

    es = "".join(f'<e name="{k}" type="{kind(v)}">{repr(v) if isinstance(v, float) else v}</e>'
                 for k, v in props.items())
    return f"<CNcomment><TX>{text}</TX><common_properties>{es}</common_properties></CNcomment>"


def write_mf4(path, rec, *, linear=False, convert=None, drop=None, adc_time=None, repeat_group=None):
    """``rec``'s counters and ADC codes as an MDF4 file: each counter train in its own group
    "Encoder" (ticks on a time master of the edge times, the timebase as a property), the ADC
    codes as int16 in group "ADC" on one time master.

    ``linear``: each ADC channel gets a linear conversion code -> bar (unit "bar") instead of the
    crankpress scaling properties; ``convert(ch)`` returns ``(conversion dict, unit)`` of ADC channel
    ``ch`` (an asammdf conversion) or None for the default; ``drop``: a channel name left out; ``adc_time(t)`` returns
    the ADC master to write instead of ``t``; ``repeat_group``: the name of a second group with
    a copy of "Cylinder 1" (a name that then repeats across groups).
    """
    m = MDF(version="4.10")
    m.header.comment = ('<HDcomment><TX>rig sim</TX><common_properties><e name="operator">test</e>'
                        '</common_properties></HDcomment>')
    for role, name in {"rev": "rev ticks", "deg": "deg ticks"}.items():
        if name == drop:
            continue
        b = rec.blocks(f"/raw/encoder/{role}")
        ticks = np.concatenate([x.ticks for x in b]).astype(np.uint32)
        t = np.cumsum(np.concatenate([[0], np.mod(np.diff(ticks.astype(np.int64)), 1 << 32)])) / b[0].timebase_hz
        m.append([Signal(ticks, t, name=name, comment=props_comment("counter", {"timebase_hz": b[0].timebase_hz}))],
                 acq_name="Encoder")
    adc = rec.blocks("/raw/adc")
    codes = np.concatenate([b.codes for b in adc])
    t = np.arange(codes.shape[0]) / adc[0].sample_rate_hz
    if adc_time is not None:
        t = adc_time(t)
    sigs = []
    for j, ch in enumerate(adc[0].channels):
        name = ADC_NAMES[ch.name]
        if name == drop:
            continue
        x = np.ascontiguousarray(codes[:, j])
        given = convert(ch) if convert is not None else None
        if given is not None:
            sigs.append(Signal(x, t, name=name, unit=given[1], conversion=given[0]))
            continue
        if linear:
            a, b = ch.volts_per_code * ch.unit_per_volt, ch.volts_offset * ch.unit_per_volt + ch.unit_offset
            sigs.append(Signal(x, t, name=name, unit=ch.unit, conversion={"a": a, "b": b}))
            continue
        props = {"volts_per_code": ch.volts_per_code, "volts_offset": ch.volts_offset,
                 "unit_per_volt": ch.unit_per_volt, "unit_offset": ch.unit_offset}
        if ch.name != "p_man":
            props["sensor"] = ch.sensor
        sigs.append(Signal(x, t, name=name, unit=ch.unit, comment=props_comment("ADC channel", props)))
    m.append(sigs, acq_name="ADC", common_timebase=True)
    if repeat_group is not None:
        ch = adc[0].channels[0]
        props = {"volts_per_code": ch.volts_per_code, "unit_per_volt": ch.unit_per_volt, "sensor": "spare copy"}
        m.append([Signal(np.ascontiguousarray(codes[:, 0]), t, name="Cylinder 1", unit=ch.unit,
                         comment=props_comment("copy", props))], acq_name=repeat_group)
    m.save(path, overwrite=True)
    m.close()
    return path
