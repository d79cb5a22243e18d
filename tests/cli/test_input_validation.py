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


# ---- options checked up front -------------------------------------------------------------

def _refused(capsys, argv, option, fragment):
    """``argv`` stops in argparse (exit 2) with one line naming ``option`` and saying ``fragment``."""
    from crankpress.cli import main

    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"argument {option}: " in err and fragment in err, err
    return err


@pytest.mark.parametrize("argv, option, fragment", [
    (["record", "--sample-rate", "0"], "--sample-rate", "must be a finite number > 0 S/s"),
    (["record", "--sample-rate=-5e4"], "--sample-rate", "> 0 S/s"),
    (["record", "--sample-rate", "nan"], "--sample-rate", "> 0 S/s"),
    (["record", "--sample-rate", "inf"], "--sample-rate", "> 0 S/s"),
    (["record", "--rpm", "nan"], "--rpm", "must be a finite number > 0 rpm"),
    (["record", "--rpm", "inf"], "--rpm", "> 0 rpm"),
    (["record", "--load", "nan"], "--load", "must be a finite number N m"),
    (["record", "--cycles", "0"], "--cycles", "must be a whole number >= 1"),
    (["record", "--seed", "-1"], "--seed", "must be a whole number >= 0"),
    (["record", "--rpm", "1_000"], "--rpm", "'1_000': must be a finite number"),
    (["record", "--source", "can", "--duration", "0"], "--duration", "> 0 s"),
    (["record", "--source", "can", "--idle-timeout", "-1"], "--idle-timeout", "> 0 s"),
    (["record", "--source", "can", "--bitrate", "0"], "--bitrate", ">= 1 bit/s"),
    (["record", "--source", "sim-teeth", "--first-tooth-deg", "nan"], "--first-tooth-deg", "finite number deg"),
    (["import", "x.blf", "-o", "x.mcap", "--timer-hz", "nan"], "--timer-hz", "> 0 Hz"),
    (["import", "x.csv", "-o", "x.mcap", "--block-s", "0"], "--block-s", ">= 0.001 and <= 10 s"),
    (["import", "x.csv", "-o", "x.mcap", "--rpm", "nan"], "--rpm", "> 0"),
    (["import", "x.csv", "-o", "x.mcap", "--load", "inf"], "--load", "finite number"),
    (["train", "p.mcap", "-o", "m", "--gap", "-1"], "--gap", "must be a whole number >= 0"),
    (["train", "p.mcap", "-o", "m", "--val-cycles", "0"], "--val-cycles", "must be a whole number >= 1"),
    (["train", "p.mcap", "-o", "m", "--train-cycles", "0"], "--train-cycles", ">= 1"),
    (["train", "p.mcap", "-o", "m", "--block-cycles", "0"], "--block-cycles", ">= 1"),
    (["train", "p.mcap", "-o", "m", "--hidden", "0"], "--hidden", ">= 1"),
    (["train", "p.mcap", "-o", "m", "--output-delay", "0"], "--output-delay", ">= 1"),
    (["train", "p.mcap", "-o", "m", "--input-delay", "-1"], "--input-delay", ">= 0"),
    (["train", "p.mcap", "-o", "m", "--epochs", "0"], "--epochs", ">= 1"),
    (["train", "p.mcap", "-o", "m", "--mu", "nan"], "--mu", "> 0"),
    (["study", "--jobs", "0"], "--jobs", ">= 1"),
    (["study", "--seeds", "0,-2"], "--seeds", ">= 0"),
    (["study", "--cycles", "0"], "--cycles", ">= 1"),
    (["demo", "--points", "1000/nan"], "--points", "a finite load"),
    (["demo", "--points", "0/10"], "--points", "a speed > 0 rpm"),
    (["demo", "--seed", "-3"], "--seed", ">= 0"),
    (["process", "r.mcap", "--step", "inf"], "--step", "finite number > 0 deg"),
    (["process", "r.mcap", "--step", "nan"], "--step", "finite number > 0 deg"),
    (["process", "r.mcap", "--step", "0.15"], "--step", "whole multiple of the 0.1 deg fine grid that divides 360"),
    (["process", "r.mcap", "--step", "20"], "--step", "at most 10 deg"),
    (["tdc", "r.mcap", "--step", "0.7"], "--step", "divides 180, at most 1 deg"),
    (["tdc", "r.mcap", "--tolerance", "0"], "--tolerance", "> 0"),
    (["tdc", "r.mcap", "--min-cycles", "0"], "--min-cycles", ">= 1"),
    (["calibrate", "c.mcap", "-o", "e.json", "--min-speed", "2"], "--min-speed", "> 0 and <= 1"),
    (["calibrate", "c.mcap", "-o", "e.json", "--min-speed", "0"], "--min-speed", "> 0 and <= 1"),
    (["view", "r.mcap", "--adc-stride", "0"], "--adc-stride", ">= 1"),
])
def test_an_option_outside_its_range_is_refused_before_any_work(capsys, tmp_path, monkeypatch, argv, option,
                                                                fragment):
    monkeypatch.chdir(tmp_path)
    _refused(capsys, argv, option, fragment)
    assert list(tmp_path.iterdir()) == []  # nothing written, nothing started


def test_good_values_at_the_edges_of_the_ranges_are_taken():
    from crankpress.cli import build_parser

    p = build_parser()
    a = p.parse_args(["train", "p.mcap", "-o", "m", "--gap", "0", "--val-cycles", "1", "--input-delay", "0"])
    assert (a.gap, a.val_cycles, a.input_delay) == (0, 1, 0)
    a = p.parse_args(["calibrate", "c.mcap", "-o", "e.json", "--min-speed", "1"])
    assert a.min_speed == 1.0
    a = p.parse_args(["process", "r.mcap", "--step", "0.5"])
    assert a.step == 0.5
    a = p.parse_args(["record", "--sample-rate", "2e5", "--rpm", "650.5", "--load", "-12", "--seed", "4294967295"])
    assert (a.sample_rate, a.rpm, a.load, a.seed) == (2e5, 650.5, -12.0, 2**32 - 1)
    a = p.parse_args(["demo", "--points", "1200/-5", "800/0"])
    assert a.points == [(1200.0, -5.0), (800.0, 0.0)]


def test_every_numeric_option_of_every_command_refuses_nan(capsys):
    """Walks ``crankpress --help``: every option that takes a number refuses "nan" in argparse."""
    import argparse
    from pathlib import Path

    from crankpress.cli import build_parser, main

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    takes_names = {"--inputs", "--engines", "--wheel", "--crank-wheel", "--bus-channel", "--interface", "--channel",
                   "--tooth-id", "--status-id"}  # names and CAN ids, not numbers
    checked = []
    for name, command in sub.choices.items():
        for action in command._actions:
            if not action.option_strings or action.type in (None, str, Path) or action.choices:
                continue
            flag = action.option_strings[-1]
            if flag in takes_names:
                continue
            with pytest.raises(SystemExit):
                main([name, flag, "nan"])
            err = capsys.readouterr().err
            assert f"argument {flag}: " in err, (name, flag, err)
            checked.append(f"{name} {flag}")
    assert len(checked) == 56, checked  # a new numeric option joins the list (batch --jobs the last)


def test_record_refuses_coast_down_with_motored(tmp_path, capsys):
    from crankpress.cli import main

    out = tmp_path / "x.mcap"
    assert main(["record", "--coast-down", "--motored", "--cycles", "2", "-o", str(out), "-q"]) == 2
    assert "--coast-down and --motored exclude each other" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_record_refuses_an_encoder_table_without_process(tmp_path, capsys):
    from crankpress.cli import main

    enc = tmp_path / "enc.json"
    enc.write_text(EncoderCalibration.nominal(360).to_json())
    assert main(["record", "--cycles", "2", "--encoder", str(enc), "-o", str(tmp_path / "x.mcap"), "-q"]) == 2
    assert "the calibration is used by the live processing only; add --process" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["enc.json"]


def test_train_refuses_sizes_beyond_the_machine_before_reading(tmp_path, capsys):
    from crankpress.cli import main

    p = tmp_path / "p.mcap"
    p.write_bytes(b"not read: the sizes are refused first")
    assert main(["train", str(p), "-o", str(tmp_path / "m"), "--hidden", "100000", "-q"]) == 2
    err = capsys.readouterr().err
    assert "--hidden 100000" in err and "the training would take about" in err and "more than 24 h" in err
    hours = float(err.split("about ")[1].split(" h")[0])
    assert 20 < hours < 2000  # 1000 epochs x 10 cycles x 720 samples x 7 x 21 x 100001 terms at 5e8 per s: 59 h
    assert main(["train", str(p), "-o", str(tmp_path / "m"), "--hidden", "10000000", "-q"]) == 2
    assert "GiB" in capsys.readouterr().err


def test_the_default_training_sizes_are_cheap():
    from crankpress.cli import build_parser
    from crankpress.cli.model import training_cost

    seconds, nbytes = training_cost(build_parser().parse_args(["train", "p.mcap", "-o", "m"]))
    assert 10 < seconds < 600 and nbytes < 1e6  # 2.6e10 terms: about a minute


@pytest.fixture(scope="module")
def tooth_runs(tmp_path_factory):
    """A fired and a motored (fuel cut-off) run of the simulated 60-2 wheel, and an encoder table."""
    from crankpress.cli import main

    d = tmp_path_factory.mktemp("teeth")
    assert main(["record", "--source", "sim-teeth", "--rpm", "1800", "--load", "15", "--cycles", "24",
                 "-o", str(d / "fired.mcap"), "-q"]) == 0
    assert main(["record", "--source", "sim-teeth", "--motored", "--rpm", "2000", "--cycles", "24",
                 "-o", str(d / "motored.mcap"), "-q"]) == 0
    (d / "enc.json").write_text(EncoderCalibration.nominal(360).to_json())
    return d


def test_overrun_calibration_is_refused_on_a_fired_recording_and_taken_on_a_fuel_cut_off(tooth_runs, capsys):
    from crankpress.cli import main
    from crankpress.recording.reader import open_recording

    d = tooth_runs
    assert open_recording(d / "motored.mcap").metadata["test_point"]["mode"] == "motored"  # --rpm keeps the mode
    assert main(["calibrate", str(d / "fired.mcap"), "-o", str(d / "f.json"), "--method", "overrun"]) == 2
    err = capsys.readouterr().err
    assert "--method overrun: " in err and "is a fired test point (test_point.mode = 'test_point')" in err
    assert not (d / "f.json").exists()
    assert main(["calibrate", str(d / "motored.mcap"), "-o", str(d / "m.json"), "--method", "overrun"]) == 0
    assert "tooth angles from" in capsys.readouterr().out and (d / "m.json").exists()


def test_overrun_is_refused_on_an_encoder_recording(tmp_path, capsys):
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.cli import main

    record(SimTestBed(speed_rpm=1200, load_nm=5, cycles=3, seed=2), tmp_path / "r.mcap", progress=False)
    assert main(["calibrate", str(tmp_path / "r.mcap"), "-o", str(tmp_path / "e.json"), "--method", "overrun"]) == 2
    assert "is an encoder recording" in capsys.readouterr().err and not (tmp_path / "e.json").exists()


@pytest.mark.parametrize("command", ["process", "tdc"])
def test_an_encoder_table_on_a_tooth_recording_is_refused_naming_the_tooth_calibration(tooth_runs, capsys, command):
    from crankpress.cli import main

    d = tooth_runs
    out = d / f"{command}_out"
    argv = [command, str(d / "fired.mcap"), "--encoder", str(d / "enc.json"), "-o", str(out), "-q"]
    if command == "tdc":
        argv.remove("-q")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"--encoder {d / 'enc.json'}: {d / 'fired.mcap'} is a tooth-wheel recording" in err
    assert "pass --tooth-calibration instead" in err and not out.exists()


def test_a_tooth_calibration_on_an_encoder_recording_is_refused(tooth_runs, tmp_path, capsys):
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.cli import main

    teeth = tmp_path / "teeth.json"
    assert main(["calibrate", str(tooth_runs / "motored.mcap"), "-o", str(teeth), "--method", "overrun"]) == 0
    record(SimTestBed(speed_rpm=1400, load_nm=8, cycles=3, seed=5), tmp_path / "r.mcap", progress=False)
    capsys.readouterr()
    out = tmp_path / "r_p.mcap"
    assert main(["process", str(tmp_path / "r.mcap"), "--tooth-calibration", str(teeth), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert f"--tooth-calibration {teeth}: " in err and "is an encoder recording" in err and "pass --encoder" in err
    assert not out.exists()
