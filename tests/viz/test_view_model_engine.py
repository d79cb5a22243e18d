"""``crankpress view FILE --model M`` scores with the recording's engine (before the one
description of a recording it built its cycles without the recording's metadata, so it scored
a four-cylinder recording with the built-in three-cylinder engine)."""

import numpy as np
import pytest

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main

#: A four-cylinder engine (firing order 1-3-4-2), not the built-in three-cylinder one.
FOUR = {"bore_m": 0.0805, "stroke_m": 0.0882, "conrod_m": 0.1436, "compression_ratio": 10.3, "n_cylinders": 4,
        "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0)}


@pytest.fixture(scope="module")
def four_cylinder(tmp_path_factory):
    """A processed 1000 rpm 10 Nm run of the four-cylinder engine and a small model trained on it."""
    d = tmp_path_factory.mktemp("view_model")
    cfg = SimConfig().replace(engine=FOUR, crank_train={"j0_kg_m2": 0.14},
                              adc={"channels": ("p_cyl1", "p_cyl2", "p_cyl3", "p_cyl4", "p_man")})
    record(SimTestBed(cfg, speed_rpm=1000, load_nm=10, cycles=30, seed=5), d / "run.mcap", progress=False)
    assert main(["process", str(d / "run.mcap"), "-o", str(d / "p.mcap"), "-q"]) == 0
    assert main(["train", str(d / "p.mcap"), "-o", str(d / "m"), "--epochs", "2", "--train-cycles", "10",
                 "--schedule", "repeat", "--val-cycles", "5", "--gap", "0", "--inputs", "alpha_synth",
                 "--no-baselines", "-q"]) == 0
    return d


def test_view_model_scores_with_the_recordings_engine(four_cylinder, monkeypatch):
    import crankpress.viz.log_model as log_model
    from crankpress.model.predict import reconstruction_arrays
    from crankpress.model.workflow import load_bundle
    from crankpress.process.dataset import cycle_set, load_cycles
    from crankpress.recording.reader import open_recording

    d = four_cylinder
    logged = []
    real = log_model.log_reconstruction
    monkeypatch.setattr(log_model, "log_reconstruction", lambda *a, **kw: (logged.append(kw), real(*a, **kw))[1])
    assert main(["view", str(d / "p.mcap"), "--model", str(d / "m.json"), "-o", str(d / "v.rrd")]) == 0
    assert len(logged) == 1
    shown = logged[0]

    bundle = load_bundle(d / "m.json")
    cs = load_cycles(d / "p.mcap")  # the recording's engine, as `crankpress evaluate` uses it
    assert cs.engine.geometry.n_cylinders == 4 and tuple(cs.firing_tdc_deg) == (0.0, 540.0, 180.0, 360.0)
    expected = reconstruction_arrays(bundle, cs)
    assert shown["cycles"].tolist() == expected["cycles"].tolist() and len(expected["cycles"]) >= 20
    np.testing.assert_array_equal(shown["pmax_err_pct"], expected["pmax_err_pct"])
    np.testing.assert_array_equal(shown["angle_err_deg"], expected["angle_err_deg"])
    assert np.isfinite(expected["pmax_err_pct"]).all()

    # main's way: the derived blocks without the recording's metadata, i.e. the built-in engine
    derived = [b for _, _, b in open_recording(d / "p.mcap").iter_messages() if type(b).__name__ in
               ("Kinematics", "CylinderPressure", "MergedPressure", "CycleMetrics")]
    builtin = cycle_set(derived)
    assert builtin.engine.geometry.n_cylinders == 3  # so the test fails where the viewer scores with it
    with pytest.raises(ValueError, match=r"every cylinder 1\.\.3"):  # main's `view --model` exit 2 with it
        reconstruction_arrays(bundle, builtin)
