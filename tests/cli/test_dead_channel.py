"""A dead cylinder-pressure channel (a cable unplugged, a charge amplifier in reset: a constant, its last
bit toggling, noise about 0 V, the ADC rail): its cycles flagged PMAX_AT_PEGGING ("no compression seen"),
one warning naming the cylinder, its channel and what to check, and the engine's figures those of the
other cylinders; and no such flag on healthy recordings that compress little or burn nothing."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording
from crankpress.recording.recorder import Recorder

pytestmark = pytest.mark.slow  # end-to-end commands

FOUR = {"engine": {"n_cylinders": 4, "firing_tdc_deg": [0.0, 540.0, 180.0, 360.0], "compression_ratio": 11.5},
        "adc": {"channels": ["p_cyl3", "p_cyl1", "p_cyl4", "p_cyl2"]},  # no p_man: pegged on compression
        "encoder": {"index_angle_deg": 143.7}}


def _metrics(path):
    return [b for b in open_recording(path).blocks("/derived/cycles") if isinstance(b, B.CycleMetrics)]


def _kill(src, dst, channel: str, kind: str) -> None:
    """A copy of ``src`` whose ADC column ``channel`` is dead, as ``kind``."""
    rec = open_recording(src)
    bits = int(rec.metadata["sensors"]["adc"]["bits"])
    rng = np.random.default_rng(3)
    with Recorder(dst, rec.metadata) as out:
        for topic, _, b in rec.iter_messages():
            if isinstance(b, B.AnalogBlock):
                c, col = b.codes.copy(), [ch.name for ch in b.channels].index(channel)
                n = c.shape[0]
                c[:, col] = {"constant": np.full(n, 3), "last bit": 3 + np.arange(n) % 2,
                             "noise": np.round(rng.normal(0.0, 20.0, n)), "rail": np.full(n, 2 ** (bits - 1) - 1),
                             "low rail": np.full(n, -2 ** (bits - 1))}[kind]
                b = dataclasses.replace(b, codes=c)
            out.write(b, topic)


def _process(path, out, capsys) -> str:
    capsys.readouterr()
    assert main(["process", str(path), "-o", str(out), "-q"]) == 0
    return " ".join(capsys.readouterr().out.split())  # the summary as read, its lines wrapped to 100 characters


@pytest.mark.parametrize("engine, dead, kind", [
    ("default", "p_cyl2", "constant"), ("default", "p_cyl2", "noise"), ("four", "p_cyl1", "last bit"),
    ("four", "p_cyl1", "rail"), ("four", "p_cyl1", "low rail")])
def test_dead_channel_is_flagged_named_and_left_out(tmp_path, capsys, engine, dead, kind):
    """Before: Pmax 0.00 bar and net IMEP 0.000 for the dead cylinder with no flag, averaged into the
    engine's Pmax (the four-cylinder's 11.25 bar for 15.0); the ADC's low rail an internal error."""
    cfg = SimConfig() if engine == "default" else SimConfig().replace(**FOUR)
    record(SimTestBed(cfg, speed_rpm=1000, load_nm=10, cycles=10, seed=2), tmp_path / "r.mcap", progress=False)
    _process(tmp_path / "r.mcap", tmp_path / "good.mcap", capsys)
    good = {(m.cycle, m.cylinder): m.flags for m in _metrics(tmp_path / "good.mcap")}
    _kill(tmp_path / "r.mcap", tmp_path / "d.mcap", dead, kind)
    out = _process(tmp_path / "d.mcap", tmp_path / "p.mcap", capsys)
    cyl = int(dead[-1])
    ms = _metrics(tmp_path / "p.mcap")
    mine = [m for m in ms if m.cylinder == cyl]
    others = [m for m in ms if m.cylinder != cyl]
    assert len(mine) >= 6 and all(m.flags & B.CycleFlag.PMAX_AT_PEGGING for m in mine)
    assert all(m.flags == good[m.cycle, m.cylinder] for m in others)  # the other channels as without it
    assert not any(m.flags & B.CycleFlag.PMAX_AT_PEGGING for m in others)
    # one warning, naming the cylinder, its channel and what to check; no "clipped" advice for a stuck channel
    said = re.findall(r"warning: \d+ of \d+ cycles of cylinder \d \(channel p_cyl\d\) show no compression .*?; "
                      r"excluded from the statistics", out)
    assert len(said) == 1 and f"{len(mine)} of {len(mine)} cycles of cylinder {cyl} (channel {dead})" in said[0]
    assert "a dead channel? check its cable and connector, that its charge amplifier is in operate" in said[0]
    assert ("stuck at the ADC rail" in said[0]) == ("rail" in kind)
    assert "clipped" not in out and "PMAX_AT_PEGGING" not in out
    # the engine's Pmax: the other cylinders' unflagged cycles, within 2 % of the simulator's truth of those
    truth = {(t.cycle, t.cylinder): t.pmax_bar for t in open_recording(tmp_path / "d.mcap").blocks("/truth/cycles")
             if isinstance(t, B.TruthCycle)}
    kept = [m for m in others if not m.flags]
    printed = float(re.search(r"Pmax ([0-9.]+) bar \(per cylinder", out).group(1))
    assert printed == pytest.approx(np.mean([m.pmax_bar for m in kept]), abs=0.006)
    assert printed == pytest.approx(np.mean([truth[m.cycle, m.cylinder] for m in kept]), rel=0.02)
    assert f"over the {len(kept)} unflagged cylinder-cycles" in out


@pytest.mark.parametrize("case", ["motored", "cylinder 1 misfiring", "low load", "four, index 143.7 deg, motored",
                                  "four, CR 8.5, 2 N m"])
def test_no_false_alarm_where_the_cylinders_compress(tmp_path, capsys, case):
    """Healthy recordings that compress little or burn nothing: no cycle flagged PMAX_AT_PEGGING, no
    warning of a dead channel."""
    load, rpm, cfg = 10.0, 1000.0, SimConfig()
    if case == "motored":
        cfg = cfg.replace(combustion={"motored": True})
    elif case == "cylinder 1 misfiring":
        cfg = cfg.replace(combustion={"misfire_every": 1, "misfire_probability": 0.3})
    elif case == "low load":
        load, rpm = 1.0, 800.0
    elif case == "four, index 143.7 deg, motored":
        cfg = cfg.replace(**FOUR, combustion={"motored": True})
    else:
        cfg = cfg.replace(**{**FOUR, "engine": {**FOUR["engine"], "compression_ratio": 8.5}})
        load = 2.0
    record(SimTestBed(cfg, speed_rpm=rpm, load_nm=load, cycles=10, seed=4), tmp_path / "r.mcap", progress=False)
    out = _process(tmp_path / "r.mcap", tmp_path / "p.mcap", capsys)
    ms = _metrics(tmp_path / "p.mcap")
    assert len(ms) >= 20 and not any(m.flags & B.CycleFlag.PMAX_AT_PEGGING for m in ms)
    assert "show no compression" not in out and "PMAX_AT_PEGGING" not in out
