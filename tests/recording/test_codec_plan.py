"""The encoding plan writes the same bytes as the protobuf library, for every block type and edge case."""

import dataclasses
import re
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crankpress.recording import blocks as B
from crankpress.recording import codec

CH = B.AnalogChannel("p_cyl1", "bar", 20 / 2**14, 0.0, 15.0, 0.0, "piezo")
CH2 = B.AnalogChannel("p_man", "bar", 20 / 2**14, -0.0, 0.25, 1e300, "")
#: NaNs with payloads: quiet, signalling, negative (their bits must travel unchanged).
NANS = [struct.unpack("<d", struct.pack("<Q", bits))[0]
        for bits in (0x7FF8000000000001, 0x7FF0000000000001, 0xFFF8DEADBEEF0000)]
N = 300  # more than 127 elements: multi-byte lengths and shapes


def cycle_metrics(**changes):
    base = B.CycleMetrics(4, 3, 3360.0, 20.1, 13.2, 2.3, 2.9, -0.6, 2.0, 9.5, 25.0, 0.55, pmax_sample_bar=20.05,
                          heat_net_j=312.5, combustion=B.CombustionClass.PARTIAL_BURN, knock_mapo_bar=1.2,
                          peg_offset_bar=0.42, peg_departure_bar=-0.03)
    return dataclasses.replace(base, **changes)


def edge_blocks():
    rng = np.random.default_rng(3)
    f8 = rng.normal(size=N)
    return [
        B.Setpoint(time_s=0.0, speed_rpm=0.0, load_nm=-0.0, mode=""),  # every field zero: an empty message
        B.Setpoint(time_s=1.5, speed_rpm=1000, load_nm=np.float32(10.1), mode="coast_down"),
        B.TruthEncoder(mark_deg=np.arange(360.0)),
        B.TruthEncoder(mark_deg=np.array([], dtype=np.float64)),
        B.TruthEncoder(mark_deg=np.array(NANS + [np.inf, -np.inf, -0.0, 5e-324])),
        B.TruthEncoder(mark_deg=[]),  # empty, of no dtype: written as the field's first dtype
        B.CounterBlock("deg", B.CounterKind.EDGE_TIMESTAMP, 80e6, 32, 2**64 - 1,
                       rng.integers(0, 2**32, N, dtype=np.uint32), 0.01),
        B.CounterBlock("rev", B.CounterKind.PERIOD, 80e6, np.uint32(24), np.int64(0), np.zeros(0, np.uint32), -1.0),
        B.AnalogBlock((CH, CH2), 100e3, 1000, rng.integers(-8192, 8192, (N, 2), dtype=np.int16), 0.01),
        B.AnalogBlock((CH,), 20e3, 0, rng.normal(size=(N, 1)).astype(np.float32), 0.0),
        B.AnalogBlock((CH, CH2), 20e3, 7, rng.normal(size=(2, N)).T, 0.0),  # not C-contiguous
        B.AnalogBlock((), 20e3, 7, np.zeros((0, 0), np.int16), 0.0),
        B.TruthKinematics(-360.0, 1.0, f8, f8[::-1], f8[::2][:N // 2], 0.03),  # reversed and strided views
        B.TruthPressure(-360.0, 1.0, rng.random((N, 3)).astype(np.float32), 0.03),
        B.TruthPressure(0.0, 0.0, np.zeros((0, 3), np.float32), 0.0),
        B.TruthCycle(0, 0, 0.0, 21.5, 11.25, 2.7, 3.1, -0.4, 250.0, -20.0, 55.0, 0.3),
        B.Marker(0.5, "lost_frames", "sequence gap 3", "/raw/can", {"count": 3, "why": None}),
        B.Marker(0.5, B.SKIPPED_CYCLE, "é" * 200 + "\u20ac\U0001f600", "", {}),
        B.Marker(0.0, "", extra={"": ""}),
        B.Kinematics(2, 1081, 1.0, 360.0, *(rng.random(N) for _ in range(5)), 0.4),
        B.Kinematics(-1, -(2**63), 0.5, 0.0, *(np.zeros(0) for _ in range(5)), 0.0),
        B.Kinematics(2**63 - 1, 0, 1.0, 0.0, *(rng.random(2**17) for _ in range(5)), 1.0),  # 1 MiB arrays
        B.CylinderPressure(4, -360.0, 1.0, rng.random((720, 3)), 0.5),
        B.CylinderPressure(4, -360.0, 1.0, np.asfortranarray(rng.random((720, 3))), 0.5),
        B.MergedPressure(4, -120.0, 1.0, rng.random(720), 0.5),
        B.MergedPressure(0, 0.0, 0.0, np.array(NANS), 0.0),
        cycle_metrics(),
        cycle_metrics(flags=int(B.CycleFlag.SATURATED | B.CycleFlag.PMAX_AT_EDGE), saturation_fraction=0.25,
                      source="narx-\u00f6", cycle=-5, cylinder=2**32 - 1),
        cycle_metrics(pmax_bar=0.0, theta_pmax_deg=-0.0, imep_net_bar=NANS[1], mfb50_deg=np.float64(7.5),
                      combustion=np.int64(3), cycle=np.int32(12)),
        cycle_metrics(pmax_bar=True, flags=np.uint8(1)),
        B.CycleMetrics(*(0 for _ in range(12))),  # ints in double fields, every figure zero
        B.MisfireCheck(4, 2, 3120.0, 7.25, 2.0, int(B.MisfireClass.MISFIRE), 0.52),
        B.MisfireCheck(0, 0, 0.0, 0.0, 0.0, 0, 0.0),
        B.ToothBlock("crank", 10e6, 24, 116, rng.integers(0, 2**24, N, dtype=np.uint32),
                     (rng.random(N) < 0.02).astype(np.uint8), 60, 2, 0.6, pattern="36-2-1"),
        B.CanFrameBlock("vcan0", np.sort(rng.random(3)), np.array([0x3A0, 0x3A1, 0x18FF0001], dtype=np.uint32),
                        np.array([8, 64, 3], dtype=np.uint8), rng.integers(0, 256, 75, dtype=np.uint8),
                        np.array([0, 1, 0], dtype=np.uint8), np.array([0, 0, 1], dtype=np.uint8), 0.7),
    ]


def test_every_block_type_has_a_plan_and_a_case():
    assert set(codec._ENCODE_PLANS) == set(codec.BLOCK_CLASSES)
    assert {type(b) for b in edge_blocks()} == set(B.BLOCK_TYPES)


@pytest.mark.parametrize("index", range(len(edge_blocks())))
def test_plan_writes_the_reference_bytes(index):
    block = edge_blocks()[index]
    planned = codec.encode_planned(block)  # the plan itself: no fall-back hides a difference
    assert planned == codec.encode_reference(block)
    assert codec.encode(block) == planned


def test_a_value_protobuf_refuses_raises_its_error():
    cases = [cycle_metrics(cylinder=2**32), cycle_metrics(cylinder=-1), cycle_metrics(cycle=True),
             cycle_metrics(flags=1.0), cycle_metrics(pmax_bar="20"), B.Marker(0.0, "note", "\ud800")]
    for block in cases:
        with pytest.raises(Exception) as reference:
            codec.encode_reference(block)
        with pytest.raises(type(reference.value), match=re.escape(str(reference.value))):
            codec.encode(block)


def test_a_wrong_dtype_is_refused_naming_the_field():
    block = B.CounterBlock("deg", B.CounterKind.PERIOD, 80e6, 32, 0, np.arange(3, dtype=np.int64), 0.0)
    with pytest.raises(codec.CodecError, match=r"CounterBlock.ticks: expected dtype <u4, got <i8"):
        codec.encode(block)
    with pytest.raises(codec.CodecError, match=r"CounterBlock.ticks: expected dtype <u4, got <i8"):
        codec.encode_reference(block)


doubles = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.sampled_from(NANS + [0.0, -0.0])
FIGURES = [f.name for f in dataclasses.fields(B.CycleMetrics) if f.type == "float"]


@settings(max_examples=60, deadline=None)
@given(figures=st.lists(doubles, min_size=len(FIGURES), max_size=len(FIGURES)), cycle=st.integers(-(2**63), 2**63 - 1),
       cylinder=st.integers(0, 2**32 - 1), flags=st.integers(0, 31), source=st.text(max_size=140))
def test_cycle_metrics_of_any_values(figures, cycle, cylinder, flags, source):
    block = cycle_metrics(cycle=cycle, cylinder=cylinder, flags=flags, source=source, **dict(zip(FIGURES, figures)))
    assert codec.encode_planned(block) == codec.encode_reference(block)


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 300), step=st.sampled_from([1.0, -0.0, 0.0]), first=st.integers(-(2**40), 2**40))
def test_kinematics_of_any_length(n, step, first):
    rng = np.random.default_rng(n)
    block = B.Kinematics(n % 7, first, step, 360.0, *(rng.normal(size=n) for _ in range(5)), n / 10)
    assert codec.encode_planned(block) == codec.encode_reference(block)


# -- decoding: an AnalogBlock's channels decoded once per distinct bytes, its codes not copied --------


def reference_decode(name, data):
    """The block by protobuf's parser over the whole message (the path without the split)."""
    msg = codec.CLASSES[name]()
    msg.ParseFromString(data)
    return codec._unfill(msg, codec._PLANS[name])


def assert_same_block(a, b):
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert (x.dtype, x.shape, x.tobytes()) == (y.dtype, y.shape, y.tobytes()), f.name
            assert not x.flags.writeable and not y.flags.writeable and x.flags.aligned
        elif isinstance(x, tuple):
            assert [vars(c) for c in x] == [vars(c) for c in y]
        else:
            assert x == y, f.name


def analog_blocks():
    rng = np.random.default_rng(5)
    return [b for b in edge_blocks() if isinstance(b, B.AnalogBlock)] + [
        # first_sample's varint length moves the codes to every offset: aligned views and aligned copies
        B.AnalogBlock((CH, CH2), 100e3, 2**k, rng.normal(size=(64, 2)), 0.0) for k in range(0, 64, 7)]


@pytest.mark.parametrize("index", range(len(analog_blocks())))
def test_analog_block_decodes_as_protobuf_parses_it(index):
    data = codec.encode(analog_blocks()[index])
    assert_same_block(codec.decode("AnalogBlock", data), reference_decode("AnalogBlock", data))


def test_irregular_bytes_go_to_the_parser():
    block = analog_blocks()[0]
    data = codec.encode(block)
    twice = data + codec.encode(dataclasses.replace(block, codes=block.codes[:3]))  # protobuf merges the Arrays
    with pytest.raises(codec.CodecError) as reference:
        reference_decode("AnalogBlock", twice)
    with pytest.raises(codec.CodecError, match=re.escape(str(reference.value))):
        codec.decode("AnalogBlock", twice)
    for cut in (1, 3, len(data) // 2, len(data) - 1):  # cut off: the parser's own error
        with pytest.raises(Exception) as reference:
            reference_decode("AnalogBlock", data[:cut])
        with pytest.raises(type(reference.value)):
            codec.decode("AnalogBlock", data[:cut])


def test_channels_are_decoded_per_distinct_bytes():
    first = analog_blocks()[0]
    renamed = dataclasses.replace(first, channels=(dataclasses.replace(CH, sensor="kistler"), CH2))
    a, b, c = (codec.decode("AnalogBlock", codec.encode(x)) for x in (first, first, renamed))
    assert a.channels is b.channels and c.channels[0].sensor == "kistler" and a.channels[0].sensor == "piezo"
    for k in range(codec.SHARED_KEPT + 5):
        codec.decode("AnalogBlock", codec.encode(dataclasses.replace(first, channels=(
            dataclasses.replace(CH, name=f"p{k}"),))))
    assert len(codec._PLANS["AnalogBlock"].memo) <= codec.SHARED_KEPT
