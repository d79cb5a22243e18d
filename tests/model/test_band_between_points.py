"""`predict` of a model trained on two operating points at a point between them: with two points no
error between them can be estimated (leave one point out needs three, so the model has no map term) and
the band is the trained points' cycle-to-cycle error alone. `predict` says so, counts those cycles, and
says nothing at a trained point. Checked on study engine "b" (not the simulator's default) against the
simulator's true Pmax: the band stated between the points holds far fewer than the 95 % it holds at them."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def two_speeds(tmp_path_factory):
    """Engine "b" at 1000 and 2000 rpm, 10 Nm (the model, RAGD on the lagged prior, 1 epoch), and 1500 rpm
    10 Nm between them; 110 cycles each, processed."""
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.config import SimConfig
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.cli import main
    from crankpress.cli.study import SIM_ENGINES

    d = tmp_path_factory.mktemp("two_speeds")
    cfg = SimConfig().replace(**SIM_ENGINES["b"])
    for i, rpm in enumerate((1000, 2000, 1500)):
        record(SimTestBed(cfg, speed_rpm=rpm, load_nm=10, cycles=110, seed=20 + i), d / f"r{rpm}.mcap",
               progress=False)
        assert main(["process", str(d / f"r{rpm}.mcap"), "-o", str(d / f"p{rpm}.mcap"), "-q"]) == 0
    assert main(["train", str(d / "p1000.mcap"), str(d / "p2000.mcap"), "-o", str(d / "m"), "--epochs", "1",
                 "--hidden", "2", "--train-cycles", "30", "--val-cycles", "10", "--gap", "0", "--prior", "lagged",
                 "--no-baselines", "-q"]) == 0
    return d


def _coverage(pred, raw):
    """Share of cylinder cycles whose true Pmax (the simulator's) lies inside the stated band."""
    from crankpress.recording.reader import open_recording

    truth = {(b.cycle, b.cylinder): b.pmax_bar for b in open_recording(raw).blocks("/truth/cycles")}
    rows = [(abs(b.pmax_bar - truth[b.cycle, b.cylinder]), b.pmax_band_bar)
            for b in open_recording(pred).blocks("/model/cycles") if (b.cycle, b.cylinder) in truth]
    err, band = np.array(rows).T
    assert np.isfinite(band).all()
    return float(np.mean(err <= band))


def test_between_two_trained_points_predict_says_the_band_holds_no_error_between_them(two_speeds, capsys):
    from crankpress.cli import main
    from crankpress.recording.reader import open_recording

    d = two_speeds
    capsys.readouterr()
    assert main(["predict", "--model", str(d / "m.json"), str(d / "p1500.mcap"), "-o", str(d / "q1500.mcap")]) == 0
    cap = capsys.readouterr()
    err, out = " ".join(cap.err.split()), " ".join(cap.out.split())
    meta = open_recording(d / "q1500.mcap").metadata["prediction"]
    n = meta["band"]["unmapped_cycles"]
    assert n >= 100 and meta["outside_validity_cycles"] == 0
    assert (f"warning: p1500.mcap: the error bar holds no error between the trained points on {n} of {n} cycles, "
            "which lie between the model's 2 trained points") in err
    assert "`crankpress model-info --model m.json` says where to measure next" in err
    assert f"({n} between the trained points, their band without the error there)" in out
    between = _coverage(d / "q1500.mcap", d / "r1500.mcap")

    assert main(["predict", "--model", str(d / "m.json"), str(d / "p1000.mcap"), "-o", str(d / "q1000.mcap")]) == 0
    cap = capsys.readouterr()
    assert "between the trained points" not in cap.err + cap.out
    assert open_recording(d / "q1000.mcap").metadata["prediction"]["band"]["unmapped_cycles"] == 0
    at = _coverage(d / "q1000.mcap", d / "r1000.mcap")
    assert at >= 0.85 and between < at - 0.2, (at, between)  # the warning's reason, on the truth
