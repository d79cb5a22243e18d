"""A `crankpress record` killed with SIGKILL keeps every complete chunk."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from crankpress.recording.reader import open_recording
from crankpress.recording.recover import recover

ARGS = ["--rpm", "1000", "--load", "10", "--cycles", "150", "--seed", "7", "-q"]


def run_record(path):
    return subprocess.Popen([sys.executable, "-m", "crankpress", "record", *ARGS, "-o", str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


@pytest.mark.slow
def test_sigkill_keeps_complete_chunks(tmp_path):
    ref = tmp_path / "ref.mcap"
    proc = run_record(ref)
    assert proc.wait(timeout=300) == 0, proc.stderr.read().decode()
    ref_bytes = ref.read_bytes()
    with open(ref, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 8

    rng = np.random.default_rng()
    target = int(rng.uniform(0.2, 0.8) * len(ref_bytes))
    final = tmp_path / "killed.mcap"
    proc = run_record(final)
    deadline = time.monotonic() + 300
    cut = None
    while proc.poll() is None and time.monotonic() < deadline:
        # a recording in progress is written as killed.mcap.<random>.partial (crankpress.recording.output)
        cut = cut or next(iter(tmp_path.glob("killed.mcap.*.partial")), None)
        if cut is not None and cut.stat().st_size >= target:
            os.kill(proc.pid, signal.SIGKILL)
            break
        time.sleep(0.002)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, "record finished before it could be killed"
    assert not final.exists()  # nothing that looks complete under the final name
    data = cut.read_bytes()
    assert 0 < len(data) < len(ref_bytes)
    assert data == ref_bytes[: len(data)]  # deterministic: the killed file is a prefix

    # every chunk whose record is complete in the killed file must be read back whole
    complete = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= len(data)]
    ref_msgs = list(open_recording(ref).iter_messages())
    expected = sum(1 for _, t, _ in ref_msgs if any(
        c.message_start_time <= t <= c.message_end_time for c in complete))
    got = list(open_recording(cut, allow_incomplete=True).iter_messages())
    assert len(got) >= expected > 0
    for (ta, a_time, a), (tb, b_time, b) in zip(ref_msgs, got):
        assert (ta, a_time, type(a)) == (tb, b_time, type(b))

    fixed = tmp_path / "fixed.mcap"
    report = recover(cut, fixed)
    assert report.messages == len(got)
    check = subprocess.run([os.path.join(os.path.dirname(sys.executable), "rerun"), "mcap", "check", str(fixed)],
                           capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
