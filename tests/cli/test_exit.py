"""The ``crankpress`` command's exit (:func:`crankpress.__main__.run`): the heap is frozen before
the interpreter shuts down, so that its final collections do not walk every object numba made,
while ``atexit`` handlers still run and the output is complete."""

from __future__ import annotations

import subprocess
import sys

from crankpress.cli import main

_RUN = ("import atexit, gc, sys\n"
        "atexit.register(lambda: print('frozen at exit:', gc.get_freeze_count()))\n"
        "sys.argv = ['crankpress', *sys.argv[1:]]\n"
        "from crankpress.__main__ import run\n"
        "raise SystemExit(run())\n")


def test_process_exits_with_the_heap_frozen_and_its_output_whole(tmp_path):
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed

    raw, out = tmp_path / "run.mcap", tmp_path / "run_p.mcap"
    record(SimTestBed(speed_rpm=1800, load_nm=12, cycles=6, seed=3), raw, progress=False)
    done = subprocess.run([sys.executable, "-c", _RUN, "process", str(raw), "-o", str(out), "-q"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    frozen = int(done.stdout.strip().splitlines()[-1].split(":")[1])
    assert frozen > 10_000  # numba's and the chain's objects, not collected at shutdown
    assert main(["process", str(raw), "-o", str(tmp_path / "in_process.mcap"), "-q"]) == 0
    assert out.read_bytes() == (tmp_path / "in_process.mcap").read_bytes()


def test_an_error_exit_is_frozen_too(tmp_path):
    done = subprocess.run([sys.executable, "-c", _RUN, "info", str(tmp_path / "missing.mcap")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "missing.mcap" in done.stderr
    assert int(done.stdout.strip().splitlines()[-1].split(":")[1]) > 0
