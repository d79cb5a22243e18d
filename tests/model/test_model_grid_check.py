"""A model works on the angle grid it was trained on (its networks' delays and its baselines' columns are
samples of it): `predict`, `evaluate` and `view --model` refuse, for every method, a recording whose cycles
are on another grid, naming both and what to do. Before, the lagged inverse refused with "the inverse model
was fitted on ..." while RAGD alone (`--method ragd_alone`) wrote a reconstruction of a 3 deg recording from
a 1 deg model, tens of percent off, with a band; and a tooth wheel's 6 deg pitch was advised `--step 1`,
which does not change it."""

from __future__ import annotations

import json
import shutil

import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main

pytestmark = pytest.mark.slow

#: A 1.4 l four-cylinder, not the simulator's default.
CFG = SimConfig().replace(engine={"bore_m": 0.076, "stroke_m": 0.077, "conrod_m": 0.130, "compression_ratio": 10.5,
                                  "n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)},
                          adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")})


@pytest.fixture(scope="module")
def grids(tmp_path_factory):
    """One recording processed on 1 deg (trained on: RAGD on the lagged prior and RAGD alone, 1 epoch) and
    on 3 deg, and the engine's 60-2 tooth-wheel recording; 60 cycles each."""
    d = tmp_path_factory.mktemp("grids")
    record(SimTestBed(CFG, speed_rpm=1500, load_nm=15, cycles=60, seed=3), d / "r.mcap", progress=False)
    (d / "bed.toml").write_text(CFG.to_toml())
    assert main(["record", "--source", "sim-teeth", "--config", str(d / "bed.toml"), "--rpm", "1500", "--load", "15",
                 "--cycles", "60", "--seed", "4", "-o", str(d / "t.mcap"), "-q"]) == 0
    for src, out, extra in (("r", "p1", []), ("r", "p3", ["--step", "3"]), ("t", "pt", [])):
        assert main(["process", str(d / f"{src}.mcap"), "-o", str(d / f"{out}.mcap"), "-q", *extra]) == 0
    assert main(["train", str(d / "p1.mcap"), "-o", str(d / "m"), "--epochs", "1", "--hidden", "2",
                 "--no-baselines", "-q"]) == 0
    return d


@pytest.mark.parametrize("method", [None, "ragd_alone"])
def test_another_step_is_refused_by_every_method_naming_both_grids(grids, capsys, method):
    d = grids
    pick = [] if method is None else ["--method", method]
    assert json.loads((d / "m.json").read_text())["provenance"]["validity"]["step_deg"] == 1.0
    for argv in (["predict", *pick, "--model", str(d / "m.json"), str(d / "p3.mcap"), "-o", str(d / "q3.mcap")],
                 ["evaluate", *pick, "--model", str(d / "m.json"), str(d / "p3.mcap")]):
        capsys.readouterr()
        assert main(argv) == 2
        err = " ".join(capsys.readouterr().err.split())
        assert "m.json" in err and "p3.mcap: the model works on cycles of 720 samples (1 deg); this recording's have " \
            "240 (3 deg), another angle grid step: process the recording with the model's step (`crankpress " \
            "process --step 1`) or train a model on recordings of this step" in err
    assert not (d / "q3.mcap").exists()


def test_a_tooth_wheel_pitch_is_refused_with_the_advice_that_fits(grids, capsys):
    d = grids
    capsys.readouterr()
    assert main(["predict", "--method", "ragd_alone", "--model", str(d / "m.json"), str(d / "pt.mcap"),
                 "-o", str(d / "qt.mcap")]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "this recording's have 120 (6 deg), its tooth wheel's pitch (a crank signal other than the model's, " \
        "whatever --step it is processed with): train a model on recordings of this crank wheel" in err
    assert "--step 1" not in err
    # a model trained on the wheel predicts it
    assert main(["train", str(d / "pt.mcap"), "-o", str(d / "mt"), "--epochs", "1", "--hidden", "2",
                 "--no-baselines", "-q"]) == 0
    assert main(["predict", "--model", str(d / "mt.json"), str(d / "pt.mcap"), "-o", str(d / "qt.mcap")]) == 0


def test_a_model_written_before_the_step_was_recorded_is_checked_by_its_prior(grids, tmp_path, capsys):
    d = grids
    for f in d.glob("m.*"):
        shutil.copy(f, tmp_path / f.name)
    doc = json.loads((tmp_path / "m.json").read_text())
    del doc["provenance"]["validity"]["step_deg"]
    (tmp_path / "m.json").write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["predict", "--method", "ragd_alone", "--model", str(tmp_path / "m.json"), str(d / "p3.mcap"),
                 "-o", str(tmp_path / "q.mcap")]) == 2
    assert "this recording's have 240 (3 deg)" in " ".join(capsys.readouterr().err.split())
    assert main(["predict", "--model", str(tmp_path / "m.json"), str(d / "p1.mcap"),
                 "-o", str(tmp_path / "q.mcap")]) == 0
