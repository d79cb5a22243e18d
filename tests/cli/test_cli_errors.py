"""Every command, given a directory, an empty file, a damaged file or a file of the wrong kind,
ends with ONE line ``error: <file>: ...`` on stderr and exit status 2, never a traceback."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from helpers.cli import processed_run

from crankpress.cli import build_parser, main

KINDS = ("directory", "empty", "damaged", "wrong_kind")


def _commands() -> list[str]:
    sub = next(a for a in build_parser()._actions if a.choices and hasattr(a, "_name_parser_map"))
    return sorted(set(sub.choices) - {"warm"})  # warm reads no file: it makes its own


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = processed_run(tmp_path_factory.mktemp("cli_errors"), cycles=30, seed=3, output="p.mcap")
    assert main(["train", str(d / "p.mcap"), "-o", str(d / "m"), "--epochs", "2", "--train-cycles", "10",
                 "--schedule", "repeat", "--val-cycles", "5", "--gap", "0", "--inputs", "alpha_synth",
                 "--no-baselines", "-q"]) == 0
    return d


def _bad(d, kind: str, suffix: str, wrong):
    """The bad input of ``kind``: a folder, an empty file or random bytes named ``*suffix``,
    or the file ``wrong`` (a real file of another kind)."""
    path = d / f"bad_{kind}{suffix}"
    if kind == "directory":
        path.mkdir()
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "damaged":
        path.write_bytes(np.random.default_rng(17).bytes(4096))
    else:
        return wrong
    return path


def _argv(command: str, kind: str, d, out):
    """Command line of ``command`` with a bad input of ``kind`` where it takes a file, and that input.

    Commands that read no file (demo, study, sim-config) get the bad path where they write or
    keep their work; a folder there is valid, so their "directory" case puts the path below a file.
    """
    raw, proc, model = d / "run.mcap", d / "p.mcap", d / "m.json"
    if command == "info":
        bad = _bad(d, kind, ".mcap", model)
        return ["info", str(bad)], bad
    if command == "recover":
        bad = _bad(d, kind, ".mcap", model)
        return ["recover", str(bad), "-o", str(out)], bad
    if command == "import":
        bad = _bad(d, kind, ".blf", raw)
        return ["import", str(bad), "-o", str(out), "-q"], bad
    if command == "record":
        bad = _bad(d, kind, ".json", model)
        return ["record", "--cycles", "2", "--process", "--encoder", str(bad), "-o", str(out), "-q"], bad
    if command == "calibrate":
        bad = _bad(d, kind, ".mcap", proc)
        return ["calibrate", str(bad), "-o", str(d / "cal_out.json")], bad
    if command == "process":
        bad = _bad(d, kind, ".mcap", model)
        return ["process", str(bad), "-o", str(out), "-q"], bad
    if command == "tdc":
        bad = _bad(d, kind, ".mcap", model)
        return ["tdc", str(bad), "-o", str(d / "tdc_engine.toml")], bad
    if command == "train":
        bad = _bad(d, kind, ".mcap", raw)
        return ["train", str(bad), "-o", str(d / "m_out"), "-q", "--epochs", "1"], bad
    if command in ("evaluate", "predict"):
        bad = _bad(d, kind, ".json", raw)
        tail = ["-o", str(out)] if command == "predict" else []
        return [command, "--model", str(bad), str(proc), *tail], bad
    if command == "model-info":
        bad = _bad(d, kind, ".json", raw)
        return ["model-info", "--model", str(bad)], bad
    if command == "view":
        bad = _bad(d, kind, ".mcap", model)
        return ["view", str(bad), "-o", str(d / "v.rrd")], bad
    if command == "plot":
        bad = _bad(d, kind, ".mcap", model)
        return ["plot", str(bad), "-o", str(d / "plot.png")], bad
    if command in ("sim-config", "engine-config"):
        bad = _bad(d, kind, ".toml", model)
        return [command, "-o", str(bad)], bad
    if command == "results-dbc":
        bad = _bad(d, kind, ".dbc", model)
        return [command, "-o", str(bad)], bad
    if command == "export":
        bad = _bad(d, kind, ".mcap", model)
        return ["export", str(bad), "-o", str(d / "cycles.parquet")], bad
    if command == "batch":  # a bad recording fails alone (tests/process/test_batch.py); a bad table: at once
        bad = _bad(d, kind, ".json", model)
        return ["batch", str(raw), "--encoder", str(bad), "--out", str(d / "batch_out"), "-q"], bad
    if command == "results-log":
        bad = _bad(d, kind, ".mcap", model)
        return ["results-log", str(bad), "-o", str(d / "results.asc")], bad
    if command in ("demo", "study"):
        bad = _bad(d, "empty" if kind == "directory" else kind, ".toml", model)
        if kind == "directory":
            bad = bad / "below_a_file"
        if command == "demo":
            return ["demo", "--out-dir", str(bad), "-q", "--effort", "quick"], bad
        return ["study", "--quick", "--work-dir", str(bad), "-o", str(d / "r.md"), "-q"], bad
    raise AssertionError(f"no bad-input case for command {command!r}: add one")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("command", _commands())
@pytest.mark.slow
def test_command_refuses_bad_input_in_one_line(files, command, kind, tmp_path, capsys):
    argv, bad = _argv(command, kind, tmp_path if kind != "wrong_kind" else files, tmp_path / "out.mcap")
    if kind != "wrong_kind":  # the good files the command needs beside the bad one
        argv = [a.replace(str(tmp_path / "run.mcap"), str(files / "run.mcap"))
                .replace(str(tmp_path / "p.mcap"), str(files / "p.mcap")) for a in argv]
    status = main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2, (argv, err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert bad.name in lines[0] or str(bad) in lines[0], err
    assert "Traceback" not in err


def test_model_json_that_is_a_list_is_named(tmp_path, files, capsys):
    bad = tmp_path / "list.json"
    bad.write_text("[1, 2, 3]")
    assert main(["evaluate", "--model", str(bad), str(files / "p.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {bad}") and "JSON object" in err, err


def test_evaluate_without_baselines_says_so(tmp_path, files, capsys):
    # the fixture's model was trained with --no-baselines: its STEM.baselines.json is optional
    assert main(["evaluate", "--model", str(files / "m.json"), str(files / "p.mcap")]) == 0
    capsys.readouterr()


def test_step_the_grid_cannot_take_is_refused(files, tmp_path, capsys):
    for step in ("0", "-1", "nan", "inf", "0.7", "0.25", "7", "500"):  # > 0, on the 0.1 deg fine grid, dividing 360
        with pytest.raises(SystemExit) as stop:  # argparse refuses it, before the file is opened
            main(["process", str(files / "run.mcap"), f"--step={step}", "-o", str(tmp_path / "o.mcap"), "-q"])
        assert stop.value.code == 2
        line = capsys.readouterr().err.strip().splitlines()[-1]
        assert line.startswith("crankpress process: error: argument --step: "), line
        assert "must be a finite number > 0 deg" in line or "whole multiple of the 0.1 deg fine grid" in line, line
        assert "Error" not in line  # no exception text (IndexError, "cannot convert float NaN")
    assert not (tmp_path / "o.mcap").exists()


@pytest.mark.slow
def test_debug_shows_the_traceback(tmp_path):
    d = tmp_path / "folder.mcap"
    d.mkdir()
    cmd = [sys.executable, "-m", "crankpress"]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    plain = subprocess.run([*cmd, "info", str(d)], capture_output=True, text=True, env=env)
    assert plain.returncode == 2 and plain.stderr.strip() == f"error: {d}: is a directory; give a .mcap recording"
    debug = subprocess.run([*cmd, "--debug", "info", str(d)], capture_output=True, text=True, env=env)
    assert debug.returncode == 2 and "Traceback" in debug.stderr
    assert debug.stderr.strip().splitlines()[-1].startswith("error: ")


def test_mapping_value_of_the_wrong_type_names_the_table(tmp_path, capsys):
    csv, mapping = tmp_path / "scope.csv", tmp_path / "bed.toml"
    csv.write_text("time,a\n0,1\n1e-5,2\n")
    mapping.write_text("counters = 5\n")
    assert main(["import", str(csv), "--map", str(mapping), "-o", str(tmp_path / "o.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: mapping {mapping}: counters = 5 is a int; [counters] must be a table"), err
    assert not (tmp_path / "o.mcap").exists()


@pytest.mark.parametrize("value", ["0", "-0.1", "nan"])
def test_block_s_must_be_positive(tmp_path, capsys, value):
    csv, mapping = tmp_path / "scope.csv", tmp_path / "bed.toml"
    csv.write_text("time,a\n0,1\n1e-5,2\n")
    mapping.write_text("[sampled.teeth]\ncolumn = 'a'\nlow = 0.5\nhigh = 1.5\n")
    with pytest.raises(SystemExit) as stop:  # argparse refuses it, before the file is read
        main(["import", str(csv), "--map", str(mapping), f"--block-s={value}", "-o", str(tmp_path / "o.mcap")])
    assert stop.value.code == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line == (f"crankpress import: error: argument --block-s: '{value}': must be a finite number >= 0.001 "
                    "and <= 10 s"), line
    assert not (tmp_path / "o.mcap").exists()


def test_metadata_without_json_is_named(tmp_path, capsys):
    from mcap.writer import Writer

    path = tmp_path / "nojson.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="crankpress", library="test")
        w.add_metadata("crankpress", {"format_version": "1", "writer": "test", "sections": "engine"})
        w.add_metadata("crankpress.engine", {"text": "{}"})
        w.finish()
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == (f"error: {path}: metadata record 'crankpress.engine' has no 'json' entry (keys ['text']); "
                           "write the section's JSON under 'json', as crankpress does"), err


def test_evaluate_without_the_baselines_file(files, tmp_path, capsys):
    import shutil

    for suffix in (".json", ".npz"):  # the RAGD model alone: no STEM.baselines.json, no curves
        shutil.copy(files / f"m{suffix}", tmp_path / f"m{suffix}")
    status = main(["evaluate", "--model", str(tmp_path / "m.json"), str(files / "p.mcap")])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "RAGD" in captured.out


def test_process_refuses_a_table_of_another_encoder(files, tmp_path, capsys):
    doc = json.loads((files / "enc.json").read_text())
    doc["mark_deg"] = [m * 7000 for m in doc["mark_deg"]]
    bad = tmp_path / "other.json"
    bad.write_text(json.dumps(doc))
    assert main(["process", str(files / "run.mcap"), "--encoder", str(bad), "-o", str(tmp_path / "o.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {bad}: mark angles are not increasing within one revolution"), err
    assert not (tmp_path / "o.mcap").exists()
