"""RecordingInfo and PipelineConfig.for_recording: one description of a recording, one way to
configure the chain. The first tests failed before it existed (view of a CAN log ran the
encoder chain; record --source can --process wrote no derived topics)."""

import threading
import time

import can
import pytest
from helpers.can_logs import ecu

from crankpress.cli import main
from crankpress.engine_description import EngineSource
from crankpress.process import pipeline
from crankpress.recording.info import RecordingKind, read_info
from crankpress.recording.reader import open_recording


@pytest.fixture(scope="module")
def can_log(tmp_path_factory):
    """An imported CAN log of the simulated ECU (60-2 wheel, 24 cycles, no pressure)."""
    d = tmp_path_factory.mktemp("canlog")
    w = can.ASCWriter(str(d / "ecu.asc"))
    for m in ecu(False).frames():
        w.on_message_received(m)
    w.stop()
    assert main(["import", str(d / "ecu.asc"), "-o", str(d / "ecu.mcap"), "-q"]) == 0
    return d / "ecu.mcap"


def test_imported_can_log_declares_its_kind(can_log):
    info = read_info(can_log)
    assert info.kind is RecordingKind.CAN_FRAMES and info.chain == "teeth"
    assert info.tooth_topics == ("/raw/teeth/crank",) and not info.has_adc
    assert info.engine.is_default and info.engine.source is EngineSource.DEFAULT
    assert info.engine.tdc_offset_deg is None  # unknown, not 0


def test_legacy_file_kind_from_its_topics():
    info = read_info("recordings/golden/sim_v1.mcap")
    assert "kind" not in info.metadata["source"] and info.kind is RecordingKind.ENCODER


def test_view_of_a_can_log_runs_the_tooth_chain(can_log, tmp_path, capsys):
    from crankpress.cli.viewer import view_recording
    from crankpress.viz.stream import ViewerSpec

    derived = []
    real_run = pipeline.run

    def counting_run(blocks, config=None, listeners=()):
        for d in real_run(blocks, config, listeners):
            derived.append(d)
            yield d

    import crankpress.process.pipeline as P

    P.run = counting_run
    try:
        summary = view_recording(can_log, ViewerSpec("save", str(tmp_path / "v.rrd")))
    finally:
        P.run = real_run
    kin = [d for d in derived if type(d).__name__ == "Kinematics"]
    assert len(kin) >= 11  # the tooth chain's kinematics (11 blocks from `process`); the encoder chain gave 0
    assert not any("raw encoder" in n for n in summary.notes)


def _send_later(frames, channel, delay_s=1.0):
    def send():
        time.sleep(delay_s)
        tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        try:
            for m in frames:
                tx.send(m)
        finally:
            tx.shutdown()

    t = threading.Thread(target=send, daemon=True)
    t.start()
    return t


@pytest.mark.slow
def test_record_can_with_process_writes_derived_topics(tmp_path):
    out = tmp_path / "live.mcap"
    t = _send_later(ecu(False).frames(), "i22-live")
    rc = main(["record", "--source", "can", "--interface", "virtual", "--channel", "i22-live",
               "--idle-timeout", "1.0", "--process", "-o", str(out), "-q"])
    t.join()
    assert rc == 0
    derived = open_recording(tmp_path / "live_processed.mcap")
    topics = {t.topic for t in derived.topics()}
    assert "/derived/kinematics" in topics
    assert len(list(derived.blocks("/derived/kinematics"))) >= 11


def test_every_command_builds_the_chain_through_for_recording(can_log, tmp_path, monkeypatch):
    calls = []
    real = pipeline.PipelineConfig.for_recording.__func__

    def counting(cls, info, **kw):
        calls.append(info.kind)
        return real(cls, info, **kw)

    monkeypatch.setattr(pipeline.PipelineConfig, "for_recording", classmethod(counting))
    assert main(["record", "--rpm", "1000", "--motored", "--cycles", "12", "--process",
                 "-o", str(tmp_path / "m.mcap"), "-q"]) == 0
    assert calls == [RecordingKind.ENCODER]
    assert main(["process", str(tmp_path / "m.mcap"), "-o", str(tmp_path / "m_p.mcap"), "-q"]) == 0
    assert main(["process", str(can_log), "-o", str(tmp_path / "c_p.mcap"), "-q"]) == 0
    assert calls[1:] == [RecordingKind.ENCODER, RecordingKind.CAN_FRAMES]
    assert main(["view", str(can_log), "-o", str(tmp_path / "c.rrd")]) == 0
    assert calls[3:] == [RecordingKind.CAN_FRAMES]
    main(["tdc", str(tmp_path / "m.mcap")])  # a short run: the answer does not matter here
    assert calls[4:] == [RecordingKind.ENCODER]


def _edge_list_import(tmp_path):
    """A logic analyser's edge list of a 60-2 wheel at 2400 rpm (20 revolutions), imported."""
    import numpy as np

    k = np.arange(60 * 20)
    t = 1e-3 + k[(k % 60) < 58] * (60.0 / 2400 / 60)
    rows = "".join(f"{a:.9f},1\n{a + 2e-5:.9f},0\n" for a in t)
    (tmp_path / "crank.csv").write_text("t,ch\n0.0,0\n" + rows)
    (tmp_path / "m.toml").write_text('[csv]\ntime_column = "t"\n[edges.crank]\ncolumn = "ch"\nteeth = 60\n'
                                     'missing = 2\n')
    out = tmp_path / "crank.mcap"
    assert main(["import", str(tmp_path / "crank.csv"), "--map", str(tmp_path / "m.toml"), "-o", str(out),
                 "-q"]) == 0
    return out


def test_edge_list_import_declares_the_tooth_beside_the_gap_unreliable(tmp_path):
    info = read_info(_edge_list_import(tmp_path))
    assert info.metadata["source"] == {"name": "csv", "kind": "tooth_wheel", "skip_tooth_beside_gap": True}
    assert info.kind is RecordingKind.TOOTH_WHEEL and info.skip_tooth_beside_gap
    assert pipeline.PipelineConfig.for_recording(info).skip_tooth_beside_gap


def test_the_tooth_beside_the_gap_of_older_files_by_the_old_rule(can_log):
    from crankpress.recording.info import RecordingInfo

    topics = ("/raw/teeth/crank",)
    for name, skip in (("csv", True), ("tdms", True), ("can-log", False), (None, False)):
        info = RecordingInfo.from_metadata({"source": {"name": name}}, topics)
        assert info.skip_tooth_beside_gap is skip, name
    # a declaration wins over the old rule; the CAN importer declares its wheel reliable
    declared = {"source": {"name": "csv", "kind": "tooth_wheel", "skip_tooth_beside_gap": False}}
    assert not RecordingInfo.from_metadata(declared, topics).skip_tooth_beside_gap
    info = read_info(can_log)
    assert info.metadata["source"]["skip_tooth_beside_gap"] is False and not info.skip_tooth_beside_gap


def test_info_and_process_print_the_engine_with_its_one_source(tmp_path, capsys):
    rec = _edge_list_import(tmp_path)
    assert main(["info", str(rec)]) == 0
    out = " ".join(capsys.readouterr().out.split())  # the lines as read, wrapped to 100 characters or not
    assert "kind: tooth_wheel (the tooth before the gap left out)" in out
    assert "engine: 79.0 x 76.5 mm, conrod 135.0 mm, 3 cylinders, CR 10, TDC offset not known (built-in defaults" in out
    (tmp_path / "e.toml").write_text("[engine]\nbore_mm = 84.0\nstroke_mm = 90.0\ncylinders = 1\n"
                                     "tdc_offset_deg = 83.0\n")
    assert main(["process", str(rec), "--engine", str(tmp_path / "e.toml"), "-o", str(tmp_path / "p.mcap"), "-q"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert ("engine: 84.0 x 90.0 mm, conrod 135.0 mm, 1 cylinder, CR 10, TDC offset 83 deg "
            "(engine file: --engine e.toml)") in out
    assert main(["info", str(tmp_path / "p.mcap")]) == 0
    assert "TDC offset 83 deg (engine file: --engine e.toml)" in " ".join(capsys.readouterr().out.split())
