"""`LevelledWriter`: mcap's file layout, at any zstd level, from mcap's public API only.

At zstd level 3 (mcap's own) the writer must give exactly the bytes of the installed
``mcap.writer.Writer``; these tests fail loudly if a new mcap changes its layout, which
would otherwise change our recordings unnoticed.
"""

import io
import os
import random
import shutil
import subprocess
import sys
import zlib

import pytest
import zstandard
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Attachment, Chunk, DataEnd, Message, MessageIndex, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer

from crankpress.recording.mcap_writer import MCAP_MAGIC, LevelledWriter

SCHEMA_DATA = b"\x0a\x10fake descriptor set" * 3
RAMP = bytes(k // 16 for k in range(16 * 256))


def payload(rng, i):
    """Message data: a compressible ramp and some noise, a few hundred bytes to ~40 kB."""
    n = 200 + (i * 7919) % 40000
    ramp = (RAMP[i % 256:] + RAMP[: i % 256]) * (n // (2 * len(RAMP)) + 1)
    return ramp[: n // 2] + rng.randbytes(n // 8) + ramp[: n - n // 2 - n // 8]


def session(w, *, jitter=True, seed=1):
    """A fixed sequence of writer calls touching every method; returns what it wrote."""
    rng = random.Random(seed)
    wrote = {"messages": [], "metadata": [], "attachments": []}

    def meta(name, data):
        w.add_metadata(name, data)
        wrote["metadata"].append((name, data))

    def attach(*args):
        w.add_attachment(*args)
        wrote["attachments"].append(args)

    def message(channel, i, seq):
        t = 1_000_000 * i + (2_000_000 - (i % 3) * 1_700_000 if jitter else 0)  # not in order
        data = payload(rng, i)
        w.add_message(channel_id=channel, log_time=t, data=data, publish_time=t + 5, sequence=seq)
        wrote["messages"].append((channel, t, t + 5, seq, data))

    w.start(profile="crankpress-test", library="test library 1.0")
    meta("crankpress", {"format_version": "1", "sections": "a,b"})
    meta("crankpress.empty", {})
    attach(11, 12, "encoder.json", "application/json", b'{"pattern": [1, 2, 3]}')
    s1 = w.register_schema("crankpress.v1.A", "protobuf", SCHEMA_DATA)
    a = w.register_channel("/raw/a", "protobuf", s1)
    b = w.register_channel("/raw/b", "protobuf", s1, {"unit": "bar", "note": "äöü"})
    i = 0
    for k in range(120):
        message(b if k % 4 == 3 else a, i, k)
        i += 1
        if k % 25 == 24:
            w.flush()
    meta("crankpress.late", {"json": '{"x": 1}'})  # while a chunk is open
    attach(0, 0, "empty.bin", "application/octet-stream", b"")
    w.flush()
    w.flush()  # nothing in progress: writes nothing
    s2 = w.register_schema("crankpress.v1.B", "protobuf", SCHEMA_DATA + b"B")
    w.flush()  # a schema but no message: no chunk, the schema waits for the next one
    c = w.register_channel("/derived/c", "protobuf", s2)
    for k in range(60):
        message(c if k % 2 else a, i, 120 + k)
        i += 1
    w.register_schema("crankpress.v1.Unused", "protobuf", b"")  # only in the summary
    w.finish()
    return wrote


def write(cls, **options):
    out = io.BytesIO()
    if cls is Writer:
        w = Writer(out, compression=CompressionType.ZSTD, **options)
    else:
        w = LevelledWriter(out, **options)
    wrote = session(w)
    return out.getvalue(), wrote


def first_difference(a: bytes, b: bytes) -> str:
    n = next((k for k, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
    return f"sizes {len(a)} vs {len(b)}, first difference at byte {n}"


OPTIONS = [
    {},
    {"chunk_size": 4096},
    {"chunk_size": 2**62},  # the recorder's: chunks are closed by flush() only
    {"enable_data_crcs": True},
    {"enable_crcs": False},
    {"use_chunking": False},
    {"index_types": IndexType.NONE},
    {"index_types": IndexType.CHUNK | IndexType.METADATA},
    {"repeat_schemas": False, "repeat_channels": False},
    {"use_statistics": False, "use_summary_offsets": False},
]


@pytest.mark.parametrize("options", OPTIONS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "defaults")
def test_level_3_is_byte_identical_to_mcap_writer(options):
    theirs, _ = write(Writer, **options)
    ours, _ = write(LevelledWriter, zstd_level=3, **options)
    assert ours == theirs, ("LevelledWriter(zstd_level=3) differs from mcap.writer.Writer: "
                            + first_difference(ours, theirs))


def test_level_3_identical_for_file_name_and_raw_stream(tmp_path):
    """Output given as a path (opened and closed by the writer) or as an unbuffered stream."""
    theirs, _ = write(Writer)
    for kind in ("path", "raw"):
        path = tmp_path / f"{kind}.mcap"
        if kind == "path":
            w = LevelledWriter(str(path), zstd_level=3)
            session(w)
        else:
            with open(path, "wb", buffering=0) as raw:
                w = LevelledWriter(raw, zstd_level=3)
                session(w)  # finish() flushes the buffer the writer put around the raw stream
        assert path.read_bytes() == theirs, kind


def chunks_of(data: bytes):
    return [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records if isinstance(r, Chunk)]


def test_level_1_chunks_hold_the_same_records_compressed_at_level_1():
    theirs, _ = write(Writer)
    ours, _ = write(LevelledWriter, zstd_level=1)
    ref, got = chunks_of(theirs), chunks_of(ours)
    assert len(got) == len(ref) > 5
    level1 = zstandard.ZstdCompressor(level=1)
    for mine, other in zip(got, ref):
        raw = zstandard.ZstdDecompressor().decompress(mine.data)
        assert raw == zstandard.ZstdDecompressor().decompress(other.data)
        assert mine.data == level1.compress(raw)
        assert mine.compression == "zstd"
        assert mine.uncompressed_size == len(raw) and mine.uncompressed_crc == zlib.crc32(raw)
        assert (mine.message_start_time, mine.message_end_time) == (other.message_start_time, other.message_end_time)
        assert breakup_chunk(mine, validate_crc=True) == breakup_chunk(other, validate_crc=True)
    assert any(mine.data != other.data for mine, other in zip(got, ref)), "zstd_level had no effect"
    # the records outside the chunks are the same too (only offsets and sizes move)
    def outside(data):
        return [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records
                if isinstance(r, (Metadata, Attachment))]

    assert outside(ours) == outside(theirs)


def test_only_zstd():
    with pytest.raises(ValueError):
        LevelledWriter(io.BytesIO(), compression=CompressionType.LZ4)


def rerun_binary():
    found = shutil.which("rerun")
    beside = os.path.join(os.path.dirname(sys.executable), "rerun")
    return found or (beside if os.access(beside, os.X_OK) else None)


@pytest.mark.parametrize("level", [1, 3, 9])
def test_files_pass_rerun_check_and_read_back(tmp_path, level):
    path = tmp_path / f"level{level}.mcap"
    with open(path, "wb") as f:
        wrote = session(LevelledWriter(f, zstd_level=level), jitter=False)

    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "crankpress-test"
        got = [(m.channel_id, m.log_time, m.publish_time, m.sequence, m.data)
               for _, _, m in reader.iter_messages(log_time_order=False)]
        assert got == wrote["messages"]
        assert [(m.name, m.metadata) for m in reader.iter_metadata()] == wrote["metadata"]
        assert [(a.create_time, a.log_time, a.name, a.media_type, a.data)
                for a in reader.iter_attachments()] == wrote["attachments"]
        summary = reader.get_summary()
    stats = summary.statistics
    messages = wrote["messages"]
    assert stats.message_count == len(messages)
    assert stats.metadata_count == len(wrote["metadata"]) and stats.attachment_count == len(wrote["attachments"])
    assert (stats.schema_count, stats.channel_count) == (3, 3)
    assert stats.chunk_count == len(summary.chunk_indexes) > 5
    assert stats.message_start_time == min(m[1] for m in messages)
    assert stats.message_end_time == max(m[1] for m in messages)
    assert dict(stats.channel_message_counts) == {c: sum(m[0] == c for m in messages) for c in (1, 2, 3)}
    assert {c.topic: dict(c.metadata) for c in summary.channels.values()} == {
        "/raw/a": {}, "/raw/b": {"unit": "bar", "note": "äöü"}, "/derived/c": {}}

    rerun = rerun_binary()
    if rerun is None:
        pytest.skip("no rerun binary (rerun-sdk) to run `rerun mcap check`")
    out = subprocess.run([rerun, "mcap", "check", str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "/raw/a" in out.stdout and "/derived/c" in out.stdout


def test_flush_leaves_a_readable_prefix(tmp_path):
    """After flush() the file holds every chunk so far and its message indexes: a process
    killed then leaves a file a streaming reader reads up to that chunk."""
    path = tmp_path / "cut.mcap"
    f = open(path, "wb")
    w = LevelledWriter(f, zstd_level=1, chunk_size=2**62)
    w.start(profile="p")
    w.add_metadata("crankpress", {"format_version": "1"})
    s = w.register_schema("S", "protobuf", SCHEMA_DATA)
    ch = w.register_channel("/x", "protobuf", s)
    written = []
    for k in range(30):
        data = bytes([k]) * (1000 + k)
        w.add_message(ch, k * 1000, data, k * 1000, k)
        written.append(data)
        if k == 19:
            w.flush()
            cut = path.read_bytes()  # what a SIGKILL now would leave on disk
    w.finish()
    f.close()
    whole = path.read_bytes()
    assert whole.startswith(cut) and cut.startswith(MCAP_MAGIC)

    records = []
    with pytest.raises(EndOfFile):  # the cut file ends without DataEnd / footer
        for r in StreamReader(io.BytesIO(cut)).records:
            records.append(r)
    assert [m.data for m in records if isinstance(m, Message)] == written[:20]
    assert isinstance(records[-1], MessageIndex)  # the chunk's index is on disk too
    assert not any(isinstance(r, DataEnd) for r in records)
