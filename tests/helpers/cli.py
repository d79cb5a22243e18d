"""Recorded, calibrated and processed simulated files for the CLI tests, made one way."""

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main


def processed_run(d, *, cycles: int, seed: int, output: str):
    """Record a coast-down and a 1000 rpm 10 Nm run into folder ``d``, calibrate the encoder
    (``enc.json``) and process the run into ``d / output`` through the CLI; returns ``d``.

    The raw files are ``coast.mcap`` and ``run.mcap``; every step's exit status is checked.
    """
    record(SimTestBed(mode="coast_down"), d / "coast.mcap", progress=False)
    record(SimTestBed(speed_rpm=1000, load_nm=10, cycles=cycles, seed=seed), d / "run.mcap", progress=False)
    assert main(["calibrate", str(d / "coast.mcap"), "-o", str(d / "enc.json")]) == 0
    assert main(["process", str(d / "run.mcap"), "--encoder", str(d / "enc.json"),
                 "-o", str(d / output), "-q"]) == 0
    return d
