"""The walk of docs/tutorial.md on an engine other than the default (docs/engine.md, docs/simulator.md):
a simulator configuration edited to four cylinders says when its ADC records no pressure of a
cylinder, and the `crankpress tdc` line that `process` advises after estimating the TDC offset runs
as printed (same calibration and description, into a copy of the description)."""

from __future__ import annotations

import re
import shlex
import warnings

import pytest

from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.acquire.sources import SourceWarning
from crankpress.cli import main
from crankpress.process.offline import tdc_command

FOUR = SimConfig().replace(engine={"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)})


def test_four_cylinders_without_p_cyl4_warns(tmp_path):
    path = tmp_path / "bed4.toml"
    path.write_text(FOUR.to_toml(), encoding="utf-8")
    with pytest.warns(SourceWarning,
                      match=r'\[adc\] channels record no pressure of cylinder 4 of 4 .*add "p_cyl4" to them'):
        SimTestBed.from_options(config=path, cycles=2)
    full = FOUR.replace(adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")})
    path.write_text(full.to_toml(), encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("error", SourceWarning)
        SimTestBed.from_options(config=path, cycles=2)
        path.write_text(FOUR.replace(adc={"channels": ("p_cyl1", "p_man")}).to_toml(), encoding="utf-8")
        SimTestBed.from_options(config=path, cycles=2)  # one indicated cylinder: a choice, not an oversight


def test_tdc_command_keeps_inputs_and_never_writes_over_them():
    assert tdc_command("r/i4.mcap", fired=True, engine_path="e/engine.toml",
                       calibration_option=("--encoder", "r/encoder.json")) == (
        "crankpress tdc r/i4.mcap --fired --encoder r/encoder.json --engine e/engine.toml -o e/engine_tdc.toml")
    assert tdc_command("x.mcap", fired=False) == "crankpress tdc x.mcap -o engine.toml"
    assert "--engine-override" in tdc_command("x.mcap", fired=True, engine_path="e.toml", engine_override=True)


@pytest.mark.slow
def test_process_advice_runs_as_printed(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bed4.toml").write_text(
        FOUR.replace(adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")}).to_toml(), encoding="utf-8")
    assert main(["engine-config", "-o", "engine.toml"]) == 0
    text = (tmp_path / "engine.toml").read_text(encoding="utf-8")
    text = text.replace("cylinders = 3", "cylinders = 4").replace(
        "firing_tdc_deg = [0.0, 240.0, 480.0]", "firing_order = [1, 3, 4, 2]").replace(
        "cylinder_tdc_offset_deg = [0.0, 0.0, 0.0]", "cylinder_tdc_offset_deg = [0.0, 0.0, 0.0, 0.0]")
    (tmp_path / "engine.toml").write_text(text, encoding="utf-8")
    assert main(["record", "--config", "bed4.toml", "--coast-down", "-q", "-o", "cd.mcap"]) == 0
    assert main(["calibrate", "cd.mcap", "-o", "enc.json"]) == 0
    assert main(["record", "--config", "bed4.toml", "--cycles", "40", "-q", "-o", "i4.mcap"]) == 0
    capsys.readouterr()
    assert main(["process", "i4.mcap", "--encoder", "enc.json", "--engine", "engine.toml", "-q", "-o", "p.mcap"]) == 0
    out = " ".join((capsys.readouterr().out).split())
    advised = re.search(r"`(crankpress tdc [^`]*)`", out)
    assert advised, out
    argv = shlex.split(advised.group(1))[1:]
    assert argv == ["tdc", "i4.mcap", "--fired", "--encoder", "enc.json", "--engine", "engine.toml",
                    "-o", "engine_tdc.toml"]
    assert main(argv) == 0
    assert "tdc_offset_deg = " in (tmp_path / "engine_tdc.toml").read_text(encoding="utf-8")
