"""Same seed -> the same recording, byte for byte; another seed -> another recording."""

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed


def rec(path, seed):
    record(SimTestBed(speed_rpm=1000, load_nm=10, cycles=8, seed=seed), path, progress=False)
    return path.read_bytes()


def test_same_seed_same_bytes(tmp_path):
    a = rec(tmp_path / "a.mcap", 4)
    b = rec(tmp_path / "b.mcap", 4)
    c = rec(tmp_path / "c.mcap", 5)
    assert a == b
    assert a != c
