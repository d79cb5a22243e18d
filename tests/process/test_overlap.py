"""Processing on two cores: the reader and writer threads of ``crankpress process`` (process/offline.py,
process/derived.py, crankpress.background) give the bytes of the one-thread run, raise its errors, and
leave no thread or partial file behind.

Recordings: a simulated encoder run (3 cylinders), a short one (2 cycles), a simulated 60-2 tooth
wheel, a CAN tooth-stream log import and an angle-domain export import, each a few seconds long.
"""

from __future__ import annotations

import signal
import threading
import time

import can
import pytest
from helpers.can_logs import ecu
from helpers.own_data_files import angle_csv, doc_files

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.background import Behind, ahead
from crankpress.cli import main
from crankpress.process.derived import Sha256Beside, sha256_of
from crankpress.process.offline import process_recording
from crankpress.recording.reader import IncompleteRecordingError, RecordingError, open_recording
from crankpress.recording.recorder import Recorder


def crankpress_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith("crankpress-")]


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    """name -> a raw recording of each kind the chain takes."""
    d = tmp_path_factory.mktemp("overlap")
    record(SimTestBed(cycles=30, seed=4), d / "encoder.mcap", progress=False)
    record(SimTestBed(cycles=2, speed_rpm=1500, seed=1), d / "short.mcap", progress=False)
    assert main(["record", "--source", "sim-teeth", "--cycles", "6", "-o", str(d / "wheel.mcap"), "-q"]) == 0
    writer = can.BLFWriter(str(d / "vehicle.blf"))
    for m in ecu(False).frames():
        writer.on_message_received(m)
    writer.stop()
    assert main(["import", str(d / "vehicle.blf"), "-o", str(d / "can.mcap"), "-q"]) == 0
    angle_csv(d / "angle.csv")
    (d / "angle.toml").write_text(doc_files()["angle.toml"])
    assert main(["import", str(d / "angle.csv"), "--map", str(d / "angle.toml"), "-o", str(d / "angle.mcap"),
                 "-q"]) == 0
    return {name: d / f"{name}.mcap" for name in ("encoder", "short", "wheel", "can", "angle")}


@pytest.mark.parametrize("name", ["encoder", "short", "wheel", "can", "angle"])
def test_overlapped_file_is_byte_identical_to_one_thread(raw, tmp_path, name):
    one = process_recording(raw[name], tmp_path / "one.mcap", progress=False, overlap=False)
    two = process_recording(raw[name], tmp_path / "two.mcap", progress=False, overlap=True)
    assert one.counts == two.counts and sum(one.counts.values()) > 0
    assert (tmp_path / "one.mcap").read_bytes() == (tmp_path / "two.mcap").read_bytes()
    assert crankpress_threads() == []


def test_process_one_thread_option_writes_the_same_file(raw, tmp_path, capsys):
    assert main(["process", str(raw["encoder"]), "-o", str(tmp_path / "two.mcap"), "-q"]) == 0
    assert main(["process", str(raw["encoder"]), "-o", str(tmp_path / "one.mcap"), "-q", "--one-thread"]) == 0
    assert (tmp_path / "one.mcap").read_bytes() == (tmp_path / "two.mcap").read_bytes()
    assert crankpress_threads() == []


def _chunk_offsets(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return sorted((c.chunk_start_offset, c.chunk_length, c.compressed_size) for c in summary.chunk_indexes)


def test_damaged_chunk_is_the_same_error_from_the_reader_thread(raw, tmp_path, capsys):
    data = bytearray(raw["encoder"].read_bytes())
    start, length, compressed = _chunk_offsets(raw["encoder"])[2]  # a chunk in the middle of the data
    payload = start + length - compressed
    data[payload + compressed // 2: payload + compressed // 2 + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    out = tmp_path / "out"
    out.mkdir()
    errors = {}
    for overlap in (False, True):
        with pytest.raises(RecordingError) as exc:
            process_recording(bad, out / "der.mcap", progress=False, overlap=overlap)
        errors[overlap] = str(exc.value)
        assert list(out.iterdir()) == []
        assert crankpress_threads() == []
    assert errors[True] == errors[False]
    assert errors[True].startswith(f"{bad}: damaged chunk at byte {start}:")
    said = []
    for option in ([], ["--one-thread"]):
        capsys.readouterr()
        status = main(["process", str(bad), "-o", str(out / "cli.mcap"), "-q", *option])
        said.append((status, capsys.readouterr().err))
        assert list(out.iterdir()) == [] and crankpress_threads() == []
    assert said[0] == said[1] and said[0][0] == 2 and f"damaged chunk at byte {start}" in said[0][1]


def test_truncated_file_is_the_same_error_in_both_modes(raw, tmp_path):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw["encoder"].read_bytes()[:_chunk_offsets(raw["encoder"])[3][0] + 100])
    errors = []
    for overlap in (False, True):
        with pytest.raises(IncompleteRecordingError) as exc:
            process_recording(cut, tmp_path / "der.mcap", progress=False, overlap=overlap)
        errors.append(str(exc.value))
        assert not (tmp_path / "der.mcap").exists() and crankpress_threads() == []
    assert errors[0] == errors[1] and "cut off" in errors[0] and str(cut) in errors[0]


def test_the_source_is_hashed_beside_the_first_blocks(raw, tmp_path):
    """The derived file's ``source_sha256`` is hashed in a thread while the chain makes its first block:
    the file's digest (hashlib's of its bytes), its thread gone after; cancelled, it stops at its next
    chunk (a failure before the first block leaves no thread, above)."""
    import hashlib

    path = raw["encoder"]
    want = hashlib.sha256(path.read_bytes()).hexdigest()
    assert Sha256Beside(path).result() == sha256_of(path) == want
    process_recording(path, tmp_path / "der.mcap", progress=False)
    assert open_recording(tmp_path / "der.mcap").metadata["provenance"]["source_sha256"] == want
    stopped = Sha256Beside(path)
    stopped.cancel()
    assert crankpress_threads() == []
    stop = threading.Event()
    stop.set()
    assert sha256_of(path, stop=stop) == hashlib.sha256(b"").hexdigest()  # stopped before its first chunk


def test_writer_thread_failure_is_raised_and_leaves_no_file(raw, tmp_path, monkeypatch):
    original = Recorder.write
    calls = [0]

    def write(self, block, topic=None):
        calls[0] += 1
        if calls[0] == 7:
            raise OSError(28, "No space left on device")
        return original(self, block, topic)

    monkeypatch.setattr(Recorder, "write", write)
    errors = []
    for overlap in (False, True):
        calls[0] = 0
        with pytest.raises(OSError) as exc:
            process_recording(raw["encoder"], tmp_path / "der.mcap", progress=False, overlap=overlap)
        errors.append(str(exc.value))
        assert [p.name for p in tmp_path.iterdir()] == [] and crankpress_threads() == []
    assert errors == ["[Errno 28] No space left on device"] * 2


@pytest.fixture
def python_sigint():
    """Python's own SIGINT handler for the test (a run started in the background by a shell without job
    control inherits SIGINT ignored, and Python then keeps it ignored), put back after."""
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, ())  # not held by an earlier test's import
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_ctrl_c_in_the_processing_stops_both_threads_and_removes_the_file(raw, tmp_path, python_sigint):
    seen = [0]

    def interrupt(block):
        seen[0] += 1
        if seen[0] == 5:
            signal.raise_signal(signal.SIGINT)  # Python's handler: KeyboardInterrupt in this thread

    with pytest.raises(KeyboardInterrupt):
        process_recording(raw["encoder"], tmp_path / "der.mcap", progress=False, listeners=[interrupt])
    assert seen[0] == 5 and [p.name for p in tmp_path.iterdir()] == [] and crankpress_threads() == []


def test_every_process_kernel_releases_the_gil():
    from crankpress.cli.warm import package_kernels

    kernels = [k for k in package_kernels() if k.py_func.__module__.startswith("crankpress.process.")]
    assert len(kernels) > 50
    assert [k.py_func.__qualname__ for k in kernels if not k.targetoptions.get("nogil")] == []


# ---- crankpress.background -------------------------------------------------------------------
def test_ahead_keeps_order_and_stays_within_its_depth():
    produced = [0]

    def items():
        for i in range(200):
            produced[0] += 1
            yield i

    got, most_ahead = [], 0
    for i in ahead(items(), depth=3):
        time.sleep(0.0005 if i % 50 else 0.02)  # a slow consumer now and then: the thread fills the queue
        most_ahead = max(most_ahead, produced[0] - len(got) - 1)
        got.append(i)
    assert got == list(range(200))
    assert 2 <= most_ahead <= 4  # the queue's 3, plus the one the thread holds while it waits
    assert crankpress_threads() == []


def test_ahead_raises_the_threads_exception_after_the_items_before_it():
    failure = RecordingError("x.mcap: damaged chunk at byte 1234: CRC mismatch")

    def items():
        yield from range(5)
        raise failure

    got = []
    with pytest.raises(RecordingError) as exc:
        for i in ahead(items(), depth=2):
            got.append(i)
    assert exc.value is failure and got == [0, 1, 2, 3, 4]
    assert crankpress_threads() == []


def test_ahead_stopped_early_closes_the_source_in_its_thread():
    closed = []

    def items():
        try:
            yield from range(10_000)
        finally:
            closed.append(threading.current_thread().name)

    for i in ahead(items(), depth=2, name="crankpress-test"):
        if i == 3:
            break
    assert closed == ["crankpress-test"] and crankpress_threads() == []


def test_behind_consumes_in_order_and_raises_the_consumers_error_on_a_later_put():
    done = []

    def consume(x):
        if x == 10:
            raise ValueError("ten")
        done.append(x)

    with pytest.raises(ValueError, match="ten"):
        with Behind(consume, depth=2) as w:
            for i in range(1000):
                w.put(i)
    assert done == list(range(10)) and crankpress_threads() == []
    with Behind(done.append, depth=2) as w:
        for i in range(100):
            w.put(-i)
    assert done[10:] == [-i for i in range(100)]


def test_behind_cancel_drops_the_waiting_items():
    done = []
    gate = threading.Event()

    def consume(x):
        gate.wait()
        done.append(x)

    w = Behind(consume, depth=5)
    for i in range(5):
        w.put(i)
    threading.Timer(0.2, gate.set).start()  # item 0 finishes after cancel has told the thread to stop
    w.cancel()
    assert done == [0] and crankpress_threads() == []


def test_read_ahead_holds_a_bounded_number_of_runs(raw, monkeypatch):
    from crankpress.process import offline
    from crankpress.process.offline import READ_AHEAD_RUNS, raw_runs

    monkeypatch.setattr(offline, "COALESCE_S", 0.5)  # more runs than the reader may hold
    rec = open_recording(raw["encoder"])
    runs = raw_runs(rec, ["/raw/adc", "/raw/encoder/rev", "/raw/encoder/deg"])
    first = next(runs)
    time.sleep(0.3)  # the reader fills its queue and waits
    assert crankpress_threads() == ["crankpress-reader"]
    queued = runs.gi_frame.f_locals["q"].qsize()
    assert queued == READ_AHEAD_RUNS
    rest = list(runs)
    one = list(raw_runs(rec, ["/raw/adc", "/raw/encoder/rev", "/raw/encoder/deg"], overlap=False))
    assert len(one) > 3 * READ_AHEAD_RUNS
    assert [(type(b).__name__, len(b), b.time_s) for b in [first, *rest]] == [(type(b).__name__, len(b), b.time_s)
                                                                             for b in one]
    assert crankpress_threads() == []


@pytest.mark.slow
def test_sigint_while_the_threads_run_ends_as_interrupted_with_nothing_left(tmp_path):
    """``crankpress process`` signalled once its derived file is open (the reader and writer threads
    running): one line, status 130, no file, within seconds (no thread left waiting)."""
    import os
    import subprocess
    import sys

    raw = tmp_path / "long.mcap"
    record(SimTestBed(cycles=120, seed=2), raw, progress=False)
    out = tmp_path / "out"
    out.mkdir()
    for _ in range(3):  # a run that finishes before the signal lands is tried again
        proc = subprocess.Popen([sys.executable, "-m", "crankpress", "process", str(raw), "-o", str(out / "d.mcap"),
                                 "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while proc.poll() is None and not any(out.iterdir()):
            time.sleep(0.002)
        time.sleep(0.15)  # past the derived file's opening and the first kernels' loading, into the processing
        t0 = time.perf_counter()
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
        if proc.returncode == 0:
            (out / "d.mcap").unlink()
            continue
        assert proc.returncode == 130 and stderr.strip().splitlines()[-1] == "interrupted", stderr
        assert "Traceback" not in stderr and list(out.iterdir()) == []
        assert time.perf_counter() - t0 < 10.0
        return
    pytest.fail("the processing finished before the signal three times")
