"""Property: over simulated engines (1-6 cylinders, speeds, loads, index offsets, sensor noise, ADC
ranges), no processed cycle without a flag has a figure that cannot be right."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crankpress.acquire.capture import record
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.process.offline import process_recording
from crankpress.recording import blocks as B
from crankpress.recording.reader import open_recording

#: Even firing order of an n-cylinder four-stroke (cylinder k fires 720 (k - 1) / n deg after cylinder 1).
FIRING = {n: tuple(720.0 * k / n for k in range(n)) for n in range(1, 7)}


@st.composite
def engines(draw):
    n = draw(st.integers(1, 6))
    return {
        "n": n,
        # (not 3500 rpm: at light load the simulator stops there with "ran past the drawn cycles")
        "speed_rpm": draw(st.sampled_from([800.0, 1500.0, 2500.0])),
        "load_nm": n * draw(st.sampled_from([1.0, 5.0, 12.0])),  # N m per cylinder: light to near full
        "index_deg": draw(st.floats(-30.0, 30.0, allow_nan=False)),
        "noise_bar": draw(st.sampled_from([0.0, 0.02, 0.2])),
        "bar_per_volt": draw(st.sampled_from([2.0, 6.0, 15.0])),  # 2 and 6 put the peaks at the ADC rail
        "seed": draw(st.integers(0, 1000)),
    }


def _p_at(blocks: list, cylinder_col: int, theta_deg: float) -> float:
    for b in blocks:
        i = int(round((theta_deg - b.theta0_deg) / b.step_deg))
        if 0 <= i < b.pressure_bar.shape[0]:
            return float(b.pressure_bar[i, cylinder_col])
    return float("nan")


@pytest.mark.slow
@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(e=engines())
def test_no_unflagged_cycle_has_an_impossible_figure(tmp_path, e):
    n = e["n"]
    cfg = SimConfig().replace(
        engine={"n_cylinders": n, "firing_tdc_deg": FIRING[n]},
        encoder={"index_angle_deg": e["index_deg"]},
        adc={"channels": (*(f"p_cyl{c}" for c in range(1, n + 1)), "p_man"), "sample_rate_hz": 25e3},
        pressure_sensor={"noise_bar": e["noise_bar"], "bar_per_volt": e["bar_per_volt"]})
    raw, out = tmp_path / "r.mcap", tmp_path / "p.mcap"
    record(SimTestBed(cfg, speed_rpm=e["speed_rpm"], load_nm=e["load_nm"], cycles=6, seed=e["seed"]), raw,
           progress=False, overwrite=True)
    process_recording(raw, out, progress=False, overwrite=True)
    rec = open_recording(out)
    ms = [b for b in rec.blocks("/derived/cycles") if isinstance(b, B.CycleMetrics)]
    pressure = [b for b in rec.blocks("/derived/pressure") if isinstance(b, B.CylinderPressure)]
    assert ms, e
    good = [m for m in ms if not m.flags]
    checked = 0
    for m in good:
        # Pmax above the pegged pressure at the BDCs around it (intake, and the higher expansion BDC), where
        # the derived engine cycles hold them
        p_bdc = [p for p in (_p_at(pressure, m.cylinder - 1, m.firing_tdc_deg + d) for d in (-180.0, 180.0)) if p == p]
        if p_bdc:
            checked += 1
            assert m.pmax_bar > max(p_bdc), (e, m, p_bdc)
        assert m.imep_net_bar > 0.0, (e, m)  # a fired cycle does work
        assert m.mfb10_deg < m.mfb50_deg < m.mfb90_deg, (e, m)
        assert m.saturation_fraction == 0.0
    assert checked or not good, e
    if e["bar_per_volt"] == 15.0:  # +-150 bar: nothing at the rail, every cycle kept
        assert not any(m.flags & B.CycleFlag.SATURATED for m in ms), e
    for values in ([m.pmax_bar for m in good], [m.imep_net_bar for m in good]):
        if len(values) >= 2:
            cov = 100.0 * np.std(values) / np.mean(values)
            assert 0.0 <= cov <= 100.0, (e, cov)
