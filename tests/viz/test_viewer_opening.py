"""viz: where playback opens. The trace windows reach far enough ahead of the time cursor that the
first complete cycle is in view where a viewer opens a recording (the first crank angle logged), and
a BlockLogger says where that is from what it logged."""

import numpy as np
import pytest
import rerun as rr

from crankpress.recording import blocks as B
from crankpress.viz.blueprint import WINDOW_DEG, build_blueprint, playback_lead_deg
from crankpress.viz.log_blocks import BlockLogger


@pytest.mark.parametrize("start_deg,first_cycle_deg", [
    (362, 600),    # the simulator's 3-cylinder encoder run, processed
    (0, 600),      # a raw run viewed through the pipeline: the raw encoder from the trigger
    (450, 630),    # a 36-2-1 tooth wheel, 4 cylinders, 1500 rpm
    (600, 600),    # a predicted file: only whole cycles
    (1320, 1320),  # the first cycle skipped by the processing
    (-120, 600),   # a cycle window starting before 0
])
def test_the_first_cycle_is_in_view_at_the_opening_cursor_and_on_the_cycle(start_deg, first_cycle_deg):
    lead = playback_lead_deg(start_deg, first_cycle_deg)
    assert 720 <= lead <= WINDOW_DEG == 1440
    for cursor in (start_deg, first_cycle_deg):  # a file opens at the start; a live viewer is put on the cycle
        lo, hi = cursor - (WINDOW_DEG - lead), cursor + lead
        assert lo <= first_cycle_deg and first_cycle_deg + 720 <= hi, (cursor, lo, hi)


def test_a_first_cycle_too_far_from_the_start_gets_the_whole_window_ahead():
    assert playback_lead_deg(0, 1000) == 1440  # [0, 1440] holds 1000..1440 of it
    assert playback_lead_deg(100, None) == 1440  # no pressure logged: the kinematics after the start
    with pytest.raises(ValueError, match="window_deg must be at least one engine cycle"):
        playback_lead_deg(0, 600, window_deg=360)
    with pytest.raises(ValueError, match="lead_deg must be 0..window_deg"):
        build_blueprint(lead_deg=1500)


def test_block_logger_span_is_what_it_logged_on_crank_angle():
    rec = rr.RecordingStream("crankpress-test")
    sink = rec.memory_recording()  # noqa: F841  (kept: the stream logs into it)
    log = BlockLogger(rec)
    assert log.span.start_deg is None and log.span.first_cycle_deg is None
    n = 200  # the 5-deg grid of a tooth wheel
    log(B.Kinematics(segment=0, first_index=91, step_deg=5.0, frame_offset_deg=0.0, t_s=np.linspace(0, 0.1, n),
                     omega_rad_s=np.full(n, 157.0), alpha_rad_s2=np.zeros(n), omega_raw_rad_s=np.full(n, 157.0),
                     alpha_raw_rad_s2=np.zeros(n), time_s=0.0))
    assert log.span.start_deg == 455 and log.span.first_cycle_deg is None
    for cycle in (2, 1):  # the earlier cycle logged later still counts
        theta0 = -120.0 + 720.0 * cycle
        log(B.MergedPressure(cycle=cycle, theta0_deg=theta0, step_deg=5.0, pressure_bar=np.ones(144), time_s=0.1))
        log(B.CylinderPressure(cycle=cycle, theta0_deg=theta0, step_deg=5.0, pressure_bar=np.ones((144, 4)),
                               time_s=0.1))
    assert (log.span.start_deg, log.span.first_cycle_deg) == (455, 600)
    log(B.Kinematics(segment=0, first_index=0, step_deg=5.0, frame_offset_deg=360.0, t_s=np.zeros(3),
                     omega_rad_s=np.ones(3), alpha_rad_s2=np.ones(3), omega_raw_rad_s=np.ones(3),
                     alpha_raw_rad_s2=np.ones(3), time_s=0.2))
    assert (log.span.start_deg, log.span.first_cycle_deg) == (360, 600)
