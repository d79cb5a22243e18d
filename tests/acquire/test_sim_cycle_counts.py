"""Every legal test point records exactly the asked number of engine cycles.

A recording runs from the trigger (an index edge) to ``trigger + 720 cycles`` deg, both ends
included: ``2 cycles + 1`` index edges (``2 cycles`` revolutions), the whole degrees of the span on
the truth grid, and the ADC samples up to the time of the last grid point.
"""

import numpy as np
import pytest

from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.cli import main
from crankpress.recording.blocks import AnalogBlock, CounterBlock, TruthCycle, TruthKinematics
from crankpress.recording.reader import open_recording

#: Firing TDCs (deg) of an even-firing engine of 1-6 cylinders.
FIRING_TDC_DEG = {1: (0.0,), 2: (0.0, 360.0), 3: (0.0, 240.0, 480.0), 4: (0.0, 180.0, 540.0, 360.0),
                  5: (0.0, 144.0, 432.0, 576.0, 288.0), 6: (0.0, 480.0, 240.0, 600.0, 120.0, 360.0)}


def _config(n_cyl: int, preroll_s: float, index_deg: float, step_s: float = 20e-6) -> SimConfig:
    """An ``n_cyl`` engine with a 20 kS/s ADC (a fast test; the chain does not depend on the rate)."""
    return SimConfig().replace(
        engine={"n_cylinders": n_cyl, "firing_tdc_deg": FIRING_TDC_DEG[n_cyl]},
        adc={"channels": tuple(f"p_cyl{i}" for i in range(1, n_cyl + 1)) + ("p_man",), "sample_rate_hz": 20e3},
        dyno={"preroll_s": preroll_s}, encoder={"index_angle_deg": index_deg}, crank_train={"step_s": step_s})


# (cylinders, rpm, mode, load Nm, cycles, seed, pre-roll s, index angle deg); the first five are the
# settings that stopped with "ran past the drawn cycles" (the table window looked 1.3 blocks ahead,
# past the end of the recording), the others spread over speed, load, cylinders, cycles and seeds
CASES = [
    (3, 2400.0, "motored", 10.0, 30, 2, 3.0, 0.0),
    (3, 2400.0, "motored", 10.0, 24, 2, 3.0, 0.0),
    (3, 4000.0, "test_point", 20.0, 30, 1, 3.0, 0.0),
    (3, 4000.0, "test_point", 10.0, 31, 2, 3.0, 0.0),
    (3, 6000.0, "test_point", 10.0, 1, 2, 3.0, 0.0),
    (1, 600.0, "test_point", 5.0, 40, 0, 0.5, 0.0),
    (1, 6000.0, "motored", 0.0, 1, 3, 0.5, 17.0),
    (1, 3000.0, "test_point", 2.0, 7, 1, 0.5, 0.0),
    (2, 800.0, "motored", 0.0, 17, 5, 0.5, -37.5),
    (2, 5000.0, "test_point", 8.0, 23, 4, 0.5, 0.0),
    (2, 2400.0, "test_point", 12.0, 2, 0, 0.5, 0.0),
    (3, 1000.0, "test_point", 30.0, 12, 5, 0.5, 123.0),
    (3, 3600.0, "motored", 0.0, 7, 1, 0.5, 0.0),
    (3, 5500.0, "test_point", 20.0, 39, 3, 0.5, 0.0),
    (4, 1500.0, "test_point", 20.0, 9, 2, 0.5, 0.0),
    (4, 4500.0, "test_point", 35.0, 38, 0, 0.5, -90.0),
    (4, 6000.0, "motored", 0.0, 3, 1, 0.5, 0.0),
    (5, 2000.0, "motored", 0.0, 3, 3, 0.5, 0.0),
    (5, 5500.0, "test_point", 25.0, 29, 5, 0.5, 0.0),
    (5, 700.0, "test_point", 15.0, 5, 0, 0.5, 0.0),
    (6, 3000.0, "test_point", 40.0, 30, 1, 0.5, 0.0),
    (6, 6000.0, "motored", 0.0, 40, 4, 0.5, 0.0),
    (6, 2400.0, "test_point", 10.0, 24, 2, 0.5, 250.0),
    (6, 4000.0, "test_point", 60.0, 1, 2, 0.5, 0.0),
]


@pytest.mark.parametrize("n_cyl, rpm, mode, load_nm, cycles, seed, preroll_s, index_deg", CASES)
def test_records_exactly_the_asked_cycles(n_cyl, rpm, mode, load_nm, cycles, seed, preroll_s, index_deg):
    tb = SimTestBed(_config(n_cyl, preroll_s, index_deg), speed_rpm=rpm, load_nm=load_nm, cycles=cycles,
                    seed=seed, mode=mode)
    _check_cycles(tb, n_cyl, rpm, cycles)


@pytest.mark.parametrize("n_cyl, rpm, cycles", [(3, 6000.0, 5), (6, 4500.0, 2), (1, 2400.0, 3)])
def test_records_exactly_the_asked_cycles_with_the_coarsest_step(n_cyl, rpm, cycles):
    """The coarsest RK4 step the configuration allows (100 us: 3.6 deg at 6000 rpm)."""
    tb = SimTestBed(_config(n_cyl, 0.5, 0.0, step_s=100e-6), speed_rpm=rpm, load_nm=10.0, cycles=cycles, seed=1)
    _check_cycles(tb, n_cyl, rpm, cycles)


def _check_cycles(tb: SimTestBed, n_cyl: int, rpm: float, cycles: int) -> None:
    blocks = list(tb.blocks())
    trig = tb.trigger_angle_deg
    end_deg = trig + 720.0 * cycles
    assert tb.metadata()["test_point"]["cycles"] == cycles
    n_index = sum(len(b.ticks) for b in blocks if isinstance(b, CounterBlock) and b.channel == "rev")
    assert n_index == 2 * cycles + 1
    n_marks = sum(len(b.ticks) for b in blocks if isinstance(b, CounterBlock) and b.channel == "deg")
    assert n_marks == 720 * cycles  # a mark follows the index edge (e_0 > 0): none at the end angle
    kin = [b for b in blocks if isinstance(b, TruthKinematics)]
    grid = np.concatenate([b.theta0_deg + np.arange(b.t_s.size) for b in kin])
    np.testing.assert_array_equal(grid, np.arange(np.ceil(trig), np.floor(end_deg) + 1.0))  # whole degrees
    t_end_s = kin[-1].t_s[-1]
    np.testing.assert_allclose(t_end_s, cycles * 120.0 / rpm, rtol=0.02)
    adc = [b for b in blocks if isinstance(b, AnalogBlock)]
    n_samples = adc[-1].first_sample + adc[-1].codes.shape[0]
    assert sum(b.codes.shape[0] for b in adc) == n_samples
    assert (n_samples - 1) / 20e3 <= t_end_s < n_samples / 20e3  # clock_error_ppm is 0 by default
    truth = [b for b in blocks if isinstance(b, TruthCycle)]
    for c, tdc in enumerate(FIRING_TDC_DEG[n_cyl]):
        fired = np.array([b.firing_tdc_deg for b in truth if b.cylinder == c + 1])
        # every cylinder-cycle whose whole 720 deg window lies in [trigger, end]
        whole = cycles if (trig - tdc + 360.0) % 720.0 == 0.0 else cycles - 1
        assert fired.size == whole
        if whole:
            np.testing.assert_array_equal(np.diff(fired), 720.0)
            assert trig <= fired[0] - 360.0 < trig + 720.0 and end_deg - 720.0 < fired[-1] + 360.0 <= end_deg


def test_a_cycle_draws_the_same_combustion_for_any_recording_length():
    """The cycle parameters are drawn up front in cycle order: a short recording's cycles burn as
    the same cycles of a longer one with the same seed (so how many are drawn cannot change them)."""
    cfg = _config(3, 0.5, 0.0)

    def burns(cycles):
        tb = SimTestBed(cfg, speed_rpm=2400.0, load_nm=10.0, cycles=cycles, seed=7)
        return {(b.cycle, b.cylinder): (b.soc_deg, b.duration_deg) for b in tb.blocks() if isinstance(b, TruthCycle)}

    short, long = burns(3), burns(26)
    assert len(short) >= 6 and set(short) < set(long)
    assert all(short[k] == long[k] for k in short)
    assert len({v for v in long.values()}) == len(long)  # drawn per cycle, not one value repeated


@pytest.mark.slow
def test_record_command_at_2400_rpm_motored_30_cycles(tmp_path):
    out = tmp_path / "m.mcap"
    assert main(["record", "--rpm", "2400", "--motored", "--cycles", "30", "--seed", "2",
                 "--sample-rate", "20000", "-o", str(out), "-q"]) == 0
    rec = open_recording(out)
    assert rec.complete and rec.metadata["test_point"]["mode"] == "motored"
    assert sum(len(b.ticks) for b in rec.blocks("/raw/encoder/rev")) == 61
