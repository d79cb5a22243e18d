"""One way to say each thing: a recording's one duration shown alike by every command, counts in
their plural forms, no output line wider than ``wording.MAX_LINE_CHARS``, the model given as
``--model`` in view, evaluate and predict, and ``import --help`` naming ``--map`` for every format
that takes a mapping."""

from __future__ import annotations

import contextlib
import io
import re

import pytest

from crankpress.cli import build_parser, main
from crankpress.recording.info import read_info
from crankpress.recording.reader import open_recording
from crankpress.wording import MAX_LINE_CHARS, seconds
from tests.helpers.own_data_files import BENCH_CFG, doc_files, short_csv

#: Nouns the commands count; "1 <one of these>" is a plural after a count of one.
PLURALS = ("revolutions", "cycles", "cylinder-cycles", "messages", "blocks", "chunks", "topics", "bytes",
           "records", "attachments", "frames", "teeth", "files", "recordings", "edges", "tooth angles",
           "byte ranges", "intact chunks")
ONE_PLURAL = re.compile(r"(?<![\d.])1 (?:" + "|".join(map(re.escape, PLURALS)) + r")\b")


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A short session, every command's output kept: a four-cylinder simulated bed (BENCH_CFG,
    one pressure channel) at 1700 rpm recorded, inspected, calibrated, processed and inspected
    again; a motored run through tdc; a short bench CSV of the same engine imported, inspected and
    processed."""
    d = tmp_path_factory.mktemp("words")
    (d / "bed.toml").write_text(BENCH_CFG.to_toml())
    short_csv(d / "short.csv")
    (d / "bench.toml").write_text(doc_files()["bench.toml"])
    s = str(d)
    steps = {
        "record": ["record", "--config", f"{s}/bed.toml", "--rpm", "1700", "--load", "20", "--cycles", "14",
                   "-o", f"{s}/run.mcap", "-q"],
        "record coast-down": ["record", "--coast-down", "-o", f"{s}/coast.mcap", "-q"],
        "info": ["info", f"{s}/run.mcap"],
        "calibrate": ["calibrate", f"{s}/coast.mcap", "-o", f"{s}/enc.json"],
        "process": ["process", f"{s}/run.mcap", "--encoder", f"{s}/enc.json", "-o", f"{s}/run_p.mcap", "-q"],
        "info processed": ["info", f"{s}/run_p.mcap"],
        "record motored": ["record", "--config", f"{s}/bed.toml", "--motored", "--rpm", "1100", "--cycles", "12",
                           "-o", f"{s}/motored.mcap", "-q"],
        "tdc": ["tdc", f"{s}/motored.mcap", "--encoder", f"{s}/enc.json"],
        "import": ["import", f"{s}/short.csv", "--map", f"{s}/bench.toml", "-o", f"{s}/short.mcap", "-q"],
        "info import": ["info", f"{s}/short.mcap"],
        "process import": ["process", f"{s}/short.mcap", "--pegging", "polytropic", "-o", f"{s}/short_p.mcap", "-q"],
        "info import processed": ["info", f"{s}/short_p.mcap"],
    }
    ran = {}
    for name, argv in steps.items():
        rc, out, err = _run(argv)
        assert rc == 0, (name, out, err)
        ran[name] = (out, err)
    return d, ran


def _duration_line(text: str, start: str) -> str:
    return next(line for line in text.splitlines() if line.lstrip().startswith(start))


@pytest.mark.slow
def test_one_duration_by_record_process_and_info(session):
    d, ran = session
    raw = read_info(d / "run.mcap").duration_s
    asked = open_recording(d / "run.mcap").metadata["test_point"]["duration_s"]
    assert raw == pytest.approx(asked, abs=2e-3)  # 14 cycles at 1700 rpm, first to last sample or edge
    text = seconds(raw)
    assert _duration_line(ran["record"][0], text + " of data")
    assert _duration_line(ran["process"][0], text + " of data in ")
    assert _duration_line(ran["info"][0], "duration:") == \
        f"duration: {text} (from the first to the last sample or edge)"
    assert _duration_line(ran["info processed"][0], "duration:") == \
        f"duration: {text} (of run.mcap, the raw recording it was processed from)"
    assert read_info(d / "run_p.mcap").duration_s == pytest.approx(raw, abs=1e-12)


@pytest.mark.slow
def test_one_duration_of_an_imported_csv(session):
    d, ran = session
    raw = read_info(d / "short.mcap").duration_s
    assert raw == pytest.approx((round(0.2 * 72e3) - 1) / 72e3, rel=1e-4)  # its rows at 72 kS/s: 0.2 s less one
    text = seconds(raw)
    assert text == "0.200 s"
    assert _duration_line(ran["import"][0], text + " of data")
    assert _duration_line(ran["process import"][0], text + " of data in ")
    assert f"duration: {text} (from the first" in ran["info import"][0]
    assert f"duration: {text} (of short.mcap, the raw" in ran["info import processed"][0]


@pytest.mark.slow
def test_no_line_is_wider_than_the_limit(session):
    _, ran = session
    wide = [(name, line) for name, (out, err) in ran.items() for line in (out + err).splitlines()
            if len(line) > MAX_LINE_CHARS]
    assert not wide, wide


@pytest.mark.slow
def test_a_count_of_one_takes_the_singular(session):
    _, ran = session
    text = "\n".join(out + err for out, err in ran.values())
    assert "1 block\n" in text and "1 message\n" in text  # the setpoint and the encoder truth: one each
    assert not ONE_PLURAL.findall(text), [line for line in text.splitlines() if ONE_PLURAL.search(line)]


@pytest.mark.slow
def test_the_file_size_is_said_against_the_messages_it_holds(session):
    d, ran = session
    line = next(line for line in ran["record"][0].splitlines() if "on disk" in line)
    size = (d / "run.mcap").stat().st_size
    held = float(re.search(r"the ([\d.]+) MB of messages", line).group(1)) * 1e6
    share = float(re.search(r"on disk: (\d+) % of", line).group(1))
    assert f"{size / 1e6:.2f} MB on disk" in line and "compression" not in line
    assert share == pytest.approx(100 * size / held, abs=1.5)


@pytest.mark.parametrize("command", ["evaluate", "predict"])
def test_a_model_given_as_a_recording_is_refused_naming_the_option(command, capsys, tmp_path):
    tail = ["-o", str(tmp_path / "out.mcap")] if command == "predict" else []
    with pytest.raises(SystemExit) as stop:
        main([command, "models/va.json", "recordings/p.mcap", *tail])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "models/va.json is a model: give it as --model models/va.json" in err, err


def test_the_model_is_one_kind_of_option_in_view_evaluate_and_predict():
    parsers = build_parser()._subparsers._group_actions[0].choices
    for command, required in (("view", False), ("evaluate", True), ("predict", True)):
        action = next(a for a in parsers[command]._actions if a.dest == "model")
        assert action.option_strings == ["--model"] and action.required is required, command
        assert action.metavar == "MODEL" and action.expects == "a model .json", command
        positional = [a for a in parsers[command]._actions if not a.option_strings]
        assert len(positional) == 1 and positional[0].dest in ("file", "files"), command


def test_import_help_names_map_for_every_format_that_takes_a_mapping():
    from crankpress.acquire.sources import available_sources

    takers = [c.name for c in available_sources().values() if c.suffixes and any(o.flag == "--map" for o in c.options)]
    assert len(takers) >= 3  # tdms, csv, angle
    parser = build_parser()._subparsers._group_actions[0].choices["import"]
    group = next(g for g in parser._action_groups if any("--map" in a.option_strings for a in g._group_actions))
    action = next(a for a in group._group_actions if "--map" in a.option_strings)
    assert group.title == "options of several formats"
    assert action.help.endswith("; for " + ", ".join(takers))
    text = parser.format_help()
    for name in takers:  # every mapped format's own group points to it
        title = next(g for g in parser._action_groups if g.title and f"({name}):" in g.title)
        assert "--map" in (title.description or ""), name
    assert text.count("--map MAP ") == 1
