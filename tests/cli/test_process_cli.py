"""`crankpress calibrate` + `crankpress process` end to end, provenance, and live == offline."""

import json

import numpy as np
import pytest
from helpers.cli import processed_run

from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.process.calibration import EncoderCalibration
from crankpress.process.dataset import cycle_set, load_cycles
from crankpress.process.pipeline import PipelineConfig, run
from crankpress.recording.info import RecordingInfo
from crankpress.recording.reader import open_recording


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return processed_run(tmp_path_factory.mktemp("proc"), cycles=24, seed=3, output="out.mcap")


def test_derived_file_has_topics_and_provenance(files):
    rec = open_recording(files / "out.mcap")
    topics = {t.topic: t.count for t in rec.topics()}
    assert topics["/derived/merged"] >= 20 and topics["/derived/cycles"] >= 60
    assert not any(t.startswith("/raw/") or t.startswith("/truth/") for t in topics)
    prov = rec.metadata["provenance"]
    assert prov["source_recording"] == "run.mcap" and len(prov["source_sha256"]) == 64
    assert prov["encoder_calibration"] == "coast.mcap"
    cal = EncoderCalibration.load(files / "enc.json")
    attached = json.loads(rec.attachments()["encoder.json"][1])
    assert attached["mark_deg"] == [float(v) for v in cal.mark_deg]


def test_derived_metadata_of_the_three_writers():
    """One writer of derived provenance: offline encoder, offline tooth wheel, live."""
    from crankpress import __version__
    from crankpress.process.derived import derived_metadata
    from crankpress.process.tooth_calibration import ToothCalibration

    src = {"source": {"name": "sim"}, "engine": {"bore_m": 0.08}, "sensors": {}, "test_point": {"speed_rpm": 1000},
           "simulator": {"v": 1}, "seed": 3, "trigger_angle_deg": 360.0, "can": {}}
    enc = EncoderCalibration.nominal(360)
    meta, att = derived_metadata(PipelineConfig(calibration=enc, step_deg=0.5), source_metadata=src,
                                 source_name="run.mcap", source_sha256="ab" * 32)
    assert list(meta) == ["source", "engine", "sensors", "test_point", "simulator", "seed", "provenance"]
    auto = {"indicated_cylinders": [1, 2, 3],  # the pressure part: cylinders and pegging
            "pegging": {"method": "auto",
                        "detail": "manifold if p_man is recorded, else polytropic (decided by the data)"}}
    assert meta["provenance"] == {"source_recording": "run.mcap", "source_sha256": "ab" * 32,
                                  "encoder_calibration": enc.source, "step_deg": 0.5, "crankpress": __version__, **auto}
    assert [a[0] for a in att] == ["encoder.json"] and json.loads(att[0][2])["mark_deg"][1] == 1.0
    meta, att = derived_metadata(PipelineConfig(kind="teeth", tdc_offset_deg=None), source_metadata=src,
                                 source_name="v.mcap", source_sha256="cd" * 32)
    assert list(meta) == ["source", "engine", "sensors", "test_point", "provenance"] and att == []
    assert meta["provenance"] == {"source_recording": "v.mcap", "source_sha256": "cd" * 32,
                                  "tooth_calibration": "none (nominal pitch)",
                                  "frame": "wheel (0 = first tooth after the gap)", "tdc_offset_deg": None,
                                  "step_deg": 1.0, "crankpress": __version__, **auto}
    for with_pressure, frame in ((True, "convention"), (False, "TDC of cylinder 1")):
        meta, _ = derived_metadata(PipelineConfig(kind="teeth", tdc_offset_deg=78.5, with_pressure=with_pressure),
                                   source_metadata=src, source_name="v.mcap")
        assert meta["provenance"]["frame"].startswith(frame) and meta["provenance"]["tdc_offset_deg"] == 78.5
        assert ("pegging" in meta["provenance"]) == with_pressure
    _, att = derived_metadata(PipelineConfig(kind="teeth", calibration=ToothCalibration.nominal(60, 2)),
                              source_metadata=src, source_name="v.mcap", source_sha256="cd" * 32)
    assert [a[0] for a in att] == ["teeth.json"]
    meta, att = derived_metadata(PipelineConfig(), source_metadata=src, source_name="live.mcap")
    assert meta["provenance"] == {"source_recording": "live.mcap", "live": True,
                                  "encoder_calibration": "none (nominal 1 deg marks)", **auto}
    meta, _ = derived_metadata(PipelineConfig().with_channels(["p_cyl3", "p_cyl1"]), source_metadata=src,
                               source_name="live.mcap")
    assert meta["provenance"]["indicated_cylinders"] == [1, 3]
    assert meta["provenance"]["pegging"] == {"method": "polytropic", "polytropic_n": 1.32,
                                             "window_deg": [-100.0, -30.0]}
    assert att == []


def test_cycles_match_truth(files):
    cs = load_cycles(files / "out.mcap")
    truth = {(c.cycle, c.cylinder): c for c in open_recording(files / "run.mcap").blocks("/truth/cycles")}
    assert cs.merged_bar.shape == (len(cs), 720) and cs.pressure_bar.shape == (len(cs), 720, 3)
    assert np.all(np.diff(cs.theta_deg[0]) == 1.0) and cs.theta_deg[0, 0] % 720 == 600  # -120 + 720 k
    # an engine cycle at the record's start holds a cylinder whose own window begins before the
    # data: its figures are NaN there, and only there
    done = np.isfinite(cs.metrics["pmax_bar"])
    assert done[1:].all() and done[0].any()
    errs = [abs(cs.metrics["pmax_bar"][i, c - 1] / truth[(k, c)].pmax_bar - 1)
            for i, k in enumerate(cs.cycles) for c in (1, 2, 3) if done[i, c - 1]]
    assert max(errs) < 0.005
    # the merged trace is the firing cylinder's pressure around each firing TDC
    i = 0
    for c, tdc in ((1, 0), (2, 240), (3, 480)):
        j = int(tdc + 120)
        assert cs.merged_bar[i, j] == cs.pressure_bar[i, j, c - 1]


def test_live_pipeline_equals_file_processing(files):
    rec = open_recording(files / "run.mcap")
    cal = EncoderCalibration.load(files / "enc.json")
    cfg = PipelineConfig.for_recording(RecordingInfo.from_metadata(rec.metadata), calibration=cal)
    live = cycle_set(run(SimTestBed(speed_rpm=1000, load_nm=10, cycles=24, seed=3).blocks(), cfg))
    offline = load_cycles(files / "out.mcap")
    assert np.array_equal(live.cycles, offline.cycles)
    for f in ("omega_rad_s", "alpha_rad_s2", "merged_bar", "pressure_bar"):
        assert getattr(live, f).tobytes() == getattr(offline, f).tobytes(), f


def test_process_refuses_to_overwrite_and_bad_input(files, capsys):
    assert main(["process", str(files / "run.mcap"), "-o", str(files / "out.mcap"), "-q"]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["process", str(files / "out.mcap"), "-o", str(files / "again.mcap"), "-q"]) == 2
    assert "no raw encoder topics" in capsys.readouterr().err


def test_record_with_live_processing_equals_offline(files, tmp_path):
    raw = tmp_path / "live.mcap"
    assert main(["record", "--rpm", "1000", "--load", "10", "--cycles", "24", "--seed", "3", "-q",
                 "--process", "--encoder", str(files / "enc.json"), "-o", str(raw)]) == 0
    live = load_cycles(tmp_path / "live_processed.mcap")
    offline = load_cycles(files / "out.mcap")
    assert open_recording(tmp_path / "live_processed.mcap").metadata["provenance"]["live"] is True
    assert np.array_equal(live.cycles, offline.cycles)
    for f in ("omega_rad_s", "alpha_rad_s2", "merged_bar", "pressure_bar"):
        assert getattr(live, f).tobytes() == getattr(offline, f).tobytes(), f
    # the per-cycle messages: the same, in the same order (firing order: time order), in 0.1 s blocks and
    # in 4 s runs (a run's cycles came out cylinder by cylinder before)
    rows = [[(b.cycle, b.cylinder, b.firing_tdc_deg, b.time_s, b.pmax_bar, b.imep_net_bar, b.flags)
             for b in open_recording(path).blocks("/derived/cycles")]
            for path in (tmp_path / "live_processed.mcap", files / "out.mcap")]
    assert len(rows[0]) > 40 and rows[0] == rows[1]
    assert [r[2] for r in rows[0]] == sorted(r[2] for r in rows[0])
    assert np.all(np.diff([r[3] for r in rows[0]]) > 0)


def test_coalescing_keeps_gaps_and_output(files):
    """Offline runs of ~1 s hold the same samples; a lost block is never merged over."""
    from crankpress.process.coalesce import AnalogRun, coalesce
    from crankpress.recording.blocks import AnalogBlock

    rec = open_recording(files / "run.mcap")
    raw = [b for _, _, b in rec.iter_messages(["/raw/encoder/rev", "/raw/encoder/deg", "/raw/adc"])]
    merged = list(coalesce(raw, 1.0))
    assert len(merged) < len(raw) / 5
    adc = [b for b in merged if isinstance(b, (AnalogBlock, AnalogRun))]
    assert any(isinstance(b, AnalogRun) for b in adc)
    for b in adc:  # a run reads like the block it stands for
        if isinstance(b, AnalogRun):
            one = b.to_block()
            assert (one.first_sample, one.sample_rate_hz, len(one)) == (b.first_sample, b.sample_rate_hz, len(b))
    assert np.array_equal(np.concatenate([b.to_block().codes if isinstance(b, AnalogRun) else b.codes for b in adc]),
                          np.concatenate([b.codes for b in raw if isinstance(b, AnalogBlock)]))
    lost = [i for i, b in enumerate(raw) if isinstance(b, AnalogBlock)][5]
    holed = raw[:lost] + raw[lost + 1:]
    runs = [b for b in coalesce(holed, 1.0) if isinstance(b, (AnalogBlock, AnalogRun))]
    ends = [b.first_sample + len(b) for b in runs]
    assert raw[lost].first_sample in ends  # the run before the hole ends where the lost block began


def test_uncalibrated_encoder_of_720_marks(tmp_path, capsys):
    """An encoder of 720 marks processed without --encoder: the marks are taken 0.5 deg apart (the
    recording's sensors.encoder.ppr), not 1 deg, so no revolution is excluded and Pmax matches the
    truth; the provenance says which nominal table was used."""
    from crankpress.acquire.capture import record
    from crankpress.acquire.sim.config import SimConfig

    raw, out = tmp_path / "ppr720.mcap", tmp_path / "ppr720_processed.mcap"
    record(SimTestBed(SimConfig().replace(encoder={"ppr": 720}), cycles=8), raw, progress=False)
    assert main(["process", "-q", str(raw), "-o", str(out)]) == 0
    printed = capsys.readouterr()
    assert "revolutions excluded" not in printed.out + printed.err
    assert open_recording(out).metadata["provenance"]["encoder_calibration"] == "none (nominal 0.5 deg marks)"
    cs = load_cycles(out)
    truth = {(c.cycle, c.cylinder): c.pmax_bar for c in open_recording(raw).blocks("/truth/cycles")}
    errs = [abs(cs.metrics["pmax_bar"][i, c - 1] / truth[(int(k), c)] - 1)
            for i, k in enumerate(cs.cycles) for c in (1, 2, 3) if np.isfinite(cs.metrics["pmax_bar"][i, c - 1])]
    assert len(cs) >= 6 and len(errs) >= 15 and max(errs) < 0.005
