"""The engine description through the real command line: engine-config, an [engine] table in
an import mapping, --engine overriding it, provenance, the no-description warning and the
test point, on a TDMS export of a non-default engine whose index lies 1.3 deg after TDC."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

nptdms = pytest.importorskip("nptdms")

from helpers.tdms import MAP, _write_tdms  # noqa: E402

from crankpress.acquire.capture import record  # noqa: E402
from crankpress.acquire.sim.config import SimConfig  # noqa: E402
from crankpress.acquire.sim.testbed import SimTestBed  # noqa: E402
from crankpress.engine_description import EngineDescription, load_engine  # noqa: E402
from crankpress.process.calibration import EncoderCalibration  # noqa: E402
from crankpress.recording import blocks as B  # noqa: E402
from crankpress.recording.reader import open_recording  # noqa: E402

PHI_DEG = 1.3
ENGINE_TABLES = f"""
[engine]
name = "bed 3"
bore_mm = 71.9
stroke_mm = 82.0
conrod_mm = 137.5
compression_ratio = 10.5
cylinders = 3
firing_order = [1, 2, 3]
tdc_offset_deg = {PHI_DEG}

[operating_point]
speed_rpm = 1200.0
load_nm = 10.0
"""
WARNING = "warning: no engine description: using the built-in 79.0 x 76.5 mm"


def cli(d, *args):
    """``python -m crankpress ARGS`` in folder ``d``: (exit status, stdout, stderr)."""
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    p = subprocess.run([sys.executable, "-m", "crankpress", *args], cwd=d, capture_output=True, text=True, env=env)
    return p.returncode, p.stdout, p.stderr


@pytest.fixture(scope="module")
def bed(tmp_path_factory):
    """A TDMS export of a short run of the 999 cc engine, mappings with and without [engine], the
    true encoder table and the truth of every cycle."""
    d = tmp_path_factory.mktemp("engine_cli")
    cfg = SimConfig().replace(engine={"bore_m": 0.0719, "stroke_m": 0.082, "conrod_m": 0.1375,
                                      "compression_ratio": 10.5},
                              crank_train={"j0_kg_m2": 0.09}, encoder={"index_angle_deg": PHI_DEG},
                              adc={"sample_rate_hz": 40e3})
    record(SimTestBed(cfg, speed_rpm=1200.0, load_nm=10.0, cycles=10, seed=2), d / "orig.mcap", progress=False)
    rec = open_recording(d / "orig.mcap")
    _write_tdms(d / "run.tdms", rec)
    (d / "map.toml").write_text(MAP)
    (d / "map_engine.toml").write_text(MAP + ENGINE_TABLES)
    te = rec.blocks("/truth/encoder")[0]
    EncoderCalibration(mark_deg=np.asarray(te.mark_deg, dtype=np.float64), source="truth").save(d / "enc.json")
    truth = {(b.cycle, b.cylinder): b for b in rec.blocks("/truth/cycles")}
    return d, truth


def _metrics(path):
    return [b for b in open_recording(path).blocks("/derived/cycles") if isinstance(b, B.CycleMetrics)]


@pytest.mark.slow
def test_engine_config_writes_the_default_and_refuses_to_overwrite(tmp_path):
    assert cli(tmp_path, "engine-config", "-o", "engine.toml")[0] == 0
    assert load_engine(tmp_path / "engine.toml") == EngineDescription(origin=str(tmp_path / "engine.toml"))
    rc, _, err = cli(tmp_path, "engine-config", "-o", "engine.toml")
    assert rc == 2 and "engine.toml exists" in err and "--overwrite" in err and "Traceback" not in err
    (tmp_path / "engine.toml").write_text("edited")
    assert cli(tmp_path, "engine-config", "-o", "engine.toml", "--overwrite")[0] == 0
    assert "tdc_offset_deg = 0.0" in (tmp_path / "engine.toml").read_text()


@pytest.mark.slow
def test_record_refuses_engine_for_the_simulator(tmp_path):
    (tmp_path / "e.toml").write_text(EngineDescription().to_toml())
    rc, _, err = cli(tmp_path, "record", "--engine", "e.toml", "--cycles", "2", "-o", "x.mcap", "-q")
    assert rc == 2 and "sim-config" in err and "--config" in err and not (tmp_path / "x.mcap").exists()


@pytest.mark.slow
def test_bad_engine_file_is_one_line_naming_table_and_key(bed, tmp_path):
    d, _ = bed
    (tmp_path / "bad.toml").write_text("[engine]\nbore_mm = 71.9\nstroke = 82.0\n")
    rc, _, err = cli(d, "process", "run.tdms", "--engine", str(tmp_path / "bad.toml"), "-o", str(tmp_path / "o.mcap"))
    assert rc == 2 and "bad.toml: [engine]: unknown key(s) stroke" in err and "stroke_mm" in err
    bad_map = tmp_path / "bad_map.toml"
    bad_map.write_text(MAP + "[engine]\ncylinders = 3\nfiring_order = [1, 3, 3]\n")
    rc, _, err = cli(d, "import", "run.tdms", "--map", str(bad_map), "-o", str(tmp_path / "i.mcap"), "-q")
    assert rc == 2 and "bad_map.toml: [engine]: firing_order" in err and "Traceback" not in err


@pytest.mark.slow
def test_mapping_engine_is_recorded_and_used(bed, tmp_path):
    d, truth = bed
    out = tmp_path / "imp.mcap"
    assert cli(d, "import", "run.tdms", "--map", "map_engine.toml", "-o", str(out), "-q")[0] == 0
    md = open_recording(out).metadata
    assert md["engine"]["bore_m"] == 0.0719 and md["engine"]["tdc_offset_deg"] == PHI_DEG
    assert md["engine"]["firing_tdc_deg"] == [0.0, 240.0, 480.0] and md["engine"]["name"] == "bed 3"
    assert md["test_point"] == {"mode": "test_point", "speed_rpm": 1200.0, "load_nm": 10.0}
    rc, _, err = cli(d, "process", str(out), "--encoder", "enc.json", "-o", str(tmp_path / "p.mcap"), "-q")
    assert rc == 0 and WARNING not in err
    pmd = open_recording(tmp_path / "p.mcap").metadata
    assert pmd["provenance"]["engine"] == "the recording's metadata"
    assert pmd["engine"]["stroke_m"] == 0.082
    rows = np.array([(m.theta_pmax_deg - truth[(m.cycle, m.cylinder)].theta_pmax_deg,
                      m.pmax_bar / truth[(m.cycle, m.cylinder)].pmax_bar - 1.0,
                      m.imep_net_bar / truth[(m.cycle, m.cylinder)].imep_net_bar - 1.0, m.cylinder)
                     for m in _metrics(tmp_path / "p.mcap")])
    for c in (1, 2, 3):
        r = rows[rows[:, 3] == c]
        assert r.shape[0] >= 6
        assert abs(r[:, 0].mean()) < 0.1 and np.abs(r[:, 1]).max() < 0.002 and np.abs(r[:, 2]).max() < 0.005, r
    rc, info, _ = cli(d, "info", str(out), "--quick")
    line = next(x for x in info.splitlines() if x.startswith("test point:"))
    assert "speed_rpm=1200.0" in line and "load_nm=10.0" in line and "measured" not in line


@pytest.mark.slow
def test_no_description_warns_and_engine_file_overrides(bed, tmp_path):
    d, truth = bed
    out = tmp_path / "imp.mcap"
    assert cli(d, "import", "run.tdms", "--map", "map.toml", "-o", str(out), "-q")[0] == 0
    md = open_recording(out).metadata
    assert "engine" not in md and "test_point" not in md
    rc, info, _ = cli(d, "info", str(out), "--quick")
    speed = float(info.split("speed_rpm=")[1].split(" ")[0])
    assert abs(speed - 1200.0) < 15.0 and "load_nm=?" in info and "(measured: revolutions per time)" in info
    rc, _, err = cli(d, "process", str(out), "--encoder", "enc.json", "-o", str(tmp_path / "p0.mcap"), "-q")
    # no offset stated, and the defaults' geometry gives no fired estimate: every cycle is flagged TDC_UNKNOWN, the
    # file kept for its flags, and the command says there is no usable cycle (status 1)
    assert rc == 1 and err.count(WARNING) == 1 and "3 cylinders, CR 10" in err and "engine-config" in err
    assert "no usable cycle" in err
    assert open_recording(tmp_path / "p0.mcap").metadata["provenance"]["engine"].startswith("built-in defaults")
    # the defaults give the 999 cc engine's IMEP too low by its displacement ratio, and angles -phi
    m0 = _metrics(tmp_path / "p0.mcap")
    bias = np.mean([m.theta_pmax_deg - truth[(m.cycle, m.cylinder)].theta_pmax_deg for m in m0])
    assert abs(bias + PHI_DEG) < 0.1
    # --engine overrides (the mapping's tables as a file), and says so
    (tmp_path / "bed3.toml").write_text(ENGINE_TABLES)
    rc, _, err = cli(d, "process", str(out), "--encoder", "enc.json", "--engine", str(tmp_path / "bed3.toml"),
                     "-o", str(tmp_path / "p1.mcap"), "-q")
    assert rc == 0 and WARNING not in err
    pmd = open_recording(tmp_path / "p1.mcap").metadata
    assert pmd["provenance"]["engine"] == "--engine bed3.toml"
    assert pmd["engine"]["tdc_offset_deg"] == PHI_DEG and pmd["engine"]["conrod_m"] == 0.1375
    m1 = _metrics(tmp_path / "p1.mcap")
    bias = np.mean([m.theta_pmax_deg - truth[(m.cycle, m.cylinder)].theta_pmax_deg for m in m1])
    imep = max(abs(m.imep_net_bar / truth[(m.cycle, m.cylinder)].imep_net_bar - 1.0) for m in m1)
    assert abs(bias) < 0.1 and imep < 0.005
    # over a recording that has its own engine: the provenance says the file overrides it
    (tmp_path / "other.toml").write_text(ENGINE_TABLES.replace(f"tdc_offset_deg = {PHI_DEG}", "tdc_offset_deg = 0.5"))
    rc2, _, _ = cli(d, "import", "run.tdms", "--map", "map_engine.toml", "-o", str(tmp_path / "imp_e.mcap"),
                    "-q", "--rpm", "1500", "--load", "20")
    assert rc2 == 0
    assert open_recording(tmp_path / "imp_e.mcap").metadata["test_point"] == {
        "mode": "test_point", "speed_rpm": 1500.0, "load_nm": 20.0}
    rc, _, err = cli(d, "process", str(tmp_path / "imp_e.mcap"), "--engine", str(tmp_path / "other.toml"),
                     "-o", str(tmp_path / "p3.mcap"), "-q")
    assert rc == 0
    pmd = open_recording(tmp_path / "p3.mcap").metadata
    assert pmd["provenance"]["engine"] == "--engine other.toml (overrides the recording's metadata)"
    assert pmd["engine"]["tdc_offset_deg"] == 0.5
    assert pmd["test_point"]["load_nm"] == 20.0


@pytest.mark.slow
def test_record_from_hardware_stores_engine_and_test_point(tmp_path):
    """A live CAN tooth stream (python-can's virtual bus) recorded with --engine and --rpm/--load."""
    import threading
    import time

    import can
    from helpers.can_logs import ecu

    from crankpress.cli import main

    (tmp_path / "bed3.toml").write_text(ENGINE_TABLES)
    frames = ecu(False).frames()

    def send():
        time.sleep(1.0)
        tx = can.Bus(interface="virtual", channel="engine-cli", preserve_timestamps=True)
        try:
            for m in frames:
                tx.send(m)
        finally:
            tx.shutdown()

    sender = threading.Thread(target=send)
    sender.start()
    try:
        rc = main(["record", "--source", "can", "--interface", "virtual", "--channel", "engine-cli",
                   "--idle-timeout", "2", "--engine", str(tmp_path / "bed3.toml"), "--rpm", "1500",
                   "-o", str(tmp_path / "live.mcap"), "-q"])
    finally:
        sender.join()
    assert rc == 0
    md = open_recording(tmp_path / "live.mcap").metadata
    assert md["engine"]["bore_m"] == 0.0719 and md["engine"]["tdc_offset_deg"] == PHI_DEG
    # --rpm wins over [operating_point]; the load comes from the description
    assert md["test_point"] == {"mode": "test_point", "speed_rpm": 1500.0, "load_nm": 10.0}
