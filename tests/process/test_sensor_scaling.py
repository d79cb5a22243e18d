"""``[sensors.<channel>] unit_per_volt`` of an engine description (a sensor's sensitivity from its
calibration sheet, docs/engine.md: "the sensor's scaling") was read, validated and then used by no stage:
an engine file correcting a cylinder channel's gain changed nothing and said nothing. ``process`` (and
``tdc``) now scale the channel as stated, say so, and store it (simulator truth: a recording whose
pressure channel states the wrong gain)."""

from __future__ import annotations

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.offline import process_file
from crankpress.recording import blocks as B
from crankpress.recording.info import RecordingInfo
from crankpress.recording.reader import open_recording


def _pmax_errors_pct(raw, derived, cylinder) -> np.ndarray:
    truth = {(b.cycle, b.cylinder): b for _, _, b in open_recording(raw).iter_messages(["/truth/cycles"])
             if isinstance(b, B.TruthCycle)}
    got = [b for _, _, b in open_recording(derived).iter_messages(["/derived/cycles"]) if b.cylinder == cylinder]
    return np.array([100 * (b.pmax_bar / truth[(b.cycle, b.cylinder)].pmax_bar - 1) for b in got
                     if (b.cycle, b.cylinder) in truth and b.flags == 0])


def test_an_engine_description_scales_its_channels(tmp_path):
    # the engine file states cylinder 2's charge amplifier at 1.2 times the recording's gain: the figures follow it
    cfg = SimConfig()
    raw = tmp_path / "raw.mcap"
    record(SimTestBed(cfg, speed_rpm=1500.0, load_nm=15.0, cycles=30, seed=6), raw, progress=False)
    stated = next(c for c in open_recording(raw).metadata["sensors"]["adc"]["channels"] if c["name"] == "p_cyl2")
    true_upv = stated["unit_per_volt"]
    wrong = tmp_path / "wrong.toml"
    wrong.write_text(f"[engine]\ntdc_offset_deg = {cfg.encoder.index_angle_deg:g}\n"
                     f"[sensors.p_cyl2]\nunit = \"bar\"\nunit_per_volt = {1.2 * true_upv:g}\n")
    plain = process_file(raw, tmp_path / "plain.mcap")
    said: list[str] = []
    scaled = process_file(raw, tmp_path / "scaled.mcap", engine=wrong, say=said.append)
    assert any("channel p_cyl2 scaled as --engine" in line for line in said), said
    before = _pmax_errors_pct(raw, plain.path, 2)
    after = _pmax_errors_pct(raw, scaled.path, 2)
    assert abs(before.mean()) < 0.5  # as recorded: right
    assert after.mean() == pytest.approx(20.0, abs=2.0)  # the engine file's gain is applied (20 % more)
    assert abs(_pmax_errors_pct(raw, scaled.path, 1).mean()) < 0.5  # the other channels as recorded
    info = RecordingInfo.from_recording(open_recording(scaled.path))
    assert info.provenance["channel_scaling"] == {"p_cyl2": {"unit_per_volt": pytest.approx(1.2 * true_upv)}}
    chan = next(c for c in info.metadata["sensors"]["adc"]["channels"] if c["name"] == "p_cyl2")
    assert chan["unit_per_volt"] == pytest.approx(1.2 * true_upv)


def test_an_import_keeps_the_engine_descriptions_sensor_scaling(tmp_path, capsys):
    """A TDMS export whose cylinder 1 states 10 bar/V for the sensor's 15, imported with ``--engine`` whose
    ``[sensors.p_cyl1]`` states 15: the recording keeps the scaling with its engine, and ``process`` without
    ``--engine`` applies it (before, the import kept the geometry but dropped [sensors]: Pmax read 2/3)."""
    import sys
    from pathlib import Path

    from crankpress.cli import main

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "helpers"))
    from tdms import MAP, _write_tdms

    raw = tmp_path / "raw.mcap"
    record(SimTestBed(SimConfig(), speed_rpm=1200.0, load_nm=15.0, cycles=20, seed=4), raw, progress=False)

    def wrong_gain(j, ch, props):
        return dict(props, unit_per_volt=10.0) if ch.name == "p_cyl1" else props

    daq = _write_tdms(tmp_path / "daq.tdms", open_recording(raw), channel_props=wrong_gain)
    (tmp_path / "map.toml").write_text(MAP)
    engine = tmp_path / "e.toml"
    engine.write_text(f"[engine]\ntdc_offset_deg = {SimConfig().encoder.index_angle_deg:g}\n"
                      "[sensors.p_cyl1]\nunit = \"bar\"\nunit_per_volt = 15.0\n")
    imported = tmp_path / "imp.mcap"
    assert main(["import", str(daq), "--map", str(tmp_path / "map.toml"), "--engine", str(engine), "-o",
                 str(imported), "-q"]) == 0
    assert RecordingInfo.from_recording(open_recording(imported)).engine.sensors == {
        "p_cyl1": {"unit": "bar", "unit_per_volt": 15.0}}
    capsys.readouterr()
    assert main(["process", str(imported), "-o", str(tmp_path / "p.mcap"), "-q"]) == 0
    assert "channel p_cyl1 scaled as the recording's engine states (unit_per_volt 15" in capsys.readouterr().out
    errors = _pmax_errors_pct(raw, tmp_path / "p.mcap", 1)
    assert len(errors) > 15 and abs(errors.mean()) < 0.5  # the sensor's scaling: right (2/3 of it: -33 %)


@pytest.mark.parametrize(("table", "message"), [
    ('[sensors.p_cyl9]\nunit_per_volt = 20.0\n', "which the recording does not have"),
    ('[sensors.p_cyl1]\nunit = "psi"\nunit_per_volt = 20.0\n', "state unit_per_volt in bar per volt"),
])
def test_a_scaling_the_recording_cannot_take_is_refused(tmp_path, table, message):
    raw = tmp_path / "raw.mcap"
    record(SimTestBed(SimConfig(), cycles=6, seed=1), raw, progress=False)
    engine = tmp_path / "e.toml"
    engine.write_text("[engine]\ntdc_offset_deg = 0.0\n" + table)
    with pytest.raises(ValueError, match=message):
        process_file(raw, tmp_path / "out.mcap", engine=engine)
    assert not (tmp_path / "out.mcap").exists()
