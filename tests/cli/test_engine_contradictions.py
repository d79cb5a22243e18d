"""An ``--engine`` description that contradicts the recording's own engine (cylinders, firing
order, encoder ppr) is refused, naming both values, unless ``--engine-override``."""

import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import build_parser, main

GEOMETRY = "bore_mm = 79.0\nstroke_mm = 76.5\nconrod_mm = 135.0\ncompression_ratio = 10.0\ntdc_offset_deg = 0.0\n"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three-cylinder (firing order 1-2-3, 360 ppr) and four-cylinder (1-3-4-2) simulated runs."""
    d = tmp_path_factory.mktemp("contradictions")
    record(SimTestBed(speed_rpm=1300.0, load_nm=12.0, cycles=4, seed=5), d / "three.mcap", progress=False)
    four = SimConfig().replace(engine={"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)})
    record(SimTestBed(four, speed_rpm=1500.0, load_nm=12.0, cycles=4, seed=5), d / "four.mcap", progress=False)
    return d


def _engine(d, name, text):
    (d / name).write_text("[engine]\n" + GEOMETRY + text)
    return str(d / name)


def _process(d, rec, engine, capsys, *extra):
    rc = main(["process", str(d / rec), "-o", str(d / "p.mcap"), "--overwrite", "-q", "--engine", engine, *extra])
    return rc, capsys.readouterr()


@pytest.mark.parametrize("rec, text, words", [
    ("three.mcap", "cylinders = 4\n", "cylinders = 4, the recording's engine has 3"),
    ("three.mcap", "cylinders = 3\nfiring_order = [1, 3, 2]\n",
     "firing order 1-3-2 (firing TDCs 0, 480, 240 deg), the recording's engine has firing order 1-2-3"),
    ("four.mcap", "cylinders = 4\nfiring_order = [1, 2, 4, 3]\n",
     "firing order 1-2-4-3 (firing TDCs 0, 180, 540, 360 deg), the recording's engine has firing order 1-3-4-2"),
    ("four.mcap", "cylinders = 3\n", "cylinders = 3, the recording's engine has 4"),
    ("three.mcap", "[encoder]\nppr = 720\n", "[encoder] ppr = 720, the recording's encoder has 360 marks"),
])
def test_a_contradicting_description_is_refused_unless_overridden(runs, capsys, rec, text, words):
    engine = _engine(runs, "e.toml", text)
    rc, out = _process(runs, rec, engine, capsys)
    assert rc == 2 and f"--engine {engine} contradicts the engine of {runs / rec}: {words}" in out.err, out.err
    assert "--engine-override" in out.err and not (runs / "p.mcap").exists()
    rc, out = _process(runs, rec, engine, capsys, "--engine-override")
    assert rc in (0, 1), out.err  # processed as the user said (whether any cycle survives is not asked here)
    (runs / "p.mcap").unlink(missing_ok=True)


def test_a_description_that_agrees_is_used(runs, capsys):
    engine = _engine(runs, "ok.toml", "cylinders = 4\nfiring_order = [1, 3, 4, 2]\n[encoder]\nppr = 360\n")
    rc, out = _process(runs, "four.mcap", engine, capsys)
    assert rc == 0, out.err
    assert "4 cylinders" in out.out


def test_tdc_refuses_a_contradicting_description(runs, capsys):
    engine = _engine(runs, "e4.toml", "cylinders = 4\n")
    rc = main(["tdc", str(runs / "three.mcap"), "--engine", engine])
    assert rc == 2 and "cylinders = 4, the recording's engine has 3" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["process", "tdc", "train", "evaluate", "predict"])
def test_every_command_that_checks_engine_takes_the_override(command):
    actions = {a.dest: a for a in build_parser()._subparsers._group_actions[0].choices[command]._actions}
    assert "engine" in actions and actions["engine_override"].default is False


def test_a_wheel_that_contradicts_the_recorded_teeth_is_refused(runs, capsys):
    teeth = runs / "teeth.mcap"
    assert main(["record", "--source", "sim-teeth", "--crank-wheel", "60-2", "--rpm", "1500", "--cycles", "4",
                 "-o", str(teeth), "-q"]) == 0
    capsys.readouterr()
    engine = _engine(runs, "w.toml", "[encoder]\nteeth = 36\nmissing = 1\n")
    rc, out = _process(runs, "teeth.mcap", engine, capsys)
    assert rc == 2 and "[encoder] teeth = 36, missing = 1, the recording's wheel is 60-2 (60 positions, 2 missing)" \
        in out.err, out.err
    rc, out = _process(runs, "teeth.mcap", _engine(runs, "w2.toml", "[encoder]\nteeth = 60\nmissing = 2\n"), capsys)
    assert rc == 0, out.err
    rc, out = _process(runs, "teeth.mcap", _engine(runs, "w3.toml", "[encoder]\nppr = 360\n"), capsys)
    assert rc == 0, out.err  # a ppr describes no sensor of a tooth-wheel recording: not compared
