"""`recover NAME.mcap` finds what an interrupted recording to NAME.mcap left beside it, and
says in words what it found.

A recording killed outright (kill -9, power loss) leaves ``NAME.mcap.<token>.partial``, one
ended by Ctrl-C ``NAME.incomplete.mcap``; ``NAME.mcap`` itself never appears. The file names
are made by the writer's own rule (:class:`crankpress.recording.output.AtomicOutput`), the
cut files from a real simulator recording, cut at its chunks' byte offsets; the last test is
a real ``kill -9`` of ``crankpress record`` and a real ``crankpress recover`` afterwards.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.recording.output import AtomicOutput, incomplete_path
from crankpress.recording.reader import open_recording
from crankpress.recording.recover import leftovers, recover
from crankpress.recording.scan import scan
from crankpress.wording import seconds


def _sha256(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _partial_name(path):
    """The temporary file a live recording to ``path`` writes (the recorder's own naming)."""
    out = AtomicOutput(path, keep_partial_as=incomplete_path(path))
    tmp = out.begin()
    tmp.unlink()
    return tmp


def _said(capsys) -> str:
    """stdout of the last command, its wrapped lines joined."""
    return " ".join(capsys.readouterr().out.split())


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """A finished 1300 rpm 15 Nm recording of 50 cycles (several chunks) and its chunks."""
    path = tmp_path_factory.mktemp("full") / "full.mcap"
    with SimTestBed.from_options(rpm=1300.0, load=15.0, cycles=50, seed=4) as src:
        record(src, path, progress=False)
    chunks = scan(path).chunks
    assert len(chunks) >= 4
    return path, chunks


def test_leftovers_are_found_by_the_writers_names_newest_first(tmp_path):
    run = tmp_path / "run.mcap"
    older, newer = _partial_name(run), _partial_name(run)
    kept = incomplete_path(run)
    again = kept.with_name("run.incomplete.2.mcap")
    decoys = [tmp_path / n for n in ("." + older.name, "xrun.mcap." + older.name.split(".")[-2] + ".partial",
                                     "run.mcap.partial", "other.mcap.0a1b2c3d.partial", older.name + ".bak",
                                     "run.incomplete.x.mcap", "run.mcap")]
    for i, p in enumerate([kept, again, older, newer, *decoys[:-1]]):
        p.write_bytes(b"x")
        os.utime(p, ns=(10**18 + i * 10**9, 10**18 + i * 10**9))
    (tmp_path / ("run.mcap.deadbeef.partial")).mkdir()  # a folder is no leftover
    assert older.name.startswith("run.mcap.") and older.name.endswith(".partial")
    assert leftovers(run) == [newer, older, again, kept]
    assert leftovers(tmp_path / "none.mcap") == []
    assert leftovers(tmp_path / "no_folder" / "run.mcap") == []
    # a name too long for the file system's limit is cut in the temporary name: still found
    long = tmp_path / ("l" * 250 + ".mcap")
    cut = _partial_name(long)
    cut.write_bytes(b"x")
    assert len(cut.name) <= 255 and not cut.name.startswith(long.name)
    assert leftovers(long) == [cut]


def test_recover_reads_the_partial_file_and_says_where_it_was_cut(full, tmp_path, capsys):
    src, chunks = full
    data = src.read_bytes()
    run = tmp_path / "run.mcap"
    partial = _partial_name(run)
    partial.write_bytes(data[:chunks[2].offset + 312])  # 312 B into the third chunk
    before = _sha256(partial)
    out = tmp_path / "fixed.mcap"
    assert main(["recover", str(run), "-o", str(out)]) == 0
    said = _said(capsys)
    assert said.startswith(f"{run}: no such file; reading {partial}, left by a recording that was killed "
                           "(kill -9, power loss)"), said
    kept_s = (chunks[1].message_end_time - chunks[0].message_start_time) / 1e9
    assert f"{partial} was cut off; wrote {out}" in said
    assert (f"the file ends 312 B into an unfinished chunk (cut off while writing it); everything up to the "
            f"last complete chunk, {seconds(kept_s)} of data, is kept") in said, said
    assert f"kept {chunks[0].messages + chunks[1].messages} messages (2 of 2 chunks)" in said
    assert _sha256(partial) == before and not run.exists()
    rec = open_recording(out)
    t0, t1 = rec.time_range_ns()
    assert (t1 - t0) / 1e9 == pytest.approx(kept_s)


def test_a_file_cut_between_chunks_keeps_all_of_it(full, tmp_path):
    src, chunks = full
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:chunks[3].offset])  # three chunks and their indexes, whole
    report = recover(cut, tmp_path / "fixed.mcap")
    assert report.cut_off is not None and report.cut_off.unfinished_bytes == 0 and report.only_cut_off
    assert report.messages == sum(c.messages for c in chunks[:3])
    kept_s = (chunks[2].message_end_time - chunks[0].message_start_time) / 1e9
    assert report.kept_duration_s == pytest.approx(kept_s)
    assert report.in_words() == [
        "the file ends after its last complete chunk, without the summary and footer that a finished "
        f"recording ends with (cut off while recording); all of it, {seconds(kept_s)} of data, is kept"]
    whole = recover(src, tmp_path / "again.mcap")
    assert whole.cut_off is None and whole.was_complete
    assert whole.in_words()[0].startswith("the file was finished and undamaged; all of it, ")


def test_of_several_leftovers_the_newest_is_read_and_the_others_named(full, tmp_path, capsys):
    src, chunks = full
    data = src.read_bytes()
    run = tmp_path / "run.mcap"
    old, new = _partial_name(run), _partial_name(run)
    old.write_bytes(data[:chunks[1].offset])
    new.write_bytes(data[:chunks[3].offset + 20])
    shutil.copy(src, incomplete_path(run))
    for i, p in enumerate([incomplete_path(run), old, new]):
        os.utime(p, (1.7e9 + 60 * i, 1.7e9 + 60 * i))
    assert main(["recover", str(run), "-o", str(tmp_path / "fixed.mcap")]) == 0
    said = _said(capsys)
    assert f"reading {new}," in said and "the newest of 3 such files beside it; to recover another, name it:" in said
    assert all(str(p) in said for p in (old, incomplete_path(run)))
    assert "the file ends 20 B into an unfinished chunk" in said
    assert open_recording(tmp_path / "fixed.mcap").topics()  # the newest one's three chunks
    assert sum(t.count for t in open_recording(tmp_path / "fixed.mcap").topics()) == sum(
        c.messages for c in chunks[:3])


def test_a_ctrl_c_leftover_is_found_too(full, tmp_path, capsys):
    src, _ = full
    run = tmp_path / "run.mcap"
    shutil.copy(src, incomplete_path(run))
    assert main(["recover", str(run), "-o", str(tmp_path / "fixed.mcap")]) == 0
    said = _said(capsys)
    assert said.startswith(f"{run}: no such file; reading {incomplete_path(run)}, left by a recording ended by "
                           "Ctrl-C or a signal"), said
    assert main(["recover", str(tmp_path / "never.mcap"), "-o", str(tmp_path / "f2.mcap")]) == 2
    assert "never.mcap: no such file" in capsys.readouterr().err


@pytest.mark.slow
def test_kill_9_during_record_then_recover_the_name_it_was_recorded_to(tmp_path):
    """The issue's acceptance: a real ``kill -9`` of ``crankpress record -o x.mcap``, then
    ``crankpress recover x.mcap -o y.mcap`` finds the partial file and recovers it, unchanged."""
    cmd = [sys.executable, "-m", "crankpress"]
    proc = subprocess.Popen([*cmd, "record", "--rpm", "1700", "--load", "25", "--cycles", "4000", "-q",
                             "-o", "x.mcap"], cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    try:
        while True:  # until the partial file holds two complete chunks
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else proc.returncode
            assert time.monotonic() < deadline, "no complete chunk after 300 s"
            found = list(tmp_path.glob("x.mcap.*.partial"))
            if found and found[0].stat().st_size > 8 and len(scan(found[0]).kept_chunks) >= 2:
                break
            time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    (partial,) = tmp_path.glob("x.mcap.*.partial")
    assert not (tmp_path / "x.mcap").exists()
    before = _sha256(partial)
    intact = scan(partial)
    done = subprocess.run([*cmd, "recover", "x.mcap", "-o", "y.mcap"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    said = " ".join(done.stdout.split())
    assert said.startswith(f"x.mcap: no such file; reading {partial.name}, left by a recording that was killed"), said
    assert "everything up to the last complete chunk" in said or "all of it" in said
    assert _sha256(partial) == before
    with open(tmp_path / "y.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == intact.kept_messages()
    rec = open_recording(tmp_path / "y.mcap")
    assert rec.complete and rec.metadata["test_point"]["speed_rpm"] == 1700.0
    assert {t.topic for t in rec.topics()} >= {"/raw/encoder/deg", "/raw/adc"}


def test_a_file_cut_inside_its_first_chunk_keeps_only_the_description(full, tmp_path, capsys):
    src, chunks = full
    cut = tmp_path / "early.mcap"
    cut.write_bytes(src.read_bytes()[:chunks[0].offset + 100])
    assert main(["recover", str(cut), "-o", str(tmp_path / "fixed.mcap")]) == 0
    said = _said(capsys)
    assert "no complete chunk survived: only the recording's description (its metadata) is kept" in said, said
    assert "kept 0 messages (0 of 0 chunks)" in said
    assert open_recording(tmp_path / "fixed.mcap").metadata["test_point"]["speed_rpm"] == 1300.0


def test_a_file_cut_inside_a_message_index_is_cut_in_an_unfinished_record(full, tmp_path):
    src, chunks = full
    cut = tmp_path / "index.mcap"
    cut.write_bytes(src.read_bytes()[:chunks[1].end + 5])  # 5 B into the message index after chunk 2
    report = recover(cut, tmp_path / "fixed.mcap")
    assert report.cut_off is not None and not report.cut_off.chunk and report.cut_off.unfinished_bytes == 5
    assert report.messages == chunks[0].messages + chunks[1].messages
    assert report.in_words()[-1].startswith("the file ends 5 B into an unfinished record (cut off while writing it)")
