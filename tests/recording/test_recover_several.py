"""`recover` on a file that holds more than one crashed recording leaves: files concatenated,
another recording after a cut one, repeated chunks, another recording's data spliced in.

Every case compares, message by message, (topic, sequence, log_time, publish_time, bytes) of
the output with the original recordings, read with mcap's own reader: the first recording
comes out whole and exactly once, nothing of another recording is merged into it, recover
exits 1 naming what it found, and ``--split`` writes each further recording to its own file.
"""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.recording.reader import open_recording
from crankpress.recording.recover import ANOTHER_FILE, NEW_RECORDING, REPEATED, recover, split_path
from crankpress.recording.scan import scan


def _record(path, **options):
    with SimTestBed.from_options(**options) as src:
        record(src, path, progress=False)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A fired run at 1500 rpm (4 chunks), a coast-down and a motored run at 1800 rpm."""
    d = tmp_path_factory.mktemp("runs")
    return {
        "fired": _record(d / "fired.mcap", rpm=1500.0, load=20.0, cycles=40, seed=5),
        "coast": _record(d / "coast.mcap", coast_down=True, cycles=10, seed=1),
        "motored": _record(d / "motored.mcap", rpm=1800.0, motored=True, cycles=20, seed=2),
    }


def messages(path):
    """Every message in file order: (topic, sequence, log_time, publish_time, bytes)."""
    with open(path, "rb") as f:
        return [(ch.topic, m.sequence, m.log_time, m.publish_time, bytes(m.data))
                for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def by_topic(msgs):
    return sorted(msgs)


def test_concatenated_copies_keep_one(runs, tmp_path, capsys, monkeypatch):
    fired = runs["fired"]
    data = fired.read_bytes()
    joined = tmp_path / "joined.mcap"
    joined.write_bytes(data + data)
    assert main(["info", str(joined)]) == 2
    assert f"another MCAP file starts at byte {len(data)}" in capsys.readouterr().out
    out = tmp_path / "fixed.mcap"
    monkeypatch.chdir(tmp_path)
    assert main(["recover", "joined.mcap", "-o", "fixed.mcap"]) == 1
    cap = capsys.readouterr()
    # the example of docs/recording-format.md is this run (the library's version aside)
    doc = (Path(__file__).resolve().parents[2] / "docs" / "recording-format.md").read_text()
    example = doc.split("```\njoined.mcap holds")[1].split("```")[0]
    def shape(text):  # the library's version and the file's size (its metadata grows with the format) aside
        return re.sub(r"byte \d+", "byte N", re.sub(r"library '.*?'", "", text))

    assert shape("joined.mcap holds" + example) == shape(cap.out)
    assert cap.err.startswith("joined.mcap: not one recording: ")
    assert cap.err.split(": ", 2)[2].strip() in " ".join(doc.replace("`", "").split())
    original = messages(fired)
    assert by_topic(messages(out)) == by_topic(original)
    assert f"kept {len(original)} messages" in cap.out
    assert f"found at byte {len(data)}: another MCAP file starts at byte {len(data)}" in cap.out
    assert "run again with --split" in cap.err and cap.err.count("\n") == 1
    assert open_recording(out).metadata == open_recording(fired).metadata
    assert main(["info", str(out)]) == 0
    assert not split_path(out, 2).exists()


def test_recording_followed_by_a_coast_down_split(runs, tmp_path, capsys):
    fired, coast = runs["fired"], runs["coast"]
    joined = tmp_path / "joined.mcap"
    joined.write_bytes(fired.read_bytes() + coast.read_bytes())
    out = tmp_path / "fixed.mcap"
    report = recover(joined, out)
    assert by_topic(messages(out)) == by_topic(messages(fired))
    assert report.messages == len(messages(fired))
    assert [f.kind for f in report.findings] == [ANOTHER_FILE]
    assert report.findings[0].offset == fired.stat().st_size
    assert open_recording(out).metadata["test_point"] == open_recording(fired).metadata["test_point"]
    assert [r.messages for r in report.recordings] == [len(messages(fired)), len(messages(coast))]
    assert [r.output for r in report.recordings] == [out, None]

    assert main(["recover", str(joined), "-o", str(out), "--split", "--overwrite"]) == 0
    second = tmp_path / "fixed.2.mcap"
    assert f"wrote {second}" in capsys.readouterr().out
    assert by_topic(messages(out)) == by_topic(messages(fired))
    assert by_topic(messages(second)) == by_topic(messages(coast))
    assert open_recording(second).metadata == open_recording(coast).metadata
    assert main(["info", str(second)]) == 0


def test_cut_recording_followed_by_another(runs, tmp_path):
    """A .partial cut inside its third chunk with a complete recording written after it."""
    fired, motored = runs["fired"], runs["motored"]
    res = scan(fired)
    cut_at = (res.chunks[2].offset + res.chunks[2].end) // 2
    joined = tmp_path / "joined.mcap"
    joined.write_bytes(fired.read_bytes()[:cut_at] + motored.read_bytes())
    alone = tmp_path / "alone.mcap"
    alone.write_bytes(fired.read_bytes()[:cut_at])
    recover(alone, tmp_path / "alone_fixed.mcap")  # what the cut recording holds by itself
    out = tmp_path / "fixed.mcap"
    recover(joined, out)
    assert messages(out) == messages(tmp_path / "alone_fixed.mcap")
    report = recover(joined, out, split=True, overwrite=True)
    assert [f.kind for f in report.findings] == [ANOTHER_FILE]
    assert report.findings[0].offset == cut_at
    assert messages(out) == messages(tmp_path / "alone_fixed.mcap")
    assert len(messages(out)) == sum(c.messages for c in res.chunks[:2])
    assert by_topic(messages(split_path(out, 2))) == by_topic(messages(motored))


@pytest.mark.parametrize("where", ["after_itself", "at_the_end", "before_itself"])
def test_repeated_chunk_is_kept_once(runs, tmp_path, capsys, where):
    """A chunk's record copied after itself, to the end, or to before its own place (chunk 2
    after chunk 0): every message once, in the original order."""
    fired = runs["fired"]
    data = fired.read_bytes()
    res = scan(fired)
    assert len(res.chunks) == 4
    copy = res.chunks[1 if where != "before_itself" else 2]
    at = {"after_itself": copy.end, "at_the_end": res.chunks[-1].end, "before_itself": res.chunks[0].end}[where]
    size = copy.end - copy.offset
    original_at = copy.offset if at > copy.offset else copy.offset + size
    bad = tmp_path / "dup.mcap"
    bad.write_bytes(data[:at] + data[copy.offset:copy.end] + data[at:])
    out = tmp_path / "fixed.mcap"
    assert main(["recover", str(bad), "-o", str(out)]) == 1
    cap = capsys.readouterr()
    assert messages(out) == messages(fired)  # every message once, in the original order
    assert (f"found at byte {at}: chunk at bytes {at}-{at + size} is a copy of the chunk at byte {original_at} "
            f"(the same bytes, {copy.messages} messages); kept once, at byte {original_at}") in cap.out
    assert f"left out {copy.messages} repeated messages" in cap.out
    assert "repeated copies were left out" in cap.err
    report = recover(bad, out, overwrite=True, split=True)
    assert [f.kind for f in report.findings] == [REPEATED]
    assert report.repeated_messages == copy.messages and len(report.recordings) == 1
    assert main(["recover", str(bad), "-o", str(out), "--split", "--overwrite"]) == 0
    assert not split_path(out, 2).exists()


def test_partly_repeated_messages_are_kept_once(runs, tmp_path):
    """Messages repeated in a chunk of other bytes (a cut recording, then a chunk holding the
    first half of its last chunk's messages again): the repeats are found one by one, kept once."""
    from crankpress.recording.mcap_writer import LevelledWriter

    fired = runs["fired"]
    res = scan(fired)
    last = res.chunks[-1]
    with open(fired, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        tail = [(ch, m) for _, ch, m in reader.iter_messages(log_time_order=False)][-last.messages:]
    tail_file = tmp_path / "tail.mcap"
    with open(tail_file, "wb") as out:  # the same schema and channel ids as the recording's
        w = LevelledWriter(out)
        w.start(profile="crankpress", library="test")
        for sid in sorted(summary.schemas):
            schema = summary.schemas[sid]
            assert w.register_schema(schema.name, schema.encoding, schema.data) == sid
        for cid in sorted(summary.channels):
            ch = summary.channels[cid]
            assert w.register_channel(ch.topic, ch.message_encoding, ch.schema_id, dict(ch.metadata)) == cid
        for ch, m in tail[: len(tail) // 2]:
            w.add_message(ch.id, m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    extra = scan(tail_file).chunks
    assert len(extra) == 1
    bad = tmp_path / "partly.mcap"
    bad.write_bytes(fired.read_bytes()[:last.end] + tail_file.read_bytes()[extra[0].offset:extra[0].end])
    out = tmp_path / "fixed.mcap"
    report = recover(bad, out)
    assert messages(out) == messages(fired)
    assert [f.kind for f in report.findings] == [REPEATED] and report.repeated_messages == len(tail) // 2


def test_headerless_splice_of_another_recording(runs, tmp_path):
    """Another recording's records (its header lost) after a cut one: its description starts it."""
    fired, motored = runs["fired"], runs["motored"]
    res, other = scan(fired), scan(motored)
    body = motored.read_bytes()[other.metadata[0][0]:]  # from its first metadata record on
    bad = tmp_path / "splice.mcap"
    bad.write_bytes(fired.read_bytes()[:res.chunks[-1].end] + body)
    out = tmp_path / "fixed.mcap"
    recover(bad, out)
    assert by_topic(messages(out)) == by_topic(messages(fired))
    report = recover(bad, out, split=True, overwrite=True)
    assert report.findings[0].kind == NEW_RECORDING
    assert report.findings[0].offset == res.chunks[-1].end
    assert by_topic(messages(out)) == by_topic(messages(fired))
    assert by_topic(messages(split_path(out, 2))) == by_topic(messages(motored))
    assert open_recording(split_path(out, 2)).metadata["test_point"] == open_recording(motored).metadata["test_point"]


def test_chunks_of_another_recording_without_metadata(runs, tmp_path, capsys):
    """Only the chunks of another recording: its sequence numbers start again at 0; it cannot be
    written (no description), the first recording comes out whole, and even --split exits 1."""
    fired, motored = runs["fired"], runs["motored"]
    res, other = scan(fired), scan(motored)
    body = motored.read_bytes()[other.chunks[0].offset:other.chunks[-1].end]
    bad = tmp_path / "splice.mcap"
    bad.write_bytes(fired.read_bytes()[:res.chunks[-1].end] + body)
    out = tmp_path / "fixed.mcap"
    recover(bad, out)
    assert by_topic(messages(out)) == by_topic(messages(fired))
    assert main(["recover", str(bad), "-o", str(out), "--split", "--overwrite"]) == 1
    cap = capsys.readouterr()
    assert by_topic(messages(out)) == by_topic(messages(fired))
    assert f"found at byte {res.chunks[-1].end}: chunk at bytes" in cap.out
    assert "another recording starts here" in cap.out
    assert "recording 2 from byte" in cap.out and "not written: its description" in cap.out
    assert "recording 2 not written: its 'crankpress' metadata record" in cap.err
    assert not split_path(out, 2).exists()


def test_cut_recording_alone_is_not_flagged(runs, tmp_path, capsys):
    """The normal case: a recording cut at a chunk boundary and inside a chunk recovers as before, exit 0."""
    fired = runs["fired"]
    res = scan(fired)
    for cut_at in (res.chunks[2].end, res.chunks[3].offset + 100):
        cut = tmp_path / "run.mcap.partial"
        cut.write_bytes(fired.read_bytes()[:cut_at])
        out = tmp_path / "fixed.mcap"
        assert main(["recover", str(cut), "-o", str(out), "--overwrite"]) == 0
        assert "found at" not in capsys.readouterr().out
        assert messages(out) == messages(fired)[:sum(c.messages for c in res.chunks[:3])]


@pytest.mark.slow
def test_good_recordings_give_no_finding(runs, tmp_path):
    """Finished recordings of other kinds come out equal and unflagged: a processed one (its
    messages are not in log-time order across topics: a run's pressure traces before its cycles'
    figures, markers at time 0), a tooth-wheel one, a coast-down, a motored run."""
    processed, teeth = tmp_path / "processed.mcap", tmp_path / "teeth.mcap"
    assert main(["process", str(runs["fired"]), "-o", str(processed)]) == 0
    assert main(["record", "--source", "sim-teeth", "--cycles", "10", "-o", str(teeth)]) == 0
    times = [m[2] for m in messages(processed)]
    assert times != sorted(times)  # the case a log-time rule would take for a second recording
    for path in (processed, teeth, runs["coast"], runs["motored"]):
        out = tmp_path / f"{path.stem}_fixed.mcap"
        report = recover(path, out)
        assert not report.findings and report.was_complete and len(report.recordings) == 1, path
        assert by_topic(messages(out)) == by_topic(messages(path))
        assert main(["recover", str(path), "-o", str(out), "--overwrite"]) == 0


@pytest.mark.slow
def test_cut_at_any_byte_then_another_recording(runs, tmp_path):
    """A recording cut at 12 seeded bytes, a coast-down written after it: the first output is what
    the cut file alone recovers to, the second the whole coast-down, whatever the cut hit."""
    fired, coast = runs["fired"].read_bytes(), runs["coast"]
    rng = np.random.default_rng(24)
    for i, cut_at in enumerate(sorted(int(x) for x in rng.integers(2000, len(fired), 12))):
        alone, joined = tmp_path / f"alone{i}.mcap", tmp_path / f"joined{i}.mcap"
        alone.write_bytes(fired[:cut_at])
        joined.write_bytes(fired[:cut_at] + coast.read_bytes())
        want = recover(alone, tmp_path / f"alone{i}_fixed.mcap")
        out = tmp_path / f"fixed{i}.mcap"
        recover(joined, out)
        assert messages(out) == messages(tmp_path / f"alone{i}_fixed.mcap"), cut_at
        assert not want.findings, cut_at
        report = recover(joined, out, split=True, overwrite=True)
        assert [f.kind for f in report.findings] == [ANOTHER_FILE] and report.findings[0].offset == cut_at
        assert messages(out) == messages(tmp_path / f"alone{i}_fixed.mcap"), cut_at
        assert by_topic(messages(split_path(out, 2))) == by_topic(messages(coast)), cut_at


def test_split_refuses_an_existing_numbered_output(runs, tmp_path, capsys):
    """--split protects every file it writes: an existing NAME.2.mcap is refused, and then
    nothing is written, not even the first recording."""
    fired, coast = runs["fired"], runs["coast"]
    joined = tmp_path / "joined.mcap"
    joined.write_bytes(fired.read_bytes() + coast.read_bytes())
    assert main(["info", "--json", str(joined)]) == 2
    assert json.loads(capsys.readouterr().out)["mcap_files_at"] == [0, fired.stat().st_size]
    out = tmp_path / "fixed.mcap"
    split_path(out, 2).write_bytes(b"keep me")
    assert main(["recover", str(joined), "-o", str(out), "--split"]) == 2
    assert "fixed.2.mcap exists" in capsys.readouterr().err
    assert not out.exists() and split_path(out, 2).read_bytes() == b"keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fixed.2.mcap", "joined.mcap"]


@pytest.mark.slow
def test_any_chunk_copied_to_any_place(runs, tmp_path):
    """Each of the 4 chunks copied to before each chunk and to after the last (20 files): the
    output is the recording, every message once, in its order, and the copy is named."""
    fired = runs["fired"]
    data = fired.read_bytes()
    res = scan(fired)
    want = messages(fired)
    places = [c.offset for c in res.chunks] + [res.chunks[-1].end]
    for k, copy in enumerate(res.chunks):
        for at in places:
            bad = tmp_path / f"dup{k}_{at}.mcap"
            bad.write_bytes(data[:at] + data[copy.offset:copy.end] + data[at:])
            out = tmp_path / f"fixed{k}_{at}.mcap"
            report = recover(bad, out)
            assert messages(out) == want, (k, at)
            assert [f.kind for f in report.findings] == [REPEATED], (k, at)
            assert report.repeated_messages == copy.messages
            bad.unlink()
            out.unlink()


def test_second_header_without_its_magic(runs, tmp_path):
    """The second file's opening magic lost: its Header record alone starts it."""
    fired, coast = runs["fired"], runs["coast"]
    joined = tmp_path / "joined.mcap"
    joined.write_bytes(fired.read_bytes() + coast.read_bytes()[8:])
    out = tmp_path / "fixed.mcap"
    recover(joined, out)
    assert by_topic(messages(out)) == by_topic(messages(fired))
    report = recover(joined, out, split=True, overwrite=True)
    assert [f.kind for f in report.findings] == [ANOTHER_FILE]
    assert report.findings[0].offset == fired.stat().st_size
    assert by_topic(messages(split_path(out, 2))) == by_topic(messages(coast))
