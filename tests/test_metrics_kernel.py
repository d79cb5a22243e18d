"""The per-cycle metrics kernel equals its plain-NumPy reference."""

import numpy as np

from crankpress.acquire.blocks import CounterBlock
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.engine import EngineGeometry
from crankpress.process.calibration import calibrate_from_blocks
from crankpress.process.cycles import process_blocks
from crankpress.process.metrics import cycle_metrics, cycle_metrics_reference

FIELDS = ("pmax_bar", "theta_pmax_deg", "imep_net_bar", "imep_gross_bar", "pmep_bar",
          "mfb10_deg", "mfb50_deg", "mfb90_deg", "heat_j")


def test_metrics_kernel_matches_numpy_reference():
    cal = calibrate_from_blocks([b for b in SimTestBed(mode="coast_down").blocks() if isinstance(b, CounterBlock)])
    ccs, _, _ = process_blocks(SimTestBed(speed_rpm=1500, load_nm=20, cycles=12, seed=4).blocks(), cal)
    assert len(ccs) >= 20
    geo = EngineGeometry()
    for cc in ccs:
        a, b = cycle_metrics(cc, geo), cycle_metrics_reference(cc, geo)
        for f in FIELDS:
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-9, atol=1e-9, err_msg=f)
