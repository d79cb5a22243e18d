"""A recording's one duration (``RecordingInfo.duration_s``): from its first to its last sample,
edge or frame, whatever the block types, counter kinds and counter wraps."""

import numpy as np
import pytest

from crankpress.recording import blocks as B
from crankpress.recording.info import SOURCE_DURATION_KEY, RecordingInfo, block_span_s, read_info
from crankpress.recording.reader import open_recording
from crankpress.recording.recorder import Recorder


def _adc(first: int, n: int, rate: float) -> B.AnalogBlock:
    ch = B.AnalogChannel("p_cyl1", "bar", 1e-3, 0.0, 10.0, 0.0)
    return B.AnalogBlock((ch,), rate, first, np.zeros((n, 1), np.int16), first / rate)


def test_block_spans_of_every_raw_kind():
    assert block_span_s(_adc(1000, 500, 50e3)) == (0.02, pytest.approx(0.02 + 499 / 50e3))
    wrapping = np.array([2**16 - 100, 2**16 - 20, 60, 300], dtype=np.uint32)  # 16-bit counter wraps once
    edges = B.CounterBlock("deg", B.CounterKind.EDGE_TIMESTAMP, 1e6, 16, 0, wrapping, 0.5)
    assert block_span_s(edges) == (0.5, pytest.approx(0.5 + 400e-6))
    periods = B.CounterBlock("deg", B.CounterKind.PERIOD, 1e6, 32, 0, np.array([70, 100, 100, 50], np.uint32), 0.5)
    assert block_span_s(periods) == (0.5, pytest.approx(0.5 + 250e-6))  # the first period ends at the first edge
    teeth = B.ToothBlock("crank", 2e6, 24, 0, np.array([2**24 - 10, 1990], np.uint32), np.zeros(2, np.uint8),
                         60, 2, 1.25)
    assert block_span_s(teeth) == (1.25, pytest.approx(1.25 + 2000 / 2e6))
    can = B.CanFrameBlock("can0", np.array([0.1, 0.4]), np.zeros(2, np.uint32), np.zeros(2, np.uint8),
                          np.zeros(0, np.uint8), np.zeros(2, np.uint8), np.zeros(2, np.uint8), 0.1)
    assert block_span_s(can) == (0.1, 0.4)
    assert block_span_s(B.Marker(time_s=3.0, kind="x", detail="")) is None


def test_the_duration_runs_to_the_last_sample_not_the_last_block_start(tmp_path):
    path = tmp_path / "r.mcap"
    with Recorder(path, {"source": {"name": "test", "kind": "encoder"}}) as rec:
        for k in range(30):  # 3 s of ADC blocks of 0.1 s; the encoder starts later and ends earlier
            rec.write(_adc(k * 5000, 5000, 50e3))
        for k in range(5):
            ticks = (np.arange(100, dtype=np.int64) * 4000 + 2**32 - 50_000 + k * 400_000) % 2**32
            rec.write(B.CounterBlock("deg", B.CounterKind.EDGE_TIMESTAMP, 80e6, 32, 100 * k, ticks.astype(np.uint32),
                                     0.2 + k * 0.005))
    info = read_info(path)
    assert info.duration_s == pytest.approx(3.0 - 1 / 50e3, abs=1e-12)  # 0 .. the last sample at 149999 / 50 kHz
    start, end = (t / 1e9 for t in open_recording(path).time_range_ns())
    assert end - start == pytest.approx(2.9)  # the log time of the last block's start: not the duration


def test_a_processed_file_says_its_source_duration_and_a_live_source_none():
    processed = RecordingInfo.from_metadata({"provenance": {SOURCE_DURATION_KEY: 2.4}}, ["/derived/cycles"],
                                            path="p.mcap")
    assert processed.is_processed and processed.duration_s == 2.4
    assert RecordingInfo.from_metadata({}, ["/derived/cycles"], path="p.mcap").duration_s is None
    assert RecordingInfo.from_metadata({"source": {"kind": "encoder"}}).duration_s is None
