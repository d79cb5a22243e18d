"""A model file's values are checked as data at load, a model of another engine warns and
flags its cycles, and `predict` never writes a reconstruction that is no pressure."""

import json
import re
import shutil

import numpy as np
import pytest
from helpers.cli import processed_run

from crankpress.cli import main
from crankpress.model.io import ModelFileError
from crankpress.model.workflow import load_bundle
from crankpress.process.dataset import load_cycles
from crankpress.recording.reader import open_recording

RETRAIN = "retrain the model or restore the file"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A processed 1000 rpm run and a bundle of every estimator kind (RAGD on the lagged prior)."""
    d = processed_run(tmp_path_factory.mktemp("values"), cycles=36, seed=8, output="p.mcap")
    assert main(["train", str(d / "p.mcap"), "-o", str(d / "m"), "--epochs", "3", "--hidden", "4",
                 "--train-cycles", "10", "--val-cycles", "5", "--prior", "lagged", "-q"]) == 0
    return d


def _copy(trained, tmp_path):
    for p in trained.glob("m.*"):
        shutil.copy(p, tmp_path / p.name)
    return tmp_path / "m.json"


def _edit_json(path, edit):
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def test_todays_model_loads_and_records_its_engine_and_wheel(trained):
    b = load_bundle(trained / "m.json")
    validity = b.provenance["validity"]
    assert validity["wheel"] == {"chain": "encoder", "ppr": 360}
    assert validity["engine"]["bore_m"] == 0.079 and validity["engine"]["n_cylinders"] == 3


@pytest.mark.parametrize("key, value, shown", [
    ("target_offset_bar", 1e308, "1e+308"),
    ("target_offset_bar", 1500.0, "1500.0"),
    ("target_scale_bar", float("inf"), "inf"),
    ("input_scale", [1e12, 1.0], "[1000000000000.0, 1.0]"),
])
def test_a_scaling_outside_its_bounds_is_refused(trained, tmp_path, key, value, shown):
    main_json = _copy(trained, tmp_path)
    _edit_json(main_json, lambda d: d["scaling"].__setitem__(key, value))
    with pytest.raises(ModelFileError,
                       match=rf"m\.json: estimator 'RAGD': scaling\.{key} = {re.escape(shown)}; .*{RETRAIN}$"):
        load_bundle(main_json)


@pytest.mark.parametrize("key, value", [("input_delay", 6.5), ("n_inputs", "2"), ("n_hidden", True),
                                        ("output_delay", -1)])
def test_an_architecture_count_that_is_no_integer_is_refused(trained, tmp_path, key, value):
    main_json = _copy(trained, tmp_path)
    _edit_json(main_json, lambda d: d["config"].__setitem__(key, value))
    with pytest.raises(ModelFileError, match=rf"m\.json: estimator 'RAGD': config\.{key} = {re.escape(repr(value))}; "
                                             rf"it must be an integer from \d+ to \d+; {RETRAIN}"):
        load_bundle(main_json)


def test_weights_beyond_any_trained_network_are_refused(trained, tmp_path):
    main_json = _copy(trained, tmp_path)
    with np.load(tmp_path / "m.npz") as z:
        W, V = z["W"] * 1e300, z["V"]
    np.savez(tmp_path / "m.npz", W=W, V=V)
    with pytest.raises(ModelFileError, match=rf"m\.json: estimator 'RAGD': weights W hold \d+ values beyond \+-1e\+06 "
                                             rf"\(largest [\d.]+e\+300\); .*{RETRAIN}"):
        load_bundle(main_json)


def test_unknown_input_names_are_a_named_error_not_a_numpy_one(trained, tmp_path):
    """Today: "need at least one array to stack" from numpy at predict time."""
    main_json = _copy(trained, tmp_path)
    _edit_json(main_json, lambda d: d["config"].__setitem__("input_names", ["speed", "accel"]))
    _edit_json(tmp_path / "m.teacher_forced.json", lambda d: d["config"].__setitem__("input_names", ["speed", "accel"]))
    _edit_json(tmp_path / "m.baselines.json", lambda d: d.__setitem__("inputs", []))
    with pytest.raises(ModelFileError, match=r"m\.json: inputs \[\] do not match the network's config\.input_names "
                                             rf"\['speed', 'accel'\]; .*{RETRAIN}"):
        load_bundle(main_json)


@pytest.mark.parametrize("where, edit, match", [
    ("m.baselines.json", lambda d: d["physical_inverse"].__setitem__("p_hi_bar", 1e308),
     r"estimator 'physical inverse': p_hi_bar = 1e\+308"),
    ("m.baselines.json", lambda d: d["physical_inverse"].__setitem__("input_index", 1.0),
     r"estimator 'physical inverse': input_index = 1\.0; it must be an integer"),
    ("m.baselines.json", lambda d: d["average_cycle_bar"].__setitem__(5, float("nan")),
     r"estimator 'average cycle': mean_cycle_bar = \[720 values\]; every value must be a pressure in bar"),
    ("m.baselines.json", lambda d: d["estimators"]["inverse model"].__setitem__(
        "coef", (np.array(d["estimators"]["inverse model"]["coef"]) * 1e300).tolist()),
     r"estimator 'inverse model': coef hold \d+ values beyond"),
    ("m.baselines.json", lambda d: d["estimators"]["lagged inverse"].__setitem__("lags_deg", []),
     r"estimator 'lagged inverse': lags_deg = \[\]; expected a non-empty list"),
    ("m.json", lambda d: d["prior"].__setitem__("clip", -1.0),
     r"estimator 'RAGD' prior: clip = -1\.0; it must be finite and > 0"),
])
def test_every_estimator_kind_has_its_values_checked(trained, tmp_path, where, edit, match):
    main_json = _copy(trained, tmp_path)
    _edit_json(tmp_path / where, edit)
    with pytest.raises(ModelFileError, match=rf"{re.escape(where)}: {match}.*{RETRAIN}$"):
        load_bundle(main_json)


def test_predict_with_a_damaged_offset_writes_nothing(trained, tmp_path, capsys):
    """Today: Pmax 1e308 bar written, exit 0."""
    main_json = _copy(trained, tmp_path)
    _edit_json(main_json, lambda d: d["scaling"].__setitem__("target_offset_bar", 1e308))
    out = tmp_path / "pred.mcap"
    assert main(["predict", "--model", str(main_json), str(trained / "p.mcap"), "-o", str(out)]) == 2
    assert "scaling.target_offset_bar = 1e+308" in capsys.readouterr().err and not out.exists()


def test_a_reconstruction_that_is_no_pressure_is_refused(trained, tmp_path, capsys):
    """An offset within the file's bounds (900 bar) still puts every cycle above any sensor's range."""
    main_json = _copy(trained, tmp_path)
    _edit_json(main_json, lambda d: d["scaling"].__setitem__("target_offset_bar", 900.0))
    out = tmp_path / "pred.mcap"
    assert main(["predict", "--model", str(main_json), str(trained / "p.mcap"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert re.search(r"its reconstruction of every cycle of .*p\.mcap is no possible pressure \(cycle \d+: "
                     r"reconstruction from 9\d\d\.?\d* to 9\d\d\.?\d* bar, outside the plausible -50\.\.500 bar\)", err)
    assert not out.exists()


def test_implausible_cycles_are_written_as_nan_and_the_others_kept(trained):
    from crankpress.model.predict import PLAUSIBLE_PRESSURE_BAR, implausible_cycles, predicted_blocks
    from crankpress.model.workflow import input_arrays

    b, cs = load_bundle(trained / "m.json"), load_cycles(trained / "p.mcap")
    pred = b.estimators[next(iter(b.estimators))].predict(input_arrays(cs, b.inputs))
    pred[2, 100] = np.inf
    pred[4, 300] = PLAUSIBLE_PRESSURE_BAR[1] + 1.0
    pred[5, 10] = PLAUSIBLE_PRESSURE_BAR[0] + 1.0  # inside: kept
    bad, details = implausible_cycles(pred)
    assert np.flatnonzero(bad).tolist() == [2, 4]
    assert details == ["reconstruction non-finite samples, outside the plausible -50..500 bar",
                       f"reconstruction from {pred[4].min():.4g} to 501 bar, outside the plausible -50..500 bar"]
    blocks = list(predicted_blocks(b, cs, pred=pred))
    merged = [blk for topic, blk in blocks if topic == "/model/merged"]
    metrics = [blk for topic, blk in blocks if topic == "/model/cycles"]
    assert all(np.isnan(merged[i].pressure_bar).all() for i in (2, 4))
    assert np.array_equal(merged[5].pressure_bar, pred[5])
    pmax = np.array([m.pmax_bar for m in metrics]).reshape(len(cs), -1)
    assert np.isnan(pmax[[2, 4]]).all() and np.isfinite(pmax[[0, 1, 3, 5]]).all()


def _engine_file(path, bore_mm):
    path.write_text(f"[engine]\nbore_mm = {bore_mm}\nstroke_mm = 76.5\nconrod_mm = 135.0\ncompression_ratio = 10.0\n"
                    "cylinders = 3\nfiring_tdc_deg = [0.0, 240.0, 480.0]\ntdc_offset_deg = 0.0\n")
    return path


def test_a_model_of_another_engine_warns_and_flags_every_cycle(trained, tmp_path, capsys):
    """Today: no warning, no flag."""
    other = _engine_file(tmp_path / "other.toml", 86.0)
    out = tmp_path / "pred.mcap"
    assert main(["predict", "--model", str(trained / "m.json"), str(trained / "p.mcap"), "-o", str(out),
                 "--engine", str(other)]) == 0
    cap = capsys.readouterr()
    assert "its engine is not the one the model was trained on: bore 86 mm (trained 79 mm)" in cap.err
    n = len(load_cycles(trained / "p.mcap"))
    assert f"reconstructed pressure of {n} cycles ({n} outside the model's validity range)" in cap.out
    rec = open_recording(out)
    flags = [m for m in rec.blocks("/events") if m.kind == "outside_validity"]
    assert len(flags) == n and "bore 86 mm (trained 79 mm)" in flags[0].detail
    assert rec.metadata["prediction"]["outside_validity_cycles"] == n

    assert main(["evaluate", "--model", str(trained / "m.json"), str(trained / "p.mcap"), "--engine", str(other)]) == 0
    cap = capsys.readouterr()
    assert "bore 86 mm (trained 79 mm)" in cap.err
    assert re.search(r"p\.mcap \(1000 rpm, 10 Nm\): (\d+) unseen cycles, \1 of them outside the model's validity "
                     r"range", cap.out)


def test_the_same_engine_described_by_a_file_is_not_flagged(trained, tmp_path, capsys):
    """A description of the training engine rounded to 0.1 mm (within ENGINE_TOLERANCE) is the same engine."""
    same = _engine_file(tmp_path / "same.toml", 79.1)
    out = tmp_path / "pred.mcap"
    assert main(["predict", "--model", str(trained / "m.json"), str(trained / "p.mcap"), "-o", str(out),
                 "--engine", str(same)]) == 0
    assert "not the one the model was trained on" not in capsys.readouterr().err
    assert open_recording(out).metadata["prediction"]["outside_validity_cycles"] == 0


def test_another_encoder_is_named_and_an_older_model_loads_with_a_note(trained, tmp_path, capsys):
    main_json = _copy(trained, tmp_path)
    _edit_json(main_json, lambda d: d["provenance"]["validity"].__setitem__("wheel", {"chain": "encoder", "ppr": 720}))
    assert main(["evaluate", "--model", str(main_json), str(trained / "p.mcap")]) == 0
    assert "its engine is not the one the model was trained on: encoder ppr 360 (trained 720)" in \
        capsys.readouterr().err
    # a model written before the crank signal was recorded: loads, predicts, says what it cannot check
    _edit_json(main_json, lambda d: d["provenance"]["validity"].pop("wheel"))
    out = tmp_path / "pred.mcap"
    assert main(["predict", "--model", str(main_json), str(trained / "p.mcap"), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "note: m.json: the model records no training crank signal (written by an older crankpress)" in err
    assert "warning" not in err and out.exists()


@pytest.mark.parametrize("geometry, metadata, expected", [
    ({"n_cylinders": 4, "firing_tdc_deg": (0.0, 180.0, 360.0, 540.0)}, None, ["4 cylinders (trained 3)"]),
    ({"firing_tdc_deg": (0.0, 480.0, 240.0)}, None,
     ["firing TDCs [0.0, 480.0, 240.0] deg (trained [0.0, 240.0, 480.0] deg)"]),
    ({"compression_ratio": 17.5, "stroke_m": 0.0765 * 1.02}, None,
     ["stroke 78.03 mm (trained 76.5 mm)", "compression ratio 17.5 (trained 10)"]),
    ({}, {"source": {"kind": "tooth_wheel"}, "sensors": {"tooth_wheel": {"crank_wheel": "36-2-1"}}},
     ["crank signal teeth (trained encoder)"]),
    ({}, {"source": {"kind": "encoder"}, "sensors": {"encoder": {"ppr": 720}}}, ["encoder ppr 720 (trained 360)"]),
    ({}, {"source": {"kind": "tooth_wheel"}, "sensors": {"tooth_wheel": {"crank_wheel": "detected"}}},
     ["crank signal teeth (trained encoder)"]),
])
def test_engine_differences_name_what_differs(trained, geometry, metadata, expected):
    from dataclasses import replace

    from crankpress.engine import EngineGeometry
    from crankpress.engine_description import EngineDescription
    from crankpress.model.multi import engine_differences

    validity = load_bundle(trained / "m.json").provenance["validity"]
    cs = load_cycles(trained / "p.mcap")
    if geometry:
        cs = cs.with_engine(EngineDescription(EngineGeometry(**geometry), tdc_offset_deg=0.0), "a test")
    if metadata is not None:
        cs = replace(cs, metadata={**cs.metadata, **metadata})
    assert engine_differences(validity, cs) == expected
    # a 36-2-1 model on a 60-2 recording: the pattern is named
    teeth = {"chain": "teeth", "wheel": "60-2"}
    cs36 = replace(cs, metadata={**cs.metadata, "source": {"kind": "tooth_wheel"},
                                 "sensors": {"tooth_wheel": {"crank_wheel": "36-2-1"}}})
    assert engine_differences({**validity, "wheel": teeth}, cs36)[-1] == "tooth wheel 36-2-1 (trained 60-2)"


def test_a_bundle_without_inputs_takes_them_in_the_networks_order(trained, tmp_path):
    """The first bundles stored no ``inputs``; they are read from the network's input names, in its
    column order (before: in the order of ``INPUTS``, which fed omega as alpha here)."""
    main_json = _copy(trained, tmp_path)
    names = ["omega_rad_s", "alpha_rad_s2"]
    for f in ("m.json", "m.teacher_forced.json"):
        _edit_json(tmp_path / f, lambda d: d["config"].__setitem__("input_names", names))
    _edit_json(tmp_path / "m.baselines.json", lambda d: d.pop("inputs"))
    assert load_bundle(main_json).inputs == ("omega", "alpha")


def test_kinematics_of_another_calibration_are_flagged(trained, tmp_path, capsys):
    """The model trained on calibrated kinematics, the same run processed without --encoder: its
    kinematics carry the encoder's mark errors the model never saw (12-23 % Pmax error on the
    simulator, silently before): every cycle flagged, the reason says what to do. The training's
    own recording is not flagged, and the model records how it was trained."""
    from crankpress.model.multi import crank_frame_difference

    validity = load_bundle(trained / "m.json").provenance["validity"]
    assert validity["crank_frame"] == {"calibrated": True, "index_deg": 0.0}
    assert crank_frame_difference(validity, load_cycles(trained / "p.mcap")) is None
    raw = tmp_path / "p_uncal.mcap"
    assert main(["process", "-q", str(trained / "run.mcap"), "-o", str(raw)]) == 0
    out = tmp_path / "pred.mcap"
    capsys.readouterr()
    assert main(["predict", "-q", "--model", str(trained / "m.json"), str(raw), "-o", str(out)]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert ("its crank kinematics are uncalibrated (processed without --encoder or --tooth-calibration) and the "
            "model's training recordings were calibrated") in err
    assert "process the recording with the training's calibration" in err
    n = len(load_cycles(raw))
    assert open_recording(out).metadata["prediction"]["outside_validity_cycles"] == n


def test_an_uncalibrated_model_is_flagged_on_another_index_angle(trained):
    """Both uncalibrated: the mark errors lie where the index puts them. 0.4 deg (and 359.8 deg, a
    revolution round) is the same place, 30 deg another (17 % Pmax error on the simulator)."""
    from dataclasses import replace

    from crankpress.engine_description import EngineDescription
    from crankpress.model.multi import crank_frame_difference, outside_range

    cs = load_cycles(trained / "p.mcap")
    uncal = replace(cs, metadata={**cs.metadata, "provenance": {**cs.metadata["provenance"],
                                                                 "encoder_calibration": "none (nominal 1 deg marks)"}})
    validity = {**load_bundle(trained / "m.json").provenance["validity"],
                "crank_frame": {"calibrated": False, "index_deg": 0.0}}
    for offset, flagged in ((0.4, False), (359.8, False), (30.0, True)):
        shifted = uncal.with_engine(EngineDescription(cs.engine.geometry, tdc_offset_deg=offset), "a test")
        why = crank_frame_difference(validity, shifted)
        assert (why is not None) == flagged, offset
        flags, _ = outside_range(validity, shifted)
        assert flags.all() == flagged and flags.any() == flagged
    assert why is not None and "its index lies 30 deg after firing TDC (trained 0 deg)" in why
    assert "calibrate the crank signal (`crankpress calibrate`)" in why


def test_a_damaged_crank_frame_is_refused(trained, tmp_path):
    main_json = _copy(trained, tmp_path)
    _edit_json(main_json, lambda d: d["provenance"]["validity"].__setitem__("crank_frame", {"calibrated": "yes"}))
    from crankpress.model.multi import validity_of

    with pytest.raises(ValueError, match=r"crank_frame = \{'calibrated': 'yes'\}, expected an object"):
        validity_of(load_bundle(main_json))


def test_a_missing_weights_file_and_damaged_curves_say_what_to_do(trained, tmp_path):
    """Both are refused naming the file (as before), and now say what to do: the weights copied beside
    the JSON; the curves restored or removed, a model without them predicts."""
    main_json = _copy(trained, tmp_path)
    (tmp_path / "m.npz").unlink()
    with pytest.raises(ModelFileError, match=r"m\.npz: cannot read the model weights \(No such file or directory\); "
                                             r"copy m\.npz beside m\.json, or train the model again$"):
        load_bundle(main_json)
    main_json = _copy(trained, tmp_path)
    curves = tmp_path / "m.curves.json"
    curves.write_text(curves.read_text()[:100])
    with pytest.raises(ModelFileError, match=r"m\.curves\.json: cannot read the training curves \(.*\); restore "
                                             r"m\.curves\.json, train the model again, or remove the file"):
        load_bundle(main_json)
    curves.unlink()
    assert load_bundle(main_json).curves == {}


def test_a_predicted_recording_given_for_a_processed_one_is_named(trained, tmp_path, capsys):
    """predict's output given to evaluate or train: said so, with the processed recording to give (it
    read "provenance.indicated_cylinders [1, 2, 3] does not match the 0 pressure columns")."""
    out = tmp_path / "p_pred.mcap"
    assert main(["predict", "-q", "--model", str(trained / "m.json"), str(trained / "p.mcap"), "-o", str(out)]) == 0
    capsys.readouterr()
    for args in (["evaluate", "--model", str(trained / "m.json"), str(out)],
                 ["train", str(out), "-o", str(tmp_path / "m2"), "--epochs", "2"]):
        assert main(args) != 0
        err = " ".join(capsys.readouterr().err.split())
        assert (f"{out}: a predicted recording (written by `crankpress predict` with the model m.json), not a "
                "processed one; give the processed recording it was predicted from (p.mcap)") in err, err
