"""Wheel detection from a short edge list: too few revolutions, or edges that fit two wheels.

A logic analyser's edge list of a simulated four-cylinder (2600 rpm, tooth 0 81 deg after the
firing TDC) cut to one or two revolutions: detection refuses rather than guess, says why, names
the wheels the edges fit and the mapping's ``wheel`` option; a stated wheel is imported.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.edge_lists import truth_arrays, wheel_edges, with_double_edges, write_logic_csv

from crankpress.acquire.csv_import import CsvSource
from crankpress.acquire.sampled_edges import detect_wheel
from crankpress.acquire.sim.config import SimConfig
from crankpress.acquire.sim.ecu import ToothWheelConfig
from crankpress.acquire.sim.testbed import SimTestBed
from crankpress.acquire.sources import SourceError
from crankpress.recording.blocks import ToothBlock

ENGINE4 = {"n_cylinders": 4, "firing_tdc_deg": (0.0, 540.0, 180.0, 360.0), "bore_m": 0.0719, "stroke_m": 0.082,
           "conrod_m": 0.1375, "compression_ratio": 10.5}


@pytest.fixture(scope="module")
def truth():
    cfg = SimConfig().replace(engine=ENGINE4, adc={"sample_rate_hz": 20e3})
    return truth_arrays(SimTestBed(cfg, speed_rpm=2600.0, load_nm=20.0, cycles=4, seed=3).blocks())


def _short(truth, pattern, revolutions, glitch=False):
    """Rising and falling edges of ``revolutions`` revolutions of ``pattern`` (from 30 deg before tooth 0)."""
    r, f = wheel_edges(truth, ToothWheelConfig(pattern=pattern, first_tooth_deg=81.0))
    t0 = float(np.interp(81.0 + 720.0 - 30.0, truth[0], truth[1]))
    t1 = float(np.interp(81.0 + 720.0 - 30.0 + 360.0 * revolutions, truth[0], truth[1]))
    r, f = r[(r >= t0) & (r < t1)], f[(f > t0) & (f < t1)]
    if glitch:  # a 3 us bounce after every 20th rising edge (the import's glitch filter drops it)
        r, f, _ = with_double_edges(r, f, every=20)
    return r, f


def _source(tmp_path, edges, wheel=""):
    write_logic_csv(tmp_path / "la.csv", {"crank": edges})
    (tmp_path / "la.toml").write_text('[csv]\ntime_column = "Time [s]"\n[edges.crank]\ncolumn = "crank"\n'
                                      + (f'wheel = "{wheel}"\n' if wheel else ""))
    return CsvSource(tmp_path / "la.csv", tmp_path / "la.toml")


@pytest.mark.parametrize("glitch", [False, True])
@pytest.mark.parametrize("revolutions", [1.4, 1.9])
def test_one_revolution_of_a_36_2_1_fits_two_wheels(truth, tmp_path, glitch, revolutions):
    """One to two revolutions of a 36-2-1 show stretches of 17 and 16 teeth between gaps of 2 and 1
    missing: the same as an 18-1 wheel whose tooth before the gap gives no edge every other
    revolution (before, 1.9 revolutions were imported as 18-1, silently, with or without glitches:
    its 20-deg pitch puts every tooth at the wrong angle). Refused, naming both and the option."""
    r, f = _short(truth, "36-2-1", revolutions, glitch)
    if not glitch:  # (with the bounces, what the import sees once its glitch filter dropped them)
        why = []
        assert detect_wheel(r, why=why) is None
        assert why[0].fits == ("18-1", "36-2-1") and "different angles" in why[0].reason
    with pytest.raises(SourceError, match=r'edges\.crank: the wheel cannot be detected: .*too few revolutions.*'
                                          r'the edges fit 18-1.* and 36-2-1, which give different angles\. Set the '
                                          r'wheel in \[edges\.crank\]: wheel = "18-1" or wheel = "36-2-1" \(the one '
                                          r'the engine has\)'):
        _source(tmp_path, (r, f))
    blocks = [b for b in _source(tmp_path, (r, f), wheel="36-2-1").blocks() if isinstance(b, ToothBlock)]
    assert {b.pattern for b in blocks} == {"36-2-1"}


@pytest.mark.parametrize("pattern", ["36-1", "60-2", "36-2-1", "36-2-2-2"])
@pytest.mark.parametrize("revolutions", [1.4, 2.4])
def test_too_few_revolutions_say_so(truth, tmp_path, pattern, revolutions):
    """Fewer than three revolutions: not detected (before: "no regular pattern of gaps" for every
    one of them); the message says there are too few revolutions and names the wheel they fit
    when only one does."""
    r, f = _short(truth, pattern, revolutions)
    why = []
    assert detect_wheel(r, why=why) is None and why[0].too_short, why
    with pytest.raises(SourceError, match=r"too few revolutions to tell the wheel \(detection needs 3\)") as err:
        _source(tmp_path, (r, f))
    msg = str(err.value)
    assert "Set the wheel in [edges.crank]: wheel = " in msg and "or record more revolutions" in msg
    if why[0].fits and len(why[0].fits) == 1:
        assert why[0].fits == (pattern,) and f'wheel = "{pattern}", or record' in msg


def test_three_revolutions_are_detected(truth, tmp_path):
    """With three revolutions the 36-2-1 is told (the spans repeat): imported without a stated wheel."""
    r, f = _short(truth, "36-2-1", 3.3)
    g = detect_wheel(r)
    assert g is not None and g.name == "36-2-1"
    blocks = [b for b in _source(tmp_path, (r, f)).blocks() if isinstance(b, ToothBlock)]
    assert {b.pattern for b in blocks} == {"36-2-1"}
