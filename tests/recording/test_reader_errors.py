"""Files that are not complete crankpress recordings get a clear error, and recover works."""

import numpy as np
import pytest
from mcap.writer import Writer

from crankpress.cli import main
from crankpress.recording import blocks as B
from crankpress.recording.reader import IncompleteRecordingError, RecordingError, open_recording
from crankpress.recording.recorder import Recorder, RecordingExistsError
from crankpress.recording.recover import recover


def write_many(path, n=30):
    """A recording of n blocks spread over n * 0.5 s, so each chunk holds ~2 blocks."""
    rng = np.random.default_rng(0)
    with Recorder(path, {"test_point": {"speed_rpm": 1000.0}}) as rec:
        for i in range(n):
            rec.write(B.CounterBlock("deg", B.CounterKind.EDGE_TIMESTAMP, 80e6, 32, 1000 * i,
                                     rng.integers(0, 2**32, 1000, dtype=np.uint32), 0.5 * i))
    return path


def test_not_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not an mcap file at all")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        open_recording(p)


def test_foreign_mcap(tmp_path):
    p = tmp_path / "ros.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00", 1)
        w.finish()
    with pytest.raises(RecordingError, match=r"not a crankpress recording \(profile 'ros2'"):
        open_recording(p)
    assert main(["info", str(p)]) == 2


def test_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        open_recording(tmp_path / "nope.mcap")


def test_never_overwrites(tmp_path):
    p = write_many(tmp_path / "a.mcap", 2)
    before = p.read_bytes()
    with pytest.raises(RecordingExistsError, match="never overwrites"):
        Recorder(p)
    assert p.read_bytes() == before


def test_newer_format_refused(tmp_path):
    p = tmp_path / "future.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="crankpress", library="future")
        w.add_metadata("crankpress", {"format_version": "99"})
        w.finish()
    with pytest.raises(RecordingError, match="version 99 is newer"):
        open_recording(p)


def test_truncated_file_reads_complete_chunks_and_recovers(tmp_path):
    p = write_many(tmp_path / "full.mcap")
    full = [b for _, _, b in open_recording(p).iter_messages()]
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(IncompleteRecordingError, match="crankpress recover"):
        open_recording(cut)
    assert main(["info", str(cut)]) == 2
    part = [b for _, _, b in open_recording(cut, allow_incomplete=True).iter_messages()]
    assert 0 < len(part) < len(full)
    # what survives is exactly a prefix of the complete recording, bit for bit
    for a, b in zip(full, part):
        assert a.ticks.tobytes() == b.ticks.tobytes() and a.first_edge == b.first_edge
    # at most the unfinished chunk (<= 1 s = 2 blocks here) plus the lost tail is missing
    expected_kept = sum(1 for b in full if b.time_s < 0.6 * full[-1].time_s - 1.0)
    assert len(part) >= expected_kept
    fixed = tmp_path / "fixed.mcap"
    report = recover(cut, fixed)
    assert report.messages == len(part) and not report.was_complete
    rec = open_recording(fixed)
    assert rec.complete and rec.metadata["test_point"] == {"speed_rpm": 1000.0}
    assert [b.first_edge for _, _, b in rec.iter_messages()] == [b.first_edge for b in part]
    with pytest.raises(RecordingExistsError):
        recover(cut, fixed)


def test_corrupted_chunk_is_reported(tmp_path):
    p = write_many(tmp_path / "c.mcap")
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(64)
    p.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="c.mcap"):
        list(open_recording(p).iter_messages())


def test_topic_reads_of_a_cut_off_file_stream_up_to_the_last_complete_chunk(tmp_path):
    """A cut-off file has no summary, so no chunk index: a topic read streams, and gives what
    the whole read gives; the complete file's indexed read gives the same prefix."""
    p = write_many(tmp_path / "full.mcap")
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rec = open_recording(cut, allow_incomplete=True)
    part = rec.blocks("/raw/encoder/deg")
    assert 10 <= len(part) < 30
    assert [b.first_edge for b in part] == [b.first_edge for _, _, b in rec.iter_messages()]
    full = open_recording(p).blocks("/raw/encoder/deg")  # through the chunk index
    assert [b.first_edge for b in full] == [1000 * i for i in range(30)]
    for a, b in zip(full, part):
        assert a.ticks.tobytes() == b.ticks.tobytes() and a.time_s == b.time_s
    assert rec.blocks("/no/such/topic") == open_recording(p).blocks("/no/such/topic") == []
