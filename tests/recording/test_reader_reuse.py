"""A recording read several times through one :class:`Recording` (its summary read once, its last chunk
kept, the ends of several topics read together) gives what separate reads give."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.recording.info import RecordingInfo
from crankpress.recording.reader import open_recording

RAW = ["/raw/adc", "/raw/encoder/deg", "/raw/encoder/rev"]


def _same(a, b) -> bool:
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif isinstance(x, (list, tuple)) and x and dataclasses.is_dataclass(x[0]):
            if len(x) != len(y) or not all(_same(u, v) for u, v in zip(x, y)):
                return False
        elif x != y:
            return False
    return True


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A recording of about 2.6 s (three chunks) and a copy cut off in its last chunk."""
    d = tmp_path_factory.mktemp("reuse")
    path = d / "run.mcap"
    record(SimTestBed(speed_rpm=1500, load_nm=10, cycles=32, seed=2), path, progress=False)
    data = path.read_bytes()
    (d / "cut.mcap").write_bytes(data[:int(len(data) * 0.8)])
    return path, d / "cut.mcap"


def test_the_recording_has_several_chunks(files):
    rec = open_recording(files[0])
    assert len(rec._index().chunk_indexes) >= 3


def test_end_blocks_of_several_topics_are_each_topics_own(files):
    rec = open_recording(files[0])
    together = rec.end_blocks_of(RAW + ["/raw/none"])
    assert together["/raw/none"] is None
    for topic in RAW:
        whole = open_recording(files[0]).blocks(topic)
        alone = open_recording(files[0]).end_blocks(topic)
        assert alone is not None and together[topic] is not None
        assert _same(together[topic][0], whole[0]) and _same(together[topic][1], whole[-1])
        assert _same(alone[0], whole[0]) and _same(alone[1], whole[-1])


def test_end_blocks_of_a_cut_off_file_read_it_whole(files):
    rec = open_recording(files[1], allow_incomplete=True)
    ends = rec.end_blocks_of(RAW)
    for topic in RAW:
        whole = rec.blocks(topic)
        assert _same(ends[topic][0], whole[0]) and _same(ends[topic][1], whole[-1])


def test_one_recording_read_again_gives_the_same_blocks(files):
    rec = open_recording(files[0])
    info = RecordingInfo.from_recording(rec)  # reads the first chunk
    assert info.duration_s == pytest.approx(2.56, abs=0.1)  # the first and the last chunk
    first = [b for _, _, b in rec.iter_messages(RAW)]
    again = [b for _, _, b in rec.iter_messages(RAW)]
    fresh = [b for _, _, b in open_recording(files[0]).iter_messages(RAW)]
    assert len(first) == len(fresh) > 20
    assert all(_same(a, b) and _same(a, c) for a, b, c in zip(first, again, fresh))
    assert [t.topic for t in rec.topics()] == [t.topic for t in open_recording(files[0]).topics()]
    assert rec.time_range_ns() == open_recording(files[0]).time_range_ns()


def test_the_kept_chunk_is_of_the_file_read(files, tmp_path):
    """Two recordings open side by side each keep their own chunk."""
    other = tmp_path / "other.mcap"
    record(SimTestBed(speed_rpm=1500, load_nm=10, cycles=32, seed=9), other, progress=False)
    a, b = open_recording(files[0]), open_recording(other)
    first_a = next(iter(a.iter_messages(["/raw/adc"])))[2]
    first_b = next(iter(b.iter_messages(["/raw/adc"])))[2]
    assert not np.array_equal(first_a.codes, first_b.codes)
    assert _same(next(iter(a.iter_messages(["/raw/adc"])))[2], first_a)
