"""`crankpress train / evaluate / predict` on a small processed simulated recording."""

import json

import numpy as np
import pytest
from helpers.cli import processed_run

from crankpress.cli import main
from crankpress.model.estimator import EstimatorKind, label_of
from crankpress.model.workflow import evaluate, load_bundle, predictions
from crankpress.process.dataset import load_cycles
from crankpress.recording.reader import open_recording


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    d = processed_run(tmp_path_factory.mktemp("model"), cycles=40, seed=6, output="p.mcap")
    assert main(["train", str(d / "p.mcap"), "-o", str(d / "m"), "--epochs", "15", "--train-cycles", "10",
                 "--schedule", "repeat", "--val-cycles", "10", "--gap", "0",
                 "--inputs", "alpha_synth", "-q"]) == 0
    return d


@pytest.mark.slow
def test_model_files_are_plain_data(trained):
    doc = json.loads((trained / "m.json").read_text())
    assert doc["provenance"]["recording"] == "p.mcap"
    assert len(doc["provenance"]["train_cycles"]) == 10 and len(doc["provenance"]["val_cycles"]) == 10
    with np.load(trained / "m.npz", allow_pickle=False) as z:
        assert set(z.files) == {"W", "V"}
    curves = json.loads((trained / "m.curves.json").read_text())
    assert len(curves["RAGD"]["val_rmse_bar"]) == 15 and 1 <= curves["ragd_best_epoch"] <= 15
    assert (trained / "m.baselines.json").exists() and (trained / "m.teacher_forced.npz").exists()


def test_evaluate_scores_only_unseen_cycles(trained, capsys):
    assert main(["evaluate", "--model", str(trained / "m.json"), str(trained / "p.mcap")]) == 0
    out = capsys.readouterr().out
    cs = load_cycles(trained / "p.mcap")
    assert f"{len(cs) - 20} unseen cycles" in out
    for method in ("RAGD", "teacher forced", "physical inverse", "average cycle", "inverse model"):
        assert method in out
    assert "net IMEP err" in out and "MFB50 err" in out and "abs %" in out and "abs deg" in out
    summaries, _ = evaluate(load_bundle(trained / "m.json"), cs)
    assert summaries[EstimatorKind.AVERAGE_CYCLE]["pmax_err_pct"]["mean_abs"] > 2  # it carries no cycle information


def test_predict_writes_reconstruction(trained):
    out = trained / "pred.mcap"
    assert main(["predict", "--model", str(trained / "m.json"), str(trained / "p.mcap"), "-o", str(out)]) == 0
    rec = open_recording(out)
    pred = rec.blocks("/model/merged")
    meas = rec.blocks("/derived/merged")
    cs = load_cycles(trained / "p.mcap")
    assert len(pred) == len(meas) == len(cs)
    assert np.array_equal(meas[0].pressure_bar, cs.merged_bar[0])
    cycles = rec.blocks("/model/cycles")
    bundle = load_bundle(trained / "m.json")  # predict writes its default model and names it
    assert len(cycles) == 3 * len(cs) and cycles[0].source == label_of(bundle.default)
    assert rec.metadata["prediction"]["method"] == label_of(bundle.default)
    # the reconstruction's net IMEP and MFB50, those `evaluate` scores
    imep = np.array([c.imep_net_bar for c in cycles]).reshape(len(cs), 3)
    mfb50 = np.array([c.mfb50_deg for c in cycles]).reshape(len(cs), 3)
    errors = evaluate(bundle, cs)[1][bundle.default]
    assert np.all(np.isfinite(imep)) and np.array_equal(imep, errors.imep_pred_bar)
    assert np.array_equal(mfb50, errors.mfb50_pred_deg, equal_nan=True)
    assert abs(pred[0].time_s - cs.time_s[0]) < 1e-12
    assert rec.metadata["prediction"]["model"] == "m.json"


def test_predict_method_writes_the_named_estimator(trained, capsys):
    bundle, cs = load_bundle(trained / "m.json"), load_cycles(trained / "p.mcap")
    want = predictions(bundle, cs)
    for spelling, key in (("ragd_alone", EstimatorKind.RAGD_ALONE), ("lagged", EstimatorKind.LAGGED_INVERSE),
                          ("ragd", EstimatorKind.RAGD)):
        out = trained / f"pred_{spelling}.mcap"
        assert main(["predict", "--model", str(trained / "m.json"), str(trained / "p.mcap"), "-o", str(out),
                     "--method", spelling, "-q"]) == 0
        assert f"by {key.label}" in capsys.readouterr().out
        rec = open_recording(out)
        written = np.array([b.pressure_bar for b in rec.blocks("/model/merged")])
        assert np.array_equal(written, want[key]), spelling
        assert {c.source for c in rec.blocks("/model/cycles")} == {key.label}
        assert rec.metadata["prediction"]["method"] == key.label
    # one the model does not have: exit 2 naming those it has, nothing written
    rec_file = str(trained / "p.mcap")
    for argv in (["predict", rec_file, "-o", str(trained / "none.mcap")], ["evaluate", rec_file],
                 ["view", rec_file, "-o", str(trained / "v.rrd")]):
        assert main([*argv, "--model", str(trained / "m.json"), "--method", "narx"]) == 2
        err = " ".join(capsys.readouterr().err.split())
        assert "--method narx: the model" in err
        assert "has no such estimator; it has ragd, ragd_alone, teacher_forced" in err
    assert not (trained / "none.mcap").exists() and not (trained / "v.rrd").exists()
    assert main(["view", rec_file, "--model", str(trained / "m.json"), "--method", "ragd_alone", "-o",
                 str(trained / "v.rrd"), "-q"]) == 0 and (trained / "v.rrd").stat().st_size > 0
    assert main(["evaluate", "--model", str(trained / "m.json"), rec_file, "--method", "lagged"]) == 0
    assert "the method asked for (--method lagged) lagged inverse" in " ".join(capsys.readouterr().out.split()) \
        or bundle.default is EstimatorKind.LAGGED_INVERSE


@pytest.mark.slow
def test_train_default_forces_the_model_or_refuses_one_not_trained(trained, capsys):
    opts = ["--epochs", "2", "--train-cycles", "10", "--val-cycles", "10", "--gap", "0", "--inputs", "alpha_synth",
            "-q"]
    assert main(["train", str(trained / "p.mcap"), "-o", str(trained / "forced"), *opts, "--default",
                 "average_cycle"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "default model (predict writes it): average cycle" in out and "chosen by --default" in out
    b = load_bundle(trained / "forced.json")
    assert b.default is EstimatorKind.AVERAGE_CYCLE and b.provenance["default"]["rule"] == "forced"
    # refused before training: the network alone is trained only by --prior auto
    assert main(["train", str(trained / "p.mcap"), "-o", str(trained / "refused"), *opts, "--prior", "lagged",
                 "--default", "ragd_alone"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "--default ragd_alone: this training has no such estimator; it has ragd, teacher_forced" in err
    assert err.endswith("name one of them, or give --prior auto (it trains RAGD alone beside RAGD on its prior)")
    assert not (trained / "refused.json").exists()
    # a baseline asked for with --no-baselines: the option that trains it
    assert main(["train", str(trained / "p.mcap"), "-o", str(trained / "refused"), *opts, "--no-baselines",
                 "--default", "physical_inverse"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert err.endswith("name one of them, or leave out --no-baselines (it trains the baselines)")
    assert not (trained / "refused.json").exists()


def test_train_refuses_existing_model(trained, capsys):
    assert main(["train", str(trained / "p.mcap"), "-o", str(trained / "m"), "--epochs", "1",
                 "--train-cycles", "10", "-q"]) == 2
    assert "exists" in capsys.readouterr().err
