"""-o has one shape: optional on every command that writes a file from an input, the default
beside the input (crankpress.recording.output.default_output), refused when it exists unless
--overwrite, and every writing command takes --overwrite."""

import argparse
import shutil

import can
import pytest
from helpers.can_logs import ecu
from helpers.cli import processed_run

from crankpress.cli import build_parser, main
from crankpress.recording.output import OutputKind, check_output, default_output

TRAIN = ["--epochs", "1", "--train-cycles", "10", "--val-cycles", "10", "--gap", "0", "--no-baselines",
         "--inputs", "alpha_synth", "-q"]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """coast.mcap, run.mcap, enc.json, p.mcap (processed), m.json (a model), log.blf."""
    d = processed_run(tmp_path_factory.mktemp("defaults"), cycles=30, seed=5, output="p.mcap")
    assert main(["train", str(d / "p.mcap"), "-o", str(d / "m"), *TRAIN]) == 0
    w = can.BLFWriter(str(d / "log.blf"))
    for m in ecu(False).frames():
        w.on_message_received(m)
    w.stop()
    return d


# command -> (its arguments with {d} for a fresh folder holding copies of the inputs, the default output)
DEFAULTS = {
    "import": (["import", "{d}/log.blf", "-q"], "log.mcap"),
    "calibrate": (["calibrate", "{d}/coast.mcap"], "coast_encoder.json"),
    "process": (["process", "{d}/run.mcap", "--encoder", "{d}/enc.json", "-q"], "run_processed.mcap"),
    "recover": (["recover", "{d}/run.mcap"], "run_recovered.mcap"),
    "train": (["train", "{d}/p.mcap", *TRAIN], "p_model.json"),
    "predict": (["predict", "--model", "{d}/m.json", "{d}/p.mcap"], "p_pred.mcap"),
    "plot": (["plot", "{d}/enc.json"], "enc_calibration.png"),
    "export": (["export", "{d}/p.mcap"], "p_cycles.parquet"),
}


def _fresh(made, tmp_path):
    for name in ("coast.mcap", "run.mcap", "enc.json", "p.mcap", "log.blf"):
        shutil.copy(made / name, tmp_path / name)
    for model_file in made.glob("m*.json"):
        shutil.copy(model_file, tmp_path / model_file.name)
    for model_file in made.glob("m*.npz"):
        shutil.copy(model_file, tmp_path / model_file.name)
    return tmp_path


@pytest.mark.slow
@pytest.mark.parametrize("command", list(DEFAULTS))
def test_default_output_written_named_refused_and_replaced(made, tmp_path, capsys, command):
    d = _fresh(made, tmp_path)
    argv, default = DEFAULTS[command]
    argv = [a.format(d=d) for a in argv]
    capsys.readouterr()
    assert main(argv) == 0
    out = capsys.readouterr().out
    target = d / default
    assert target.is_file() and target.stat().st_size > 0
    assert str(target) in out, out  # it says the name it chose
    target.write_bytes(b"somebody's file")
    assert main(argv) == 2
    err = capsys.readouterr().err
    stem = target.with_suffix("") if command == "train" else target  # a model: any file of its bundle
    assert f"{stem}" in err and "exists" in err and "--overwrite" in err, err
    assert target.read_bytes() == b"somebody's file"
    assert main([*argv, "--overwrite"]) == 0
    assert target.read_bytes() != b"somebody's file" and target.stat().st_size > 100
    assert not [p.name for p in d.iterdir() if p.name.endswith(".partial")]


@pytest.mark.parametrize("command", ["sim-config", "engine-config"])
def test_configs_take_overwrite_and_name_what_they_write(tmp_path, capsys, command):
    out = tmp_path / "bed.toml"
    out.write_text("# mine\n")
    assert main([command, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    kind = {"sim-config": OutputKind.SIM_CONFIG, "engine-config": OutputKind.ENGINE}[command]
    assert f"never overwrites {kind.words}" in err and "a recording" not in err, err
    assert out.read_text() == "# mine\n"
    assert main([command, "-o", str(out), "--overwrite"]) == 0
    assert out.read_text() != "# mine\n" and f"wrote {out}" in capsys.readouterr().out
    assert main([command]) == 0  # no -o: printed, no file written
    assert "[" in capsys.readouterr().out and sorted(p.name for p in tmp_path.iterdir()) == ["bed.toml"]


@pytest.mark.slow
def test_calibrate_takes_overwrite_and_names_a_calibration_table(made, tmp_path, capsys):
    out = tmp_path / "encoder.json"
    out.write_text("{}")
    assert main(["calibrate", str(made / "coast.mcap"), "-o", str(out)]) == 2
    assert "never overwrites a calibration table" in capsys.readouterr().err
    assert main(["calibrate", str(made / "coast.mcap"), "-o", str(out), "--overwrite"]) == 0
    assert '"mark_deg"' in out.read_text()
    # an input is never replaced, with --overwrite neither
    before = (made / "coast.mcap").read_bytes()
    assert main(["calibrate", str(made / "coast.mcap"), "-o", str(made / "coast.mcap"), "--overwrite"]) == 2
    assert "is the input" in capsys.readouterr().err and (made / "coast.mcap").read_bytes() == before


def test_study_refuses_an_existing_report_before_any_work(tmp_path, capsys):
    report = tmp_path / "r.md"
    report.write_text("my notes\n")
    work = tmp_path / "work"
    assert main(["study", "--quick", "-q", "-o", str(report), "--work-dir", str(work)]) == 2
    err = capsys.readouterr().err
    assert "never overwrites a study report" in err and "--overwrite" in err, err
    assert report.read_text() == "my notes\n" and not work.exists()


def test_every_writing_command_takes_overwrite_and_an_optional_o():
    """Each command that writes a file accepts --overwrite; -o is optional everywhere."""
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    writers = [n for n, p in sub.choices.items() if "-o" in p._option_string_actions]
    assert set(writers) >= {"record", "import", "recover", "sim-config", "engine-config", "calibrate", "process",
                            "tdc", "train", "predict", "view", "study", "plot", "export"}
    for name in writers:
        parser = sub.choices[name]
        assert "--overwrite" in parser._option_string_actions, name
        assert not parser._option_string_actions["-o"].required, name
        assert "default" in parser._option_string_actions["-o"].help, name  # its --help says what without -o


def test_default_names():
    assert default_output("a/x.tdms", OutputKind.RECORDING) == default_output("a/x.csv", OutputKind.RECORDING)
    assert default_output("a/x.tdms", OutputKind.RECORDING).as_posix() == "a/x.mcap"
    assert default_output("a/x_processed.mcap", OutputKind.RECORDING, "_pred").as_posix() == "a/x_processed_pred.mcap"
    # the file a killed recorder left is named as the recording it was to become
    assert default_output("a/x.mcap.0123abcd.partial", OutputKind.RECORDING, "_recovered").as_posix() \
        == "a/x_recovered.mcap"
    assert default_output("a/x.partial", OutputKind.RECORDING, "_recovered").as_posix() == "a/x_recovered.mcap"


def test_kinds_name_what_is_written(tmp_path):
    out = tmp_path / "m.json"
    out.write_text("{}")
    for kind in OutputKind:
        with pytest.raises(FileExistsError, match=f"never overwrites {kind.words} "):
            check_output(out, what=kind)


@pytest.mark.slow
def test_tooth_wheel_defaults(tmp_path, capsys):
    """A tooth-wheel chain (another engine: the ECU's 60-2 wheel at 1500 rpm): a tooth coast-down
    calibrates to STEM_teeth.json, a CAN log imports to STEM.mcap and processes to
    STEM_processed.mcap, each beside its input, without -o."""
    from helpers.teeth import tooth_blocks, tooth_times, wheel_pattern_deg

    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.process.tooth_calibration import ToothCalibration
    from crankpress.recording.recorder import Recorder

    blocks = tooth_blocks(*tooth_times(list(SimTestBed(mode="coast_down", seed=0).blocks()), wheel_pattern_deg()))
    with Recorder(tmp_path / "wheel.mcap", {"test_point": {"mode": "coast_down"}}) as rec:
        for b in blocks:
            rec.write(b)
    assert main(["calibrate", str(tmp_path / "wheel.mcap")]) == 0
    assert f"wrote {tmp_path / 'wheel_teeth.json'}" in capsys.readouterr().out
    assert ToothCalibration.load(tmp_path / "wheel_teeth.json").teeth > 0
    w = can.BLFWriter(str(tmp_path / "vehicle.blf"))
    for m in ecu(False).frames():
        w.on_message_received(m)
    w.stop()
    assert main(["import", str(tmp_path / "vehicle.blf"), "-q"]) == 0
    assert f"-> {tmp_path / 'vehicle.mcap'}" in " ".join(capsys.readouterr().out.split())  # a long line wraps
    assert main(["process", str(tmp_path / "vehicle.mcap"), "-q"]) == 0
    assert str(tmp_path / "vehicle_processed.mcap") in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["vehicle.blf", "vehicle.mcap", "vehicle_processed.mcap",
                                                          "wheel.mcap", "wheel_teeth.json"]


def test_train_into_an_existing_folder_writes_the_default_stem_inside_it(made, tmp_path, capsys):
    """`train -o models` with models/ a folder: models/p_model.json ... (it wrote models.json ... beside
    the folder, and `-o models/` then refused "models.baselines.json exists")."""
    d = _fresh(made, tmp_path)
    (d / "models").mkdir()
    assert main(["train", str(d / "p.mcap"), "-o", str(d / "models") + "/", *TRAIN]) == 0
    assert (d / "models" / "p_model.json").is_file() and (d / "models" / "p_model.npz").is_file()
    assert not list(d.glob("models.*"))
    assert f"training the model {d / 'models' / 'p_model'} on" in " ".join(capsys.readouterr().out.split())  # wraps
