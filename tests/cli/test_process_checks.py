"""The checks `crankpress process` makes while processing: clipped pressure, no usable cycle, a
stated TDC offset against the fired cycles."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
from helpers.own_data_files import BENCH_FS, bench_signals, doc_files, write_bench_csv

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.recording import blocks as B
from crankpress.recording.info import RecordingInfo
from crankpress.recording.reader import open_recording

pytestmark = pytest.mark.slow  # end-to-end commands
BENCH_MAP = doc_files()["bench.toml"]


def _metrics(path):
    return [b for b in open_recording(path).blocks("/derived/cycles") if isinstance(b, B.CycleMetrics)]


def _bench(d, *, clip_from_s: float | None = None, offset: str | None = None, cycles: int = 10) -> tuple:
    """Case 4's bench CSV imported (``clip_from_s``: the pressure column cut at 64 % of its highest
    volts from then on; ``offset``: the mapping's tdc_offset_deg); returns (the recording, the clip level V)."""
    t, enc, tdc, p, _ = bench_signals(BENCH_FS, speed_rpm=1300, load_nm=30, cycles=cycles, seed=6, noise_seed=1)
    level = 0.64 * float(p.max())
    if clip_from_s is not None:
        p = np.where(t >= clip_from_s, np.minimum(p, level), p)
    write_bench_csv(d / "bench.csv", t, enc, tdc, p)
    mapping = BENCH_MAP if offset is None else BENCH_MAP.replace("tdc_offset_deg = -0.65", f"tdc_offset_deg = {offset}")
    (d / "bench.toml").write_text(mapping)
    assert main(["import", str(d / "bench.csv"), "--map", str(d / "bench.toml"), "-o", str(d / "b.mcap"), "-q"]) == 0
    return d / "b.mcap", level


def test_clipped_csv_column_flags_and_excludes_its_cycles(tmp_path, capsys):
    """A pressure column clipped at 64 % of its peak over the second half of the file: those cycles
    are flagged SATURATED (with their share), named per cylinder in the summary with the level they
    were clipped at, and left out of the means; the other cycles are untouched."""
    (tmp_path / "good").mkdir()
    good, _ = _bench(tmp_path / "good", cycles=16)
    assert main(["process", str(good), "-o", str(tmp_path / "good_p.mcap"), "-q"]) == 0
    ref = {round(m.time_s, 3): m for m in _metrics(tmp_path / "good_p.mcap")}
    capsys.readouterr()
    rec, _ = _bench(tmp_path, clip_from_s=0.7, cycles=16)
    assert main(["process", str(rec), "-o", str(tmp_path / "p.mcap"), "-q"]) == 0
    out = " ".join(capsys.readouterr().out.split())  # the summary as read, its lines wrapped to 100 characters
    ms = _metrics(tmp_path / "p.mcap")
    clipped = [m for m in ms if m.flags & B.CycleFlag.SATURATED]
    clean = [m for m in ms if not m.flags]
    assert len(clipped) >= 3 and len(clean) >= 3
    assert all(m.time_s > 0.6 for m in clipped) and all(m.saturation_fraction > 0.005 for m in clipped)
    assert all(m.saturation_fraction == 0.0 for m in clean)
    for m in clean:  # the unclipped cycles as without the clipping
        assert m.pmax_bar == pytest.approx(ref[round(m.time_s, 3)].pmax_bar, rel=1e-3)
    hit = re.search(r"warning: (\d+) of (\d+) cycles of cylinder 1 clipped at ([0-9.]+) bar .*: excluded", out)
    assert hit and int(hit.group(1)) == len(clipped)
    # the level, pegged: where the clipped cycles' Pmax now sits, below what it was without the clipping
    assert float(hit.group(3)) == pytest.approx(np.median([m.pmax_bar for m in clipped]), abs=0.5)
    assert all(m.pmax_bar < ref[round(m.time_s, 3)].pmax_bar - 0.3 for m in clipped)
    # the cycles after 0.7 s that stayed below the clip level are not flagged (and not changed)
    assert any(m.time_s > 0.7 for m in clean) and all(m.pmax_bar < float(hit.group(3)) for m in clean if m.time_s > 0.7)
    mean = float(re.search(r"Pmax ([0-9.]+) bar", out).group(1))
    assert mean == pytest.approx(np.mean([m.pmax_bar for m in clean]), abs=0.01)
    assert f"over the {len(clean)} unflagged" in out


def test_adc_at_the_rail_every_cycle_exits_non_zero(tmp_path, capsys):
    """Every pressure channel at the ADC rail in every cycle (a 2 bar/V sensor on the +-10 V, 14-bit
    ADC at 40 N m): every cycle SATURATED, one warning per cylinder, no Pmax printed, exit 1 with the
    reason; the file is kept for its flags."""
    cfg = SimConfig().replace(pressure_sensor={"bar_per_volt": 2.0})
    record(SimTestBed(cfg, speed_rpm=1500, load_nm=40, cycles=8, seed=1), tmp_path / "r.mcap", progress=False)
    assert main(["process", str(tmp_path / "r.mcap"), "-o", str(tmp_path / "p.mcap"), "-q"]) == 1
    shown = capsys.readouterr()
    for c in (1, 2, 3):
        assert re.search(rf"warning: \d+ of \d+ cycles of cylinder {c} clipped at [0-9.]+ bar", shown.out)
    assert not re.search(r"Pmax [0-9.]+ bar", shown.out)
    assert "no usable cycle (every one of the" in shown.err and "kept for its flags" in shown.err
    ms = _metrics(tmp_path / "p.mcap")
    assert ms and all(m.flags & B.CycleFlag.SATURATED and m.saturation_fraction > 0.01 for m in ms)
    assert main(["info", str(tmp_path / "p.mcap")]) == 0
    assert re.search(r"cycles of cylinder 2 clipped at", capsys.readouterr().out)
    # nor are they cycles to train a model on or to score one against
    from crankpress.process.dataset import load_cycles

    with pytest.raises(ValueError) as err:
        load_cycles(tmp_path / "p.mcap")
    # the cycle named, no Python list in the text, and not "expected a processed recording" (it is one)
    assert re.fullmatch(rf"{re.escape(str(tmp_path / 'p.mcap'))}: no complete cycles: (\d+) of \1 dropped, e\.g\. "
                        r"cycle \d+: cylinder \d clipped at the ADC rail or a flat top \(SATURATED\); only complete "
                        r"cycles are trained on, predicted and scored \(`crankpress info` shows what the processing "
                        r"flagged\)", str(err.value)), str(err.value)
    # a raw recording: told to process it, once
    with pytest.raises(ValueError) as err:
        load_cycles(tmp_path / "r.mcap")
    assert str(err.value) == (f"{tmp_path / 'r.mcap'}: no processed cycles (no /derived/merged messages); process "
                              "the recording first (`crankpress process`)")


def test_same_column_as_index_and_marks_is_refused_at_import(tmp_path, capsys):
    """The same column mapped to the index and the degree marks: 360 "revolutions" per turn give
    a crank speed no engine runs at, refused at import (before processing could exclude every
    revolution), naming the speed; no recording is left."""
    _bench(tmp_path)
    mapping = BENCH_MAP.replace('column = "TDC [V]"', 'column = "Encoder A [V]"')
    (tmp_path / "same.toml").write_text(mapping)
    assert main(["import", str(tmp_path / "bench.csv"), "--map", str(tmp_path / "same.toml"),
                 "-o", str(tmp_path / "same.mcap"), "-q"]) == 2
    err = capsys.readouterr().err
    print(err)
    assert "rpm" in err and "bench.csv" in err, err
    assert not list(tmp_path.glob("same.mcap*"))


def test_empty_index_topic_exits_non_zero(tmp_path, capsys):
    """A recording whose index topic holds no edge: no revolution, exit 1, no derived file."""
    from crankpress.recording.recorder import Recorder

    record(SimTestBed(speed_rpm=1000, load_nm=10, cycles=4, seed=2), tmp_path / "r.mcap", progress=False)
    rec = open_recording(tmp_path / "r.mcap")
    with Recorder(tmp_path / "e.mcap", metadata=rec.metadata) as w:
        for topic, _, b in rec.iter_messages([t.topic for t in rec.topics()]):
            if topic == "/raw/encoder/rev":
                b = replace(b, ticks=b.ticks[:0], first_edge=0)
            w.write(b, topic)
    assert main(["process", str(tmp_path / "e.mcap"), "-o", str(tmp_path / "e_p.mcap"), "-q"]) == 1
    assert "no usable cycle" in capsys.readouterr().err
    assert not (tmp_path / "e_p.mcap").exists()


def test_stated_tdc_offset_against_the_fired_cycles(tmp_path, capsys):
    """tdc_offset_deg = 30 in the mapping on a fired recording whose index lies at -0.65 deg: the summary
    names both values and `crankpress tdc --fired`; the right offset, or 2 deg off (inside the
    estimator's error and the 3 deg), gives no warning."""
    for offset, warned in (("30", True), ("-0.65", False), ("2", False)):
        d = tmp_path / offset
        d.mkdir()
        rec, _ = _bench(d, offset=offset)
        assert main(["process", str(rec), "-o", str(d / "p.mcap"), "-q"]) == 0
        out = " ".join(capsys.readouterr().out.split())  # the summary as read, its lines wrapped
        hit = re.search(r"warning: the stated tdc_offset_deg = ([-+0-9.]+) deg disagrees with the fired-cycle "
                        r"estimate ([-+0-9.]+) deg .*`crankpress tdc \S+ --fired`", out)
        assert bool(hit) == warned, out
        if hit:
            assert float(hit.group(1)) == 30.0 and abs(float(hit.group(2)) + 0.65) < 1.0


def test_motored_recording_with_a_wrong_offset_gives_no_fired_warning(tmp_path, capsys):
    """A motored recording processed with an offset 30 deg off: no fired cycles to compare with, so no
    warning (the motored method is `crankpress tdc`)."""
    record(SimTestBed(speed_rpm=1500, mode="motored", cycles=10, seed=4), tmp_path / "m.mcap", progress=False)
    desc = RecordingInfo.from_recording(open_recording(tmp_path / "m.mcap")).engine
    (tmp_path / "e.toml").write_text(replace(desc, tdc_offset_deg=30.0).to_toml())
    assert main(["process", str(tmp_path / "m.mcap"), "--engine", str(tmp_path / "e.toml"),
                 "-o", str(tmp_path / "p.mcap"), "-q"]) in (0, 1)
    assert "disagrees with the fired-cycle estimate" not in capsys.readouterr().out
