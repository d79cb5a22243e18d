"""The per-cycle metrics kernel equals its plain-NumPy reference."""

import numpy as np

from crankpress.acquire.blocks import CounterBlock
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.engine import EngineGeometry
from crankpress.process.calibration import calibrate_from_blocks
from crankpress.process.cycles import iter_cycle_outputs, process_blocks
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


def test_batched_metrics_equal_single_cycle_metrics_with_holes():
    """``cycle_metrics_array`` over the stage's runs (and cycle by cycle without them) gives
    exactly the per-cycle kernel's figures, also when a flagged revolution splits a run."""
    from test_cycles_metrics import _glitch

    from crankpress.process.coalesce import coalesce
    from crankpress.process.metrics import cycle_metrics_array

    cal = calibrate_from_blocks([b for b in SimTestBed(mode="coast_down").blocks() if isinstance(b, CounterBlock)])
    blocks = list(coalesce(_glitch(list(SimTestBed(cycles=40, seed=1).blocks()), 3.0), 2.0))  # mid-run
    outs = list(iter_cycle_outputs(blocks, cal))
    geo = EngineGeometry()
    n_runs = n_skipped = n_split = n_long = 0
    for out in outs:
        ccs = out.cylinder_cycles
        n_skipped += len(out.skipped)
        covered = 0
        for start, rows in out.fine_runs:  # the runs are the cycles' own arrays, in order
            n_runs += 1
            for i in range(rows.shape[0]):
                assert np.shares_memory(rows[i], ccs[start + i].p_bar)
                np.testing.assert_array_equal(rows[i], ccs[start + i].p_bar)
            covered += rows.shape[0]
        assert covered == len(ccs)
        single = np.array([[getattr(cycle_metrics(cc, geo), f) for f in FIELDS] for cc in ccs]).reshape(-1, 9)
        np.testing.assert_array_equal(cycle_metrics_array(ccs, geo, runs=out.fine_runs), single)
        np.testing.assert_array_equal(cycle_metrics_array(ccs, geo), single)
        per_cylinder = [ccs[start].cylinder for start, _rows in out.fine_runs]
        n_split += len(per_cylinder) - len(set(per_cylinder))  # a cylinder with two runs in one step
        n_long += sum(rows.shape[0] > 1 for _start, rows in out.fine_runs)
    assert n_skipped > 0 and n_split > 0 and n_long > 0
