"""A model trained on a recording that indicates one cylinder learned that cylinder's pressure only: on a
recording that indicates every cylinder, `predict` writes the others without an error bar and says so, and
`evaluate` says so; checked against the simulator's true Pmax on a four-cylinder (not the simulator's
default engine): cylinder 1 is reconstructed within its band, the others are far off (before, they were
written with a band as narrow as cylinder 1's and nothing was said)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.recording.reader import open_recording

pytestmark = pytest.mark.slow

FOUR = {"engine": {"bore_m": 0.081, "stroke_m": 0.0776, "conrod_m": 0.140, "compression_ratio": 11.5,
                   "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
        "crank_train": {"j0_kg_m2": 0.13}, "coupling": {"mode_hz": 22.0}}
ALL = ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")


@pytest.fixture(scope="module")
def four(tmp_path_factory):
    """One recording indicating cylinder 1 only (trained on: RAGD on the lagged prior, 1 epoch) and one of
    the same point indicating all four; 90 cycles each, processed."""
    d = tmp_path_factory.mktemp("untrained")
    for name, channels, seed in (("one", ("p_cyl1", "p_man"), 5), ("all", ALL, 6)):
        cfg = SimConfig().replace(**FOUR, adc={"channels": channels})
        record(SimTestBed(cfg, speed_rpm=1500, load_nm=20, cycles=90, seed=seed), d / f"{name}.mcap", progress=False)
        assert main(["process", str(d / f"{name}.mcap"), "-o", str(d / f"{name}_p.mcap"), "-q"]) == 0
    assert main(["train", str(d / "one_p.mcap"), "-o", str(d / "m"), "--epochs", "1", "--hidden", "2",
                 "--prior", "lagged", "--no-baselines", "-q"]) == 0
    return d


def test_predict_writes_the_untrained_cylinders_without_a_band_and_says_so(four, capsys):
    d = four
    assert json.loads((d / "m.json").read_text())["provenance"]["validity"]["cylinders"] == [1]
    capsys.readouterr()
    assert main(["predict", "--model", str(d / "m.json"), str(d / "all_p.mcap"), "-o", str(d / "q.mcap")]) == 0
    cap = capsys.readouterr()
    err, out = " ".join(cap.err.split()), " ".join(cap.out.split())
    assert ("warning: all_p.mcap: cylinders 2, 3, 4 of the recording were not indicated in the recordings the "
            "model was trained on (it learned the pressure of cylinder 1 only): its reconstruction of them is no "
            "trained figure and has no error bar; train on recordings that indicate them") in err
    assert "cylinders 2, 3, 4 not trained, without a band" in out
    assert open_recording(d / "q.mcap").metadata["prediction"]["untrained_cylinders"] == [2, 3, 4]
    truth = {(b.cycle, b.cylinder): b.pmax_bar for b in open_recording(d / "all.mcap").blocks("/truth/cycles")}
    rows: dict[int, list] = {}
    for b in open_recording(d / "q.mcap").blocks("/model/cycles"):
        if (b.cycle, b.cylinder) in truth:
            rows.setdefault(b.cylinder, []).append((abs(b.pmax_bar / truth[b.cycle, b.cylinder] - 1), b.pmax_band_bar,
                                                    b.pmax_bar))
    one = np.array(rows[1])
    assert np.isfinite(one[:, 1]).all() and np.mean(one[:, 0] * one[:, 2] <= one[:, 1]) >= 0.85  # its band holds
    for c in (2, 3, 4):
        other = np.array(rows[c])
        assert np.isnan(other[:, 1]).all()  # no band where the model learned nothing
        assert np.mean(other[:, 0]) > 0.2  # and indeed far off there (the simulator's truth)

    assert main(["evaluate", "--model", str(d / "m.json"), str(d / "all_p.mcap")]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "cylinders 2, 3, 4 of the recording were not indicated in the recordings the model was trained on" in err
    assert "(the tables score them beside the trained ones)" in err

    # the other way round (a model of every cylinder on a recording of one) says nothing
    assert main(["train", str(d / "all_p.mcap"), "-o", str(d / "m4"), "--epochs", "1", "--hidden", "2",
                 "--prior", "lagged", "--no-baselines", "-q"]) == 0
    capsys.readouterr()
    assert main(["predict", "--model", str(d / "m4.json"), str(d / "one_p.mcap"), "-o", str(d / "q1.mcap")]) == 0
    assert "not indicated" not in capsys.readouterr().err


def test_a_damaged_list_of_trained_cylinders_is_named(four, tmp_path, capsys):
    d = four
    doc = json.loads((d / "m.json").read_text())
    doc["provenance"]["validity"]["cylinders"] = ["one"]
    for f in d.glob("m.*"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    (tmp_path / "m.json").write_text(json.dumps(doc))
    assert main(["predict", "--model", str(tmp_path / "m.json"), str(d / "all_p.mcap"), "-o",
                 str(tmp_path / "q.mcap")]) == 2
    assert "cylinders = ['one'], expected the trained cylinders" in capsys.readouterr().err
