"""A command an error advises runs as it is printed, pasted into a shell, also when the file's path holds
spaces and non-ASCII characters (a test-bed folder such as ``Prüfstand 2/day 1``): the path is quoted."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.process.dataset import load_cycles
from crankpress.recording.reader import open_recording

#: Not the simulator's default engine: one cylinder, its index 12 deg after firing TDC, 1700 rpm.
ONE_CYLINDER = SimConfig().replace(engine={"n_cylinders": 1, "firing_tdc_deg": (0.0,)},
                                   encoder={"index_angle_deg": 12.0}, adc={"channels": ("p_cyl1", "p_man")})


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("bed") / "Prüfstand 2" / "day 1 (ü)"
    d.mkdir(parents=True)
    record(SimTestBed(config=ONE_CYLINDER, speed_rpm=1700, load_nm=9, cycles=60, seed=3), d / "run 1.mcap",
           progress=False)
    return d


def _advised(err: str, command: str) -> list[str]:
    """The argv (after ``crankpress``) of the ```crankpress COMMAND ...``` the error line advises."""
    m = re.search(rf"`(crankpress {command} [^`]*)`", err)
    assert m, err
    return shlex.split(m.group(1))[1:]


def test_the_recover_advised_for_a_cut_off_file_runs_as_printed(folder, tmp_path, monkeypatch, capsys):
    """Before: ``run `crankpress recover /tmp/.../Prüfstand 2/day 1 (ü)/cut.mcap -o FIXED.mcap``` (the shell
    splits the path at its spaces and refuses the parentheses)."""
    data = (folder / "run 1.mcap").read_bytes()
    cut = folder / "cut run.mcap"
    cut.write_bytes(data[: len(data) * 3 // 4])
    assert main(["process", str(cut), "-o", str(tmp_path / "p.mcap")]) == 2
    argv = _advised(capsys.readouterr().err, "recover")
    assert argv[1] == str(cut)
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 0
    kept = open_recording(tmp_path / "FIXED.mcap")
    want = open_recording(folder / "run 1.mcap")
    got_adc = np.concatenate([b.codes for b in kept.blocks("/raw/adc")])
    want_adc = np.concatenate([b.codes for b in want.blocks("/raw/adc")])
    assert 0 < len(got_adc) < len(want_adc)
    np.testing.assert_array_equal(got_adc, want_adc[: len(got_adc)])  # what was kept is the recording's start


def test_the_process_advised_for_a_raw_recording_runs_as_printed(folder, tmp_path, monkeypatch, capsys):
    """Before: ``process it first (`crankpress process run 1.mcap`)``: the file's name without its folder,
    split at the space."""
    monkeypatch.chdir(folder.parent.parent)
    rel = Path(folder.parent.name) / folder.name / "run 1.mcap"
    assert main(["export", str(rel), "-o", str(tmp_path / "c.parquet")]) == 2
    argv = _advised(capsys.readouterr().err, "process")
    assert argv == ["process", str(rel)]
    assert main([*argv, "-o", str(tmp_path / "run_processed.mcap")]) == 0
    cycles = load_cycles(tmp_path / "run_processed.mcap")
    assert cycles.cylinders == (1,) and len(cycles.cycles) >= 50  # 60 cycles recorded, less the ends
