"""Every advice the command line gives ("pass --X", "use --X", "`crankpress CMD ... --X`") names an
option that the command printing it (or the command it names) accepts."""

import argparse
import ast
import re
from pathlib import Path

import pytest
from helpers.cli import processed_run

import crankpress
from crankpress.cli import build_parser, main

ROOT = Path(crankpress.__file__).resolve().parents[1]  # the checkout whose crankpress is imported
PACKAGES = ("core", "acquire", "process", "model", "viz")

#: Advice words before an option: "pass --overwrite", "use a smaller --hidden", "run again with --split".
ADVICE = re.compile(r"\b(?:pass|use|give|add|with|state|without|leave out|try|set|needs|takes|choose)\s+"
                    r"(?:it\s+|a smaller\s+|a larger\s+|fewer\s+|more\s+)?(--[a-z][a-z0-9-]*)")
#: A command line in a message: "crankpress tdc FILE --fired -o engine.toml" (up to the end of the
#: line or a ` ) ; , & # or quote).
COMMAND_LINE = re.compile(r"crankpress ([a-z][a-z-]*)([^`);,\"'\n#&]*)")
OPTION = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")

_sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
COMMANDS = dict(_sub.choices)
WRITERS = ("record", "import", "recover", "sim-config", "engine-config", "calibrate", "process", "tdc", "train",
           "predict", "view", "study", "plot", "export")
CHECKED_ENGINE = ("process", "tdc", "train", "evaluate", "predict")
VIEWERS = ("record", "process", "train", "predict", "view", "demo")
#: (file, advised option) -> the commands that can print it ("crankpress": the top-level parser).
PRINTED_BY = {
    ("acquire/angle_import.py", "--map"): ("import",),
    ("acquire/can_import.py", "--crank-wheel"): ("import",),
    ("acquire/can_source.py", "--extended-id"): ("record",),
    ("acquire/can_source.py", "--interface"): ("record",),
    ("acquire/can_source.py", "--tooth-id"): ("record",),
    ("acquire/can_stream.py", "--crank-wheel"): ("import", "record"),
    ("acquire/can_stream.py", "--timer-hz"): ("import", "record"),
    ("acquire/import_map.py", "--allow-outside-paths"): ("import",),
    ("acquire/import_map.py", "--map"): ("import",),
    ("acquire/nidaqmx_source.py", "--daq-config"): ("record",),
    ("acquire/sim/teeth_source.py", "--can"): ("record",),
    ("core/cli/__init__.py", "--debug"): ("crankpress",),
    ("core/cli/batch.py", "--model"): ("batch",),
    ("core/cli/can_results.py", "--process"): ("record",),
    ("core/cli/can_results.py", "--results-can"): ("record",),
    ("core/cli/engine.py", "--engine"): CHECKED_ENGINE,
    ("core/cli/export.py", "--format"): ("export",),
    ("core/cli/export.py", "--prediction"): ("export",),
    ("core/cli/export.py", "--what"): ("export",),
    ("core/cli/model.py", "--default"): ("train",),
    ("core/cli/model.py", "--hidden"): ("train",),
    ("core/cli/model.py", "--schedule"): ("train",),
    ("core/cli/model.py", "--train-cycles"): ("train",),
    ("core/cli/process.py", "--method"): ("calibrate",),
    ("core/cli/record.py", "--config"): ("record",),
    ("core/cli/record.py", "--process"): ("record",),
    ("core/cli/record.py", "--source"): ("record",),
    ("core/cli/recordings.py", "--split"): ("recover",),
    ("core/cli/viewer.py", "--model"): ("view",),
    ("core/cli/viewer.py", "--overwrite"): tuple(c for c in VIEWERS if c != "demo"),  # only where it exists
    ("core/engine_description.py", "--engine"): ("record", *CHECKED_ENGINE),
    ("core/recording/output.py", "--overwrite"): WRITERS,
    ("model/predict.py", "--max-band-pct"): ("predict",),
    ("process/calibration.py", "--encoder"): ("process",),
    ("process/offline.py", "--engine-override"): (*CHECKED_ENGINE, "batch"),
    ("process/offline.py", "--engine"): ("process", "batch"),
    ("process/cycle_table.py", "--prediction"): ("export",),
    ("model/workflow.py", "--holdout-point"): ("train",),
    ("model/workflow.py", "--no-baselines"): ("train",),
    ("model/workflow.py", "--prior"): ("train",),
    ("model/map_check.py", "--holdout-point"): ("train",),
    ("model/multi.py", "--step"): ("process",),  # the grid check's docstring: a recording processed with --step
    ("model/multi.py", "--encoder"): ("process",),  # predict/evaluate: process the recording with it
    ("process/tdc.py", "--adc-clock-ppm"): ("process", "batch"),
    ("process/tdc.py", "--fired"): ("tdc",),
    ("viz/stream.py", "--viewer"): VIEWERS,
}


def _strings(path: Path):
    """(line, text) of every string in ``path``, f-strings with ``{}`` for their fields, adjacent
    literals joined (as Python joins them)."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.JoinedStr):
            yield node.lineno, "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in node.values)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            yield node.lineno, node.value


def _collect():
    advice: dict[tuple[str, str], list[int]] = {}
    lines: list[tuple[str, int, str, str]] = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).as_posix()
            for lineno, text in _strings(path):
                for m in ADVICE.finditer(" ".join(text.split())):
                    advice.setdefault((rel, m.group(1)), []).append(lineno)
                for m in COMMAND_LINE.finditer(text):
                    if m.group(1) in COMMANDS:
                        lines += [(rel, lineno, m.group(1), o) for o in OPTION.findall(m.group(2))]
    return advice, lines


ADVICE_FOUND, COMMAND_LINES = _collect()


def _accepts(command: str, option: str) -> bool:
    parser = build_parser() if command == "crankpress" else COMMANDS[command]
    return option in parser._option_string_actions


def test_every_advice_is_known():
    """A new advice needs its commands in PRINTED_BY (and a stale entry is removed)."""
    assert sorted(set(ADVICE_FOUND) - set(PRINTED_BY)) == [], "add the commands that print it to PRINTED_BY"
    assert sorted(set(PRINTED_BY) - set(ADVICE_FOUND)) == []


@pytest.mark.parametrize(("where", "option"), sorted(PRINTED_BY), ids=[f"{w}:{o}" for w, o in sorted(PRINTED_BY)])
def test_advice_is_an_option_of_the_command_that_prints_it(where, option):
    refusing = [c for c in PRINTED_BY[(where, option)] if not _accepts(c, option)]
    assert refusing == [], f"{where} lines {ADVICE_FOUND.get((where, option))}: {option} is not an option of {refusing}"


def test_command_lines_in_messages_and_examples_parse():
    """Every `crankpress CMD ... --X` written in a message, a help text or an example: CMD takes --X."""
    assert len(COMMAND_LINES) > 40  # the collector finds them (the examples of every --help)
    bad = [f"{where}:{line}: crankpress {cmd} {opt}" for where, line, cmd, opt in COMMAND_LINES
           if not _accepts(cmd, opt)]
    assert bad == []


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return processed_run(tmp_path_factory.mktemp("advice"), cycles=30, seed=6, output="p.mcap")


def _advised(err: str) -> list[str]:
    return [m.group(1) for m in ADVICE.finditer(err)]


@pytest.mark.slow
def test_advice_printed_by_train_works(files, tmp_path, capsys):
    """train --viewer save onto an existing file says "pass --overwrite"; train takes it."""
    rrd = tmp_path / "train.rrd"
    rrd.write_bytes(b"old view")
    argv = ["train", str(files / "p.mcap"), "-o", str(tmp_path / "m"), "--epochs", "1", "--train-cycles", "10",
            "--val-cycles", "10", "--gap", "0", "--no-baselines", "--inputs", "alpha_synth", "-q",
            "--viewer", "save", str(rrd)]
    assert main(argv) == 2
    advised = _advised(capsys.readouterr().err)
    assert advised == ["--overwrite"]
    assert main([*argv, *advised]) == 0
    assert rrd.read_bytes() != b"old view" and (tmp_path / "m.json").is_file()


@pytest.mark.slow
def test_advice_printed_by_calibrate_works(files, tmp_path, capsys):
    """calibrate onto an existing table says "pass --overwrite" (calibrate refused the option before);
    with it the table is replaced."""
    out = tmp_path / "enc.json"
    out.write_text("{}")
    argv = ["calibrate", str(files / "coast.mcap"), "-o", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert _advised(err) == ["--overwrite"], err
    assert main([*argv, *_advised(err)]) == 0
    assert '"mark_deg"' in out.read_text()
