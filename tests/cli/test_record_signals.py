"""SIGTERM and SIGHUP end `crankpress record` like Ctrl-C: a finished file, marked interrupted."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from crankpress.recording.reader import open_recording


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
@pytest.mark.slow
def test_signal_ends_recording_complete_and_marked(tmp_path, sig):
    out = tmp_path / "x.mcap"
    kept = tmp_path / "x.incomplete.mcap"  # an ended live recording is never under the final name
    proc = subprocess.Popen([sys.executable, "-m", "crankpress", "record", "--cycles", "2000", "-o", str(out), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    def writing() -> bool:  # the recorder's temporary file beside the output
        return any(p.stat().st_size > 100_000 for p in tmp_path.glob("x.mcap.*.partial"))

    while not writing() and time.monotonic() < deadline:
        time.sleep(0.1)  # wait until data is being written (imports take a while)
    time.sleep(1.0)
    assert proc.poll() is None, "the recording ended before the signal"
    os.kill(proc.pid, sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr  # documented: every stop signal ends like Ctrl-C, status 130
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1].startswith(f"interrupted by {sig.name}: kept {kept}, complete"), stderr
    assert not out.exists() and not list(tmp_path.glob("*.partial"))

    rec = open_recording(kept)  # complete: no allow_incomplete needed
    assert rec.complete
    stop = rec.metadata["interrupted"]
    assert stop["interrupted"] is True and stop["signal"] == sig.name
    assert stop["requested_cycles"] == 2000 and 0 < stop["cycles"] < 2000
    # the data it holds, to its last sample or edge (`info`'s duration: the sim's first sample is at 0), not
    # to where its last block starts (0.1 s less; a CAN tooth block's 232 teeth, 0.5 s of a 36-1 wheel at 800 rpm)
    from crankpress.recording.info import read_info

    assert 0 < stop["duration_s"] < 2000 * 0.12
    assert stop["duration_s"] == pytest.approx(read_info(kept).duration_s, abs=1e-6)
    assert rec.metadata["test_point"]["cycles"] == 2000  # what was asked stays, beside what was recorded
    markers = rec.blocks("/events")
    assert [m.kind for m in markers][-1] == "interrupted"
    assert sig.name in markers[-1].detail
    # cycles recorded agree with the 1-ppr edges in the file
    revs = sum(len(b.ticks) for b in rec.blocks("/raw/encoder/rev"))
    assert stop["cycles"] == (revs - 1) // 2

    info = subprocess.run([sys.executable, "-m", "crankpress", "info", str(kept)], capture_output=True, text=True)
    assert info.returncode == 0
    assert f"INTERRUPTED by {sig.name} after" in info.stdout and "of 2000 cycles" in info.stdout
    js = json.loads(subprocess.run([sys.executable, "-m", "crankpress", "info", "--json", str(kept)],
                                   capture_output=True, text=True).stdout)
    assert js["metadata"]["interrupted"]["signal"] == sig.name


def test_finished_recording_has_no_interrupted_section(tmp_path):
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed

    record(SimTestBed(cycles=3), tmp_path / "r.mcap", progress=False)
    rec = open_recording(tmp_path / "r.mcap")
    assert "interrupted" not in rec.metadata and not rec.blocks("/events")
