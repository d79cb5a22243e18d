"""A CAN log of tooth times -> `crankpress import` -> `crankpress process`: 6-deg kinematics."""

import can
import numpy as np
from helpers.can_logs import ecu

from crankpress.cli import main
from crankpress.recording.reader import open_recording


def test_can_log_processes_to_tooth_kinematics(tmp_path, capsys):
    log = tmp_path / "vehicle.blf"
    writer = can.BLFWriter(str(log))
    for m in ecu(False).frames():
        writer.on_message_received(m)
    writer.stop()
    assert main(["import", str(log), "-o", str(tmp_path / "v.mcap"), "-q"]) == 0
    assert main(["process", str(tmp_path / "v.mcap"), "-o", str(tmp_path / "p.mcap"), "-q"]) == 0
    captured = capsys.readouterr()
    assert "nominal pitch" not in captured.err
    assert "no tdc_offset_deg" in captured.out and "wheel frame" in captured.out
    rec = open_recording(tmp_path / "p.mcap")
    kin = rec.blocks("/derived/kinematics")
    assert kin and all(k.step_deg == 6.0 for k in kin)
    omega = np.concatenate([k.omega_rad_s for k in kin])
    assert abs(omega.mean() / (1500 * 2 * np.pi / 60) - 1) < 0.005  # the ECU's engine ran at 1500 rpm
    assert rec.metadata["provenance"]["frame"].startswith("wheel")
    assert main(["process", str(tmp_path / "v.mcap"), "-o", str(tmp_path / "p.mcap"), "-q"]) == 2  # no overwrite
    _check_tooth_chain_equals_file(tmp_path / "v.mcap", kin)


def _check_tooth_chain_equals_file(raw_path, kin_file):
    """The tooth configuration of the one chain, pulled (`run`) and pushed (`LivePipeline`),
    in the raw 0.1 s blocks, gives the file's Kinematics bit for bit (wheel frame)."""
    from crankpress.process.pipeline import LivePipeline, PipelineConfig, run
    from crankpress.recording.blocks import Kinematics
    from crankpress.recording.info import RecordingInfo

    raw = open_recording(raw_path)
    assert RecordingInfo.from_recording(raw).chain == "teeth"
    blocks = [b for _, _, b in raw.iter_messages([t.topic for t in raw.topics() if t.topic.startswith("/raw/teeth/")])]
    pulled = [d for d in run(blocks, PipelineConfig(kind="teeth")) if isinstance(d, Kinematics)]
    pushed = []
    live = LivePipeline(PipelineConfig(kind="teeth"), sinks=[pushed.append])
    for b in blocks:
        live(b)
    live.finish()
    assert live.counts["Kinematics"] == len(kin_file) > 3
    for got in (pulled, [d for d in pushed if isinstance(d, Kinematics)]):
        assert len(got) == len(kin_file)
        for a, b in zip(got, kin_file):
            assert a.frame_offset_deg == b.frame_offset_deg == 0.0 and a.first_index == b.first_index
            assert a.omega_rad_s.tobytes() == b.omega_rad_s.tobytes()
            assert a.alpha_rad_s2.tobytes() == b.alpha_rad_s2.tobytes()


def test_calibrate_learns_tooth_angles_from_a_tooth_coast_down(tmp_path):
    """`crankpress calibrate` on a recording of tooth blocks (a wheel with a known pattern)."""
    from helpers.teeth import tooth_blocks, tooth_times, wheel_pattern_deg

    from crankpress.acquire.sim.testbed import SimTestBed
    from crankpress.process.tooth_calibration import ToothCalibration
    from crankpress.recording.recorder import Recorder

    pattern = wheel_pattern_deg()
    blocks = tooth_blocks(*tooth_times(list(SimTestBed(mode="coast_down", seed=0).blocks()), pattern))
    src = tmp_path / "tooth_coast.mcap"
    with Recorder(src, {"test_point": {"mode": "coast_down"}}) as rec:
        for b in blocks:
            rec.write(b)
    assert main(["calibrate", str(src), "-o", str(tmp_path / "teeth.json")]) == 0
    cal = ToothCalibration.load(tmp_path / "teeth.json")
    resid = cal.error_deg - (pattern - pattern.mean())
    assert np.sqrt(np.mean(resid**2)) <= 0.10 * pattern.std()


def test_a_tooth_wheel_recording_trains_on_its_pitch_grid(tmp_path, capsys):
    """A 60-2 wheel beside the pressure ADC. Processed at the default 1 deg step its kinematics lie on
    the 6 deg pitch: its cycles are taken on that grid (the pressure every 6th sample; train refused the
    file before, naming --step 6), the same kinematics as processing with --step 6 and the pressure within
    0.05 bar of its 6 deg resampling; train says so, and trains and scores (the Pmax rule on the 6 deg
    grid). A pressure step the pitch is no multiple of (4 deg) is refused, naming --step 6."""
    from crankpress.process.dataset import NoKinematicsError, load_cycles

    raw = tmp_path / "teeth.mcap"
    assert main(["record", "-q", "--source", "sim-teeth", "--crank-wheel", "60-2", "--cycles", "16",
                 "-o", str(raw)]) == 0
    for step in (1, 4, 6):
        assert main(["process", "-q", str(raw), "--step", str(step), "-o", str(tmp_path / f"p{step}.mcap")]) == 0
    capsys.readouterr()
    one, six = load_cycles(tmp_path / "p1.mcap"), load_cycles(tmp_path / "p6.mcap")
    assert one.merged_bar.shape[1] == six.merged_bar.shape[1] == 120 and one.step_deg == 6.0
    assert np.array_equal(one.cycles, six.cycles) and np.array_equal(one.theta_deg, six.theta_deg)
    assert np.array_equal(one.omega_rad_s, six.omega_rad_s) and np.array_equal(one.alpha_rad_s2, six.alpha_rad_s2)
    assert 0.0 < np.abs(one.merged_bar - six.merged_bar).max() < 0.05
    try:
        load_cycles(tmp_path / "p4.mcap")
        raise AssertionError("loaded")
    except NoKinematicsError as exc:
        assert "on a 6 deg grid (a tooth wheel's pitch), its pressure on 4 deg" in str(exc)
        assert "`crankpress process --step 6`" in str(exc)
    for name in ("p1", "p6"):
        assert main(["train", "-q", str(tmp_path / f"{name}.mcap"), "--epochs", "2", "-o", str(tmp_path / name)]) == 0
        out = capsys.readouterr().out
        row = next(line for line in out.splitlines() if line.lstrip(" *").startswith("lagged inverse"))
        assert float(row.split()[3]) < 2.0  # mean |Pmax error| on the unseen cycles, %, from 6 deg kinematics
        assert ("tooth wheel's 6 deg pitch" in " ".join(out.split())) == (name == "p1")
