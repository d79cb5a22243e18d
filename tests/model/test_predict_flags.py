"""What the processing knows about a cycle reaches its reconstruction: a misfire the crank kinematics
found, and a reconstruction that is no pressure, are flags of `predict`'s output, of `export`'s table
and of `plot`'s crosses (checked against the simulator's misfires, on a V-twin firing at 0 / 270 deg)."""

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.model.predict import PLAUSIBLE_PRESSURE_BAR
from crankpress.model.workflow import input_arrays, load_bundle
from crankpress.process.cycle_table import IMPLAUSIBLE_COLUMN
from crankpress.process.dataset import load_cycles, load_misfires
from crankpress.recording.blocks import CycleFlag
from crankpress.recording.reader import open_recording

pytestmark = pytest.mark.slow

MISFIRE, IMPLAUSIBLE = int(CycleFlag.MISFIRE), int(CycleFlag.IMPLAUSIBLE_RECONSTRUCTION)


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    """A processed V-twin run with random and periodic misfires of both cylinders, a model trained on
    it, and the simulator's misfires ((cycle, cylinder))."""
    d = tmp_path_factory.mktemp("flags")
    cfg = SimConfig().replace(engine={"n_cylinders": 2, "firing_tdc_deg": (0.0, 270.0)},
                              adc={"channels": ("p_cyl1", "p_cyl2", "p_man")},
                              combustion={"misfire_probability": 0.04, "misfire_every": 5})
    bed = SimTestBed(cfg, speed_rpm=1200, load_nm=12, cycles=80, seed=4)
    record(bed, d / "run.mcap", progress=False)
    assert main(["process", str(d / "run.mcap"), "-o", str(d / "p.mcap"), "-q"]) == 0
    assert main(["train", str(d / "p.mcap"), "-o", str(d / "m"), "--epochs", "3", "--hidden", "4",
                 "--train-cycles", "10", "--val-cycles", "5", "--prior", "lagged", "-q"]) == 0
    truth = {(int(k), int(c)) for k, c in bed.metadata()["test_point"]["misfires"]}
    return d, truth


def _export(processed, pred):
    out = pred.with_suffix(".parquet")
    assert main(["export", str(processed), "--prediction", str(pred), "-o", str(out), "--overwrite"]) == 0
    return pq.read_table(out).to_pandas()


def test_misfires_are_flagged_in_the_prediction_its_table_and_its_plot(twin, capsys):
    """Before: every reconstructed misfire had reconstructed_flags 0, a virtual Pmax like a fired one."""
    d, truth = twin
    pred = d / "pred.mcap"
    capsys.readouterr()
    assert main(["predict", "--model", str(d / "m.json"), str(d / "p.mcap"), "-o", str(pred)]) == 0
    out = " ".join(capsys.readouterr().out.split())
    t = _export(d / "p.mcap", pred)
    rows = t[t.reconstructed_flags.notna()]
    keys = list(zip(rows.cycle.astype(int), rows.cylinder.astype(int)))
    flagged = {k for k, f in zip(keys, rows.reconstructed_flags.astype(int)) if f & MISFIRE}
    assert flagged == set(load_misfires(d / "p.mcap").misfires()) & set(keys)  # the kinematics' ratings, carried
    misfired = truth & set(keys)
    assert {c for _, c in misfired} == {1, 2} and len(misfired) >= 15  # both cylinders misfire
    assert len(flagged & misfired) >= 0.95 * len(misfired) and len(flagged - misfired) <= 1  # against the truth
    n = len(flagged)
    assert f"{n} cylinder-cycles rated a misfire by the crank kinematics (flagged MISFIRE)" in out
    assert open_recording(pred).metadata["prediction"]["misfire_cylinder_cycles"] == n
    assert not (rows.reconstructed_flags.astype(int) & IMPLAUSIBLE).any() and not rows[IMPLAUSIBLE_COLUMN].any()

    assert main(["plot", str(pred), "--what", "cycles", "-o", str(d / "c.png")]) == 0
    from crankpress.cli.plot import read_predicted

    pr = read_predicted(open_recording(pred), pred)
    assert int((pr.flags & MISFIRE != 0).sum()) == n
    from crankpress.viz import plot as V

    fig = V.cycles_figure(pr.cycles, pr.figures, list(pr.cylinders), title="", flagged=pr.flags != 0)
    crosses = [ln for ln in fig.axes[0].get_lines() if ln.get_marker() == "x"]
    assert sum(int(np.isfinite(ln.get_ydata()).sum()) for ln in crosses) == n


def test_implausible_reconstructions_are_a_column_and_a_flag_of_the_table(twin, tmp_path):
    """Before: the table had no column for the implausible_reconstruction markers and reconstructed_flags 0
    there: NaN figures in a row that read as a good cycle."""
    d, truth = twin
    for p in d.glob("m.*"):
        shutil.copy(p, tmp_path / p.name)
    b, cs = load_bundle(d / "m.json"), load_cycles(d / "p.mcap")
    top = b.estimators[b.method("ragd", what="m.json")].predict(input_arrays(cs, b.inputs)).max(axis=1)
    # shift the model's output so that about half the cycles peak above the plausible range (no cycle within
    # 0.05 bar of the limit): the closed form of which cycles are implausible is top + shift > 500 bar
    shift = PLAUSIBLE_PRESSURE_BAR[1] - float(np.median(top))
    gaps = np.abs(top + shift - PLAUSIBLE_PRESSURE_BAR[1])
    shift += 0.1 if gaps.min() <= 0.05 else 0.0
    expected = {int(k) for k, v in zip(cs.cycles, top + shift) if v > PLAUSIBLE_PRESSURE_BAR[1]}
    assert 0.2 * len(cs) < len(expected) < 0.8 * len(cs)
    doc = json.loads((tmp_path / "m.json").read_text())
    doc["scaling"]["target_offset_bar"] += shift
    (tmp_path / "m.json").write_text(json.dumps(doc))
    pred = tmp_path / "pred.mcap"
    assert main(["predict", "--model", str(tmp_path / "m.json"), str(d / "p.mcap"), "-o", str(pred),
                 "--method", "ragd"]) == 0
    t = _export(d / "p.mcap", pred)
    rows = t[t.reconstructed_flags.notna()]
    marked = set(rows.cycle[rows[IMPLAUSIBLE_COLUMN].astype(bool)].astype(int))
    assert marked == expected
    bits = rows.reconstructed_flags.astype(int)
    assert set(rows.cycle[(bits & IMPLAUSIBLE) != 0].astype(int)) == expected
    assert rows.reconstructed_pmax_bar.isna().tolist() == rows[IMPLAUSIBLE_COLUMN].tolist()
    keys = set(zip(rows.cycle.astype(int), rows.cylinder.astype(int)))
    misfires = set(load_misfires(d / "p.mcap").misfires()) & keys
    assert misfires and {k for k, f in zip(zip(rows.cycle.astype(int), rows.cylinder.astype(int)), bits)
                         if f & MISFIRE} == misfires  # carried beside it
    assert t[IMPLAUSIBLE_COLUMN].isna().sum() == t.reconstructed_flags.isna().sum()  # null where not reconstructed
