"""`rerun mcap check`, an independent MCAP validator, accepts our recordings."""

import os
import subprocess
import sys

import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed

RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")


def rerun_check(path):
    out = subprocess.run([RERUN, "mcap", "check", str(path)], capture_output=True, text=True, timeout=300)
    return out.returncode, out.stdout + out.stderr


@pytest.mark.parametrize("kind", ["test_point", "coast_down"])
@pytest.mark.slow
def test_rerun_mcap_check_accepts(tmp_path, kind):
    path = tmp_path / f"{kind}.mcap"
    cycles = 400 if kind == "test_point" else 1
    record(SimTestBed(speed_rpm=1000, load_nm=10, cycles=cycles, seed=3, mode=kind), path, progress=False)
    rc, text = rerun_check(path)
    assert rc == 0, text
    assert "ok" in text and "/raw/encoder/deg" in text


def test_rerun_mcap_check_rejects_garbage(tmp_path):
    path = tmp_path / "bad.mcap"
    path.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    rc, _ = rerun_check(path)
    assert rc != 0  # the validator is not a rubber stamp
