"""Calibration tables and model files are checked when loaded: a refusal names the file and
what would be valid, before anything is computed with them."""

import json

import numpy as np
import pytest
from helpers.model_files import load_model, save_model

from crankpress.model.io import ModelFileError
from crankpress.model.narx import NarxConfig, Scaling, init_model
from crankpress.process.calibration import MAX_MARK_ERROR_PITCH, CalibrationError, EncoderCalibration


def _table(tmp_path, marks, name="enc.json"):
    path = tmp_path / name
    doc = json.loads(EncoderCalibration.nominal(360).to_json())
    doc["mark_deg"] = marks
    path.write_text(json.dumps(doc))
    return path


def test_a_good_table_loads(tmp_path):
    marks = np.arange(360) + 0.05 * np.sin(np.arange(360) / 7)
    marks[0] = 0.0
    cal = EncoderCalibration.load(_table(tmp_path, marks.tolist()), ppr=360)
    assert cal.ppr == 360 and np.array_equal(cal.mark_deg, marks)


@pytest.mark.parametrize("case, match", [
    ("100 marks", r"100 marks, but the recording's encoder has 360 per revolution"),
    ("720 marks", r"720 marks, but the recording's encoder has 360 per revolution"),
    ("nan", r"mark_deg holds 1 non-finite values"),
    ("decreasing", r"not increasing within one revolution"),
    ("off by half a degree", r"mark 17 is 0\.5 deg from its nominal 17 deg; a table may differ by at most 0\.25 deg"),
    ("other encoder", r"not increasing within one revolution"),
    ("not numbers", r"mark_deg must be a list of numbers"),
])
def test_a_bad_table_is_refused_with_its_reason(tmp_path, case, match):
    nominal = np.arange(360.0)
    marks = {
        "100 marks": np.arange(100) * 3.6,
        "720 marks": np.arange(720) * 0.5,
        "nan": np.where(nominal == 5, np.nan, nominal),
        "decreasing": np.where(nominal == 9, 7.5, nominal),
        "off by half a degree": np.where(nominal == 17, 17.5, nominal),
        "other encoder": nominal * 7000,
    }.get(case)
    path = _table(tmp_path, marks.tolist() if marks is not None else ["a", "b"])
    with pytest.raises(CalibrationError, match=match) as err:
        EncoderCalibration.load(path, ppr=360)
    assert str(err.value).startswith(f"{path}: ")


def test_tolerance_is_stated_and_applied_at_its_edge(tmp_path):
    pitch = 1.0
    ok = np.arange(360.0)
    ok[3] += MAX_MARK_ERROR_PITCH * pitch * 0.99
    EncoderCalibration.load(_table(tmp_path, ok.tolist(), "ok.json"), ppr=360)
    bad = np.arange(360.0)
    bad[3] += MAX_MARK_ERROR_PITCH * pitch * 1.01
    with pytest.raises(CalibrationError, match="mark 3 is"):
        EncoderCalibration.load(_table(tmp_path, bad.tolist(), "bad.json"), ppr=360)


def _model(tmp_path):
    u = np.stack([np.sin(np.linspace(0, 20, 200)), np.cos(np.linspace(0, 9, 200))], axis=1)
    config = NarxConfig(n_inputs=2, n_hidden=3, input_names=("a", "b"))
    model = init_model(config, Scaling.fit(u, np.cos(np.linspace(0, 20, 200))), seed=0)
    return save_model(tmp_path / "m", model)


def _edit(path, **changes):
    doc = json.loads(path.read_text())
    for key, value in changes.items():
        section, _, field = key.partition("__")
        if field:
            doc[section][field] = value
        else:
            doc[section] = value
    path.write_text(json.dumps(doc))


def test_a_good_model_loads(tmp_path):
    assert load_model(_model(tmp_path)).config.n_inputs == 2


@pytest.mark.parametrize("changes, match", [
    ({"scaling__input_scale": [1.0]}, r"scaling\.input_scale has 1 values, the model has 2 inputs"),
    ({"scaling__input_offset": [0.0, 0.0, 0.0]}, r"scaling\.input_offset has 3 values, the model has 2 inputs"),
    ({"scaling__input_scale": [1.0, 0.0]}, r"input_scale = \[1\.0, 0\.0\]; every value must be finite and > 0"),
    ({"scaling__input_scale": [1.0, -2.0]}, r"every value must be finite and > 0"),
    ({"scaling__target_scale_bar": 0.0}, r"scaling\.target_scale_bar = 0\.0; it must be finite and > 0"),
    ({"scaling__target_offset_bar": float("nan")}, r"target_offset_bar = nan; it must be finite"),
    ({"config__n_hidden": 4}, r"W must have shape"),
    ({"config": [1, 2]}, r"cannot load the model"),
    ({"scaling": None}, r"cannot load the model"),
])
def test_a_bad_model_is_refused_with_its_reason(tmp_path, changes, match):
    path = _model(tmp_path)
    _edit(path, **changes)
    with pytest.raises(ModelFileError, match=match) as err:
        load_model(path)
    assert str(err.value).startswith(str(path)), err.value


def test_nan_weights_are_refused(tmp_path):
    path = _model(tmp_path)
    with np.load(tmp_path / "m.npz") as z:
        W, V = z["W"].copy(), z["V"].copy()
    W[1, 2] = np.nan
    np.savez(tmp_path / "m.npz", W=W, V=V)
    with pytest.raises(ModelFileError, match=r"weights W hold 1 non-finite values \(NaN/inf\); retrain the model"):
        load_model(path)


def test_missing_entry_is_named(tmp_path):
    path = _model(tmp_path)
    doc = json.loads(path.read_text())
    del doc["scaling"]
    path.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match=r"missing entry 'scaling'; not a complete crankpress model file"):
        load_model(path)
