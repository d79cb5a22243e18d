"""viz: `crankpress view FILE.mcap -o FILE.rrd` on a simulated recording."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")
from rerun.chunk import RrdReader

from crankpress.acquire.capture import record
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.recording.info import RecordingInfo
from crankpress.recording.reader import open_recording


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("view") / "sim.mcap"
    record(SimTestBed(cycles=3, seed=4), path, progress=False)
    return path


def test_view_writes_raw_topics(recording, tmp_path, capsys):
    out = tmp_path / "view.rrd"
    assert main(["view", str(recording), "-o", str(out), "--adc-stride", "5"]) == 0
    assert "wrote" in capsys.readouterr().out
    res = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(out)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    paths, adc = set(), []
    for chunk in RrdReader(out).stream():
        paths.add(chunk.entity_path)
        if chunk.entity_path == "/raw/adc/p_cyl3_bar" and not chunk.is_static:
            adc += [v[0] for v in chunk.to_record_batch().column("Scalars:scalars").to_pylist()]
    assert {"/raw/encoder/deg/period_ticks", "/raw/encoder/rev/period_ticks", "/raw/adc/p_man_bar",
            "/testbed/setpoint/speed_rpm", "/provenance"} <= paths
    assert not any(p.startswith("/truth") for p in paths)
    from crankpress.process import pipeline
    from crankpress.recording.blocks import Kinematics

    rec = open_recording(recording)
    raw = (b for t, _, b in rec.iter_messages() if not t.startswith("/truth"))
    derived = pipeline.run(raw, pipeline.PipelineConfig.for_recording(RecordingInfo.from_metadata(rec.metadata)))
    kin = [b for b in derived if isinstance(b, Kinematics)]
    logged = [v[0] for c in RrdReader(out).stream() if c.entity_path == "/kinematics/omega_rad_s" and not c.is_static
              for v in c.to_record_batch().column("Scalars:scalars").to_pylist()]
    np.testing.assert_array_equal(logged, np.concatenate([b.omega_rad_s for b in kin]))
    blocks = open_recording(recording).blocks("/raw/adc")
    np.testing.assert_array_equal(adc, np.concatenate([b.values("p_cyl3")[::5] for b in blocks]))


def test_view_rejects_non_rrd_output(recording, tmp_path):
    assert main(["view", str(recording), "-o", str(tmp_path / "x.mcap")]) == 2


def test_view_connect_to_closed_port_fails_cleanly(recording, capsys):
    code = main(["view", str(recording), "--viewer", "connect", "rerun+http://127.0.0.1:9/proxy"])
    assert code == 2 and "no viewer is listening" in capsys.readouterr().err


def test_raw_crank_angle_uses_the_detected_firing_tdc_not_truth(tmp_path):
    """The raw encoder goes on the crank-angle timeline in the convention frame that the
    processing found (here trigger = gas-exchange TDC, 360 deg), also for a file without
    the simulator's ``trigger_angle_deg``, and for a processed file."""
    import pyarrow as pa

    from crankpress.viz import paths as P

    class Untold(SimTestBed):  # a recording that does not carry the truth phase
        def metadata(self):
            meta = dict(super().metadata())
            meta.pop("trigger_angle_deg")
            return meta

    bed = Untold(cycles=3, seed=3)
    assert SimTestBed(cycles=3, seed=3).metadata()["trigger_angle_deg"] == 360.0
    src = tmp_path / "untold.mcap"
    record(bed, src, progress=False)
    assert "trigger_angle_deg" not in open_recording(src).metadata
    # a file holding raw and derived topics (the phase then comes from its derived kinematics)
    from crankpress.process import pipeline
    from crankpress.recording.recorder import Recorder
    rec = open_recording(src)
    raw = [b for _, _, b in rec.iter_messages()]
    both = tmp_path / "untold_both.mcap"
    with Recorder(both, rec.metadata, {}) as out:
        for b in raw:
            out.write(b)
        for d in pipeline.run(iter(raw), pipeline.PipelineConfig.for_recording(
        RecordingInfo.from_metadata(rec.metadata))):
            out.write(d)

    def first_raw_angle(rrd):
        angles = []
        for chunk in RrdReader(rrd).stream():
            if chunk.entity_path == P.raw_encoder_period("deg") and not chunk.is_static:
                col = chunk.to_record_batch().column(P.CRANK_ANGLE)
                angles += col.cast(pa.int64()).to_pylist() if pa.types.is_duration(col.type) else col.to_pylist()
        return min(angles)

    for path in (src, both):
        out = tmp_path / (path.stem + ".rrd")
        assert main(["view", str(path), "-o", str(out), "--adc-stride", "50"]) == 0
        assert first_raw_angle(out) == 361  # the first period ends at edge 1 after the trigger


def _logged(rrd, path: str) -> dict:
    """Scalars and timeline columns of the temporal rows at ``path`` of a .rrd, over all its chunks."""
    cols = {}
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path == path and not chunk.is_static:
            batch = chunk.to_record_batch()
            cols.setdefault("values", []).extend(v[0] for v in batch.column("Scalars:scalars").to_pylist())
            for name in ("crank_angle", "cycle"):
                if name in batch.schema.names:
                    cols.setdefault(name, []).extend(batch.column(name).to_pylist())
    return cols


@pytest.mark.slow
def test_view_model_logs_the_reconstruction_of_the_derived_blocks(tmp_path):
    """`view --model`: the model's reconstruction of the file's derived blocks (a processed
    file) or of the pipeline's (a raw file) goes to /model/..., on the recording's cycles."""
    from crankpress.model.predict import reconstruct
    from crankpress.process import pipeline
    from crankpress.viz import paths as P

    raw = tmp_path / "run.mcap"
    record(SimTestBed(cycles=16, seed=5), raw, progress=False)
    processed = tmp_path / "p.mcap"
    assert main(["process", str(raw), "-o", str(processed), "-q"]) == 0
    model = tmp_path / "m"
    assert main(["train", str(processed), "-o", str(model), "--epochs", "2", "--train-cycles", "4",
                 "--val-cycles", "4", "--gap", "0", "--hidden", "3", "--no-baselines", "-q"]) == 0
    model = model.with_suffix(".json")
    rec = open_recording(raw)
    from_raw = list(pipeline.run((b for t, _, b in rec.iter_messages() if t.startswith("/raw/")),
                                 pipeline.PipelineConfig.for_recording(RecordingInfo.from_metadata(rec.metadata))))
    from_file = [b for _, _, b in open_recording(processed).iter_messages()]
    for path, derived in ((processed, from_file), (raw, from_raw)):
        out = tmp_path / (path.stem + ".rrd")
        assert main(["view", str(path), "--model", str(model), "-o", str(out), "--adc-stride", "50"]) == 0
        want = reconstruct(model, derived, metadata=open_recording(path).metadata)
        assert len(want["cycles"]) >= 10
        predicted = _logged(out, P.MODEL_PREDICTED)
        np.testing.assert_array_equal(predicted["values"], want["predicted_bar"].ravel())
        assert predicted["cycle"] == np.repeat(want["cycles"], want["predicted_bar"].shape[1]).tolist()
        np.testing.assert_array_equal(_logged(out, P.MODEL_TARGET)["values"], want["target_bar"].ravel())
        errors = _logged(out, P.MODEL_ERROR_PMAX)
        np.testing.assert_array_equal(errors["values"], want["pmax_err_pct"])
        assert errors["crank_angle"] == (720 * want["cycles"]).tolist()
