"""`crankpress export --format mdf4`: the command writes the MDF4 file of process/mdf_export.py, prints its summary."""

import json

import numpy as np
import pytest
from asammdf import MDF

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.process.offline import process_recording
from crankpress.recording.reader import open_recording


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("mdf4cli")
    record(SimTestBed(speed_rpm=2800, load_nm=15, cycles=4, seed=21), d / "run.mcap", progress=False)
    process_recording(d / "run.mcap", d / "run_processed.mcap", progress=False)
    return d


def _groups(path):
    with MDF(path) as mdf:
        return [g.channel_group.acq_name for g in mdf.groups]


def test_export_mdf4_writes_the_raw_and_the_processed_file(files, tmp_path, capsys):
    assert main(["export", str(files / "run.mcap"), "--format", "mdf4", "-o", str(tmp_path / "raw.mf4")]) == 0
    out = capsys.readouterr().out
    assert f"wrote {tmp_path / 'raw.mf4'}" in out and "adc (4 channels x" in out
    assert {"adc", "encoder rev", "encoder deg", "setpoint"} <= set(_groups(tmp_path / "raw.mf4"))
    assert main(["export", str(files / "run_processed.mcap"), "--format", "mdf4", "-o", str(tmp_path / "p.mf4")]) == 0
    assert "no raw data" in capsys.readouterr().out
    metrics = [b for _, _, b in open_recording(files / "run_processed.mcap").iter_messages(["/derived/cycles"])]
    with MDF(tmp_path / "p.mf4") as mdf:
        names = [g.channel_group.acq_name for g in mdf.groups]
        pmax = mdf.get("pmax_bar", group=names.index("cycles cylinder 1")).samples
        assert json.loads(mdf.header.description)["metadata"]["test_point"]["speed_rpm"] == 2800
    np.testing.assert_array_equal(pmax, [m.pmax_bar for m in metrics if m.cylinder == 1])


def test_export_mdf4_default_name_and_refusals(files, tmp_path, capsys):
    src = tmp_path / "run_processed.mcap"
    src.write_bytes((files / "run_processed.mcap").read_bytes())
    assert main(["export", str(src), "--format", "mdf4"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run_processed.mcap", "run_processed.mf4"]
    before = (tmp_path / "run_processed.mf4").read_bytes()
    capsys.readouterr()
    assert main(["export", str(src), "--format", "mdf4"]) == 2
    assert "exists; crankpress never overwrites an MDF4 file" in capsys.readouterr().err
    assert (tmp_path / "run_processed.mf4").read_bytes() == before
    assert main(["export", str(src), "--format", "mdf4", "-o", str(src), "--overwrite"]) == 2
    assert "is the input" in capsys.readouterr().err
    assert main(["export", str(src), "--format", "mdf4", "--overwrite"]) == 0
    assert "pressure" in _groups(tmp_path / "run_processed.mf4")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run_processed.mcap", "run_processed.mf4"]
