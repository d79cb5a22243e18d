"""The model's per-cylinder windows of the merged trace on an unevenly firing engine (a V-twin at
0 / 270 deg): each lies in that cylinder's own pressure, so a perfect reconstruction scores the
processing's (and the simulator's) figures."""

import numpy as np
import pytest

from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.conventions import owner_window_deg
from crankpress.model.evaluate import cycle_errors
from crankpress.model.workflow import cycle_theta0_deg
from crankpress.process.dataset import cycle_set
from crankpress.process.pipeline import PipelineConfig, run
from crankpress.recording import blocks as B
from crankpress.recording.info import RecordingInfo


def test_owner_window_is_the_smallest_firing_interval():
    assert owner_window_deg((0.0, 240.0, 480.0)) == 240.0
    assert owner_window_deg((0.0, 540.0, 180.0, 360.0)) == 180.0
    assert owner_window_deg((0.0, 270.0)) == 270.0  # 270 / 450
    assert owner_window_deg((0.0, 90.0, 240.0, 330.0, 480.0, 570.0)) == 90.0  # odd-fire V6, 90 / 150
    assert owner_window_deg((0.0, 630.0)) == 90.0  # cyclic: 630 .. 720 is the short interval
    assert owner_window_deg((0.0,)) == 720.0


@pytest.mark.slow
def test_a_perfect_reconstruction_of_a_v_twin_scores_the_measured_imep():
    """The merged trace of a V-twin at 0 / 270 deg gives each angle to the nearest firing TDC: cylinder 1
    owns -225 .. 135 deg, cylinder 2 135 .. 495. Windows of 720 / n = 360 deg put cylinder 1's expansion
    (90 .. 135 deg) into cylinder 2's compression and cylinder 2's into cylinder 1's: the measured merged
    trace scored as a reconstruction read net IMEP 3.9 % (cylinder 1) and 5.4 % (cylinder 2) low
    (36 % on a V6 at 90 / 150 deg), and `predict` wrote those figures. The windows of the smallest
    interval (270 deg) lie in each cylinder's own pressure: within 0.5 % of the processing's IMEP and of
    the simulator's truth."""
    cfg = SimConfig().replace(engine={"n_cylinders": 2, "firing_tdc_deg": (0.0, 270.0)},
                              adc={"channels": ("p_cyl1", "p_cyl2", "p_man")})
    tb = SimTestBed(cfg, speed_rpm=1000, load_nm=10, cycles=12, seed=2)
    blocks = list(tb.blocks())
    truth = {(b.cycle, b.cylinder): b for b in blocks if isinstance(b, B.TruthCycle)}
    pc = PipelineConfig.for_recording(RecordingInfo.from_metadata(tb.metadata()), kind="encoder")
    cs = cycle_set(run(iter(blocks), pc), tb.metadata())
    assert cs.firing_tdc_deg == (0.0, 270.0)
    m = cycle_errors(cs.merged_bar, cs.merged_bar, theta0_deg=cycle_theta0_deg(cs), step_deg=cs.step_deg,
                     firing_tdc_deg=cs.firing_tdc_deg, window_deg=cs.owner_window_deg,
                     geometry=cs.engine.corrected_geometry(), p_cyl_meas_bar=cs.pressure_bar)
    measured = cs.metrics["imep_net_bar"]
    ok = np.isfinite(measured) & np.isfinite(m.imep_pred_bar)
    assert ok.sum() >= 16
    assert np.abs(m.imep_pred_bar[ok] / measured[ok] - 1.0).max() < 0.005
    true = np.array([[truth[(int(k), c)].imep_net_bar if (int(k), c) in truth else np.nan for c in (1, 2)]
                     for k in cs.cycles])
    both = ok & np.isfinite(true)
    assert both.sum() >= 16
    assert np.abs(m.imep_pred_bar[both] / true[both] - 1.0).max() < 0.005
    # Pmax and its angle come from the window (the peak lies well inside either way)
    np.testing.assert_allclose(m.pmax_pred_bar[ok], cs.metrics["pmax_bar"][ok], rtol=0.005)
    assert cs.owner_window_deg == 270.0  # the smallest firing interval (720 / n = 360 read the other cylinder)
